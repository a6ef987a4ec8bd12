"""A reference generator that can be retargeted while it runs, with a smooth blend.

Switching trajectory at t_s blends old into new over T seconds as
r(t) = (1 - s) r_old(t) + s r_new(t - t_s), s = S((t - t_s)/T), with S the degree-9 smoothstep
whose first four derivatives vanish at both ends; derivatives of the blend follow from Leibniz'
rule, so x_d'''' stays continuous and the AFL law (eq. 27) sees no impulse.
"""

from __future__ import annotations

from collections.abc import Iterable
from math import comb

import numpy as np

# S(u) = 126u^5 - 420u^6 + 540u^7 - 315u^8 + 70u^9: S(0)=0, S(1)=1, S^(1..4)(0)=S^(1..4)(1)=0.
_SMOOTHSTEP9 = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])


def smoothstep9(u: float, duration: float) -> np.ndarray:
    """S and its first four derivatives with respect to time, for u = elapsed/duration."""
    if u <= 0.0:
        return np.array([0.0, 0, 0, 0, 0])
    if u >= 1.0:
        return np.array([1.0, 0, 0, 0, 0])
    out, poly = np.empty(5), _SMOOTHSTEP9
    for n in range(5):
        out[n] = poly(u) / duration**n
        poly = poly.deriv()
    return out


def blend(old: np.ndarray, new: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(1 - s) old + s new for (axes, 5) derivative stacks, derivative by derivative (Leibniz)."""
    one_minus = -s.copy()
    one_minus[0] += 1.0
    out = np.zeros_like(old)
    for n in range(5):
        for k in range(n + 1):
            out[:, n] += comb(n, k) * (one_minus[k] * old[:, n - k] + s[k] * new[:, n - k])
    return out


def apply_update(
    values: dict, blend_s: float, updates: Iterable[tuple[str, object]], shape_names
) -> tuple[dict, float]:
    """One parameter update (every (name, value) of one set_parameters call): the shape values and
    the blend time after it. The shape values change together, so a switch of kind and its options
    in one update (``trajectory=circle, radius=0.05``) is one retarget, one blend, in the blend
    time the same update sets (names neither a shape's nor ``blend_s`` are left alone)."""
    out = dict(values)
    for name, value in updates:
        if name == 'blend_s':
            blend_s = float(value)  # type: ignore[arg-type]
        elif name in shape_names:
            out[name] = value
    return out, blend_s


class ReferenceGenerator:
    """Samples the active trajectory; ``retarget`` starts a blend to another one."""

    def __init__(self, trajectory, t0: float = 0.0) -> None:
        self._old: _Shifted | _Frozen | None = None  # the reference blended from, None when not blending
        self._active = trajectory
        self._t_switch = t0
        self._blend_s = 0.0

    def retarget(self, trajectory, t_now: float, blend_s: float) -> None:
        if not (np.isfinite(blend_s) and blend_s >= 0):
            raise ValueError(f'blend duration must be finite and >= 0, got {blend_s!r}')
        # Freeze what is being followed now (a blend in progress included) as the old reference.
        frozen = _Frozen(self, t_now) if self._old is not None else _Shifted(self._active, self._t_switch)
        self._old, self._active, self._t_switch, self._blend_s = frozen, trajectory, t_now, blend_s

    def sample(self, t: float) -> np.ndarray:
        new = self._active.sample(t - self._t_switch)
        if self._old is None:
            return new
        elapsed = t - self._t_switch
        if self._blend_s <= 0.0 or elapsed >= self._blend_s:
            self._old = None
            return new
        return blend(self._old.sample(t), new, smoothstep9(elapsed / self._blend_s, self._blend_s))


class _Shifted:
    def __init__(self, trajectory, t0: float) -> None:
        self.trajectory, self.t0 = trajectory, t0

    def sample(self, t: float) -> np.ndarray:
        return self.trajectory.sample(t - self.t0)


class _Frozen:
    """A snapshot of a generator mid-blend, so a second retarget blends from what it followed."""

    def __init__(self, generator: ReferenceGenerator, t_now: float) -> None:
        if generator._old is None:
            raise ValueError('_Frozen snapshots a generator mid-blend; this one is not blending')
        self.old, self.active = generator._old, _Shifted(generator._active, generator._t_switch)
        self.t_switch, self.blend_s = generator._t_switch, generator._blend_s

    def sample(self, t: float) -> np.ndarray:
        elapsed = t - self.t_switch
        new = self.active.sample(t)
        if self.blend_s <= 0.0 or elapsed >= self.blend_s:
            return new
        return blend(self.old.sample(t), new, smoothstep9(elapsed / self.blend_s, self.blend_s))
