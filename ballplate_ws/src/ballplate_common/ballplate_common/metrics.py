"""Run metrics shared by the headless experiment runner and the bag analysis (pure numpy).

Both call :func:`compute_metrics`, so a simulated experiment and an analysed recording report the
same JSON keys (``METRIC_KEYS``) with the same definitions. Positions are the ball centre in the
plate frame (m), times in s.

Definitions (``w`` = the steady-state window ``t >= steady_state_from_s``, ``e = p - p_d``):

``rms_tracking_m``
    sqrt(mean_w |e|^2): the full tracking error, "RMS deviation from the desired trajectory" read
    as distance to the reference point of the same instant.
``rms_radial_m``, ``mean_radial_error_m`` (circles only, else None)
    d = |p - c| - R; sqrt(mean_w d^2) and mean_w d (negative = inside the circle). This is the
    other reading of the paper's "RMS deviation" (Sect. 5: 8.4 mm AFL, 0.6 mm AFLNN) and of its
    hardware "radius error" (Sect. 6). R and c come from ``radius_m``/``center_m`` or, by default,
    c = (0, 0) and R = mean_w |p_d - c|.
``steady_state_error_m``
    stabilize: |mean_w p - mean_w p_d|, the offset of where the ball settles from the target
    (paper: 0.001 m in simulation; hardware settles at (0.073, -0.076) for (0.1, -0.1)).
    trajectories: equal to ``rms_tracking_m`` (a mean error vector is meaningless on a circle).
``final_position_m``
    [x, y] mean over the last second of the run.
``max_error_m``
    max_w |e|.
``settling_time_s``
    time from the first sample after which |e| stays inside the band for the rest of the run
    (None if it never does); band = max(5 mm, 2 % of |e(t0)|), reported as ``settling_band_m``.
``overshoot_m`` (stabilize only, else None)
    max(0, max_t (p - p_d) . u) with u the unit vector from the initial position to the target:
    how far the ball runs past the target along its approach direction.
``diverged``
    True if any position is non-finite or leaves the plate (max(|x|, |y|) > plate_half_size_m).
    Metrics are then computed over the samples before the first bad one.

Default steady-state rule (:func:`default_steady_state_from_s`): circles and other trajectories,
t0 + min(5 s, half the run); stabilize, the later of the settling instant and the run's midpoint
(the midpoint alone if the run never settles).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: Scenario kinds. Anything starting with 'circle' gets the radial metrics.
KINDS = ('stabilize', 'circle', 'circle-slow', 'trajectory')

#: Every key compute_metrics returns (values may be None where a metric does not apply).
METRIC_KEYS = (
    'kind',
    'n_samples',
    'duration_s',
    'steady_state_from_s',
    'rms_tracking_m',
    'rms_radial_m',
    'mean_radial_error_m',
    'radius_m',
    'steady_state_error_m',
    'final_position_m',
    'max_error_m',
    'settling_time_s',
    'settling_band_m',
    'overshoot_m',
    'diverged',
)

SETTLING_BAND_MIN_M = 0.005  #: absolute floor of the settling band
SETTLING_BAND_FRACTION = 0.02  #: relative band, fraction of the initial error
TRAJECTORY_STEADY_AFTER_S = 5.0  #: circles: steady state from t0 + min(this, half the run)
FINAL_WINDOW_S = 1.0  #: final_position_m averages over the last this many seconds
DEFAULT_PLATE_HALF_SIZE_M = 0.15  #: a 0.3 m square plate (paper Sect. 4; override per rig)


def is_circle(kind: str) -> bool:
    return kind.startswith('circle')


def _check_kind(kind: str) -> None:
    if not isinstance(kind, str) or kind not in KINDS:
        raise ValueError(f'unknown scenario kind {kind!r}; known: {", ".join(KINDS)}')


def _as_series(t: Any, p: Any, p_d: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float)
    p_d = np.asarray(p_d, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f't must be a 1-D array of at least 2 samples, got shape {t.shape}')
    n = t.size
    if p.shape != (n, 2):
        raise ValueError(f'p must have shape ({n}, 2) to match t, got {p.shape}')
    if p_d.shape != (n, 2):
        raise ValueError(f'p_d must have shape ({n}, 2) to match t, got {p_d.shape}')
    if not np.all(np.isfinite(t)):
        raise ValueError('t contains NaN or inf')
    if not np.all(np.diff(t) > 0.0):
        raise ValueError('t must be strictly increasing')
    if not np.all(np.isfinite(p_d)):
        raise ValueError('p_d (the reference) contains NaN or inf')
    return t, p, p_d


def settling_band_m(p0: np.ndarray, p_d0: np.ndarray) -> float:
    return max(SETTLING_BAND_MIN_M, SETTLING_BAND_FRACTION * float(np.linalg.norm(p0 - p_d0)))


def settling_time_s(t: np.ndarray, err_norm: np.ndarray, band: float) -> float | None:
    """Time from t[0] of the first sample after which err_norm stays <= band; None if never."""
    outside = np.nonzero(err_norm > band)[0]
    if outside.size == 0:
        return 0.0
    last_out = int(outside[-1])
    if last_out == err_norm.size - 1:
        return None
    return float(t[last_out + 1] - t[0])


def default_steady_state_from_s(t: Any, p: Any, p_d: Any, kind: str) -> float:
    """The steady-state start time (absolute, same clock as t) used when none is given."""
    _check_kind(kind)
    t, p, p_d = _as_series(t, p, p_d)
    t0, duration = float(t[0]), float(t[-1] - t[0])
    if kind != 'stabilize':
        return t0 + min(TRAJECTORY_STEADY_AFTER_S, 0.5 * duration)
    good = _good_prefix(p)
    midpoint = t0 + 0.5 * duration
    if good < 2:
        return midpoint
    err = np.linalg.norm(p[:good] - p_d[:good], axis=1)
    settle = settling_time_s(t[:good], err, settling_band_m(p[0], p_d[0]))
    return midpoint if settle is None else max(midpoint, t0 + settle)


def _good_prefix(p: np.ndarray, plate_half_size_m: float = math.inf) -> int:
    """Number of leading samples that are finite and on the plate."""
    bad = ~np.all(np.isfinite(p), axis=1)
    with np.errstate(invalid='ignore'):
        bad |= np.max(np.abs(np.nan_to_num(p, nan=np.inf)), axis=1) > plate_half_size_m
    idx = np.nonzero(bad)[0]
    return int(idx[0]) if idx.size else p.shape[0]


def _f(x: Any) -> float | None:
    """JSON-safe float: None for NaN/inf."""
    x = float(x)
    return x if math.isfinite(x) else None


def compute_metrics(
    t: Any,
    p: Any,
    p_d: Any,
    kind: str,
    steady_state_from_s: float | None = None,
    *,
    radius_m: float | None = None,
    center_m: tuple[float, float] = (0.0, 0.0),
    plate_half_size_m: float = DEFAULT_PLATE_HALF_SIZE_M,
    **context: Any,
) -> dict[str, Any]:
    """Metrics of one run (see the module docstring for every definition).

    t: (N,) s, strictly increasing; p: (N, 2) ball position, m; p_d: (N, 2) reference, m (for a
    stabilize run, the target repeated); kind: one of ``KINDS``; steady_state_from_s: absolute time
    on t's clock (None: :func:`default_steady_state_from_s`). Extra keyword context (scenario,
    controller, profile, seed, ...) is copied into the result unchanged. Returns a JSON-ready dict
    with ``METRIC_KEYS`` plus the context keys.
    """
    _check_kind(kind)
    t, p, p_d = _as_series(t, p, p_d)
    if not (plate_half_size_m > 0.0):
        raise ValueError(f'plate_half_size_m must be > 0, got {plate_half_size_m!r}')
    if radius_m is not None and not (math.isfinite(radius_m) and radius_m > 0.0):
        raise ValueError(f'radius_m must be finite and > 0, got {radius_m!r}')
    center = np.asarray(center_m, dtype=float)
    if center.shape != (2,) or not np.all(np.isfinite(center)):
        raise ValueError(f'center_m must be two finite numbers, got {center_m!r}')
    clash = set(context) & set(METRIC_KEYS)
    if clash:
        raise ValueError(f'context keys clash with metric keys: {sorted(clash)}')

    good = _good_prefix(p, plate_half_size_m)
    diverged = good < t.size
    out: dict[str, Any] = {k: None for k in METRIC_KEYS}
    out.update(kind=kind, n_samples=int(t.size), duration_s=_f(t[-1] - t[0]), diverged=diverged)
    out.update(context)
    if good < 2:
        return out
    t, p, p_d = t[:good], p[:good], p_d[:good]

    if steady_state_from_s is None:
        steady_state_from_s = default_steady_state_from_s(t, p, p_d, kind)
    if not math.isfinite(steady_state_from_s):
        raise ValueError(f'steady_state_from_s must be finite, got {steady_state_from_s!r}')
    window = t >= steady_state_from_s
    if not np.any(window):
        raise ValueError(f'steady_state_from_s={steady_state_from_s} is after the last sample (t[-1]={t[-1]})')
    out['steady_state_from_s'] = float(steady_state_from_s)

    e = p - p_d
    e_norm = np.linalg.norm(e, axis=1)
    ew = e_norm[window]
    out['rms_tracking_m'] = _f(np.sqrt(np.mean(ew**2)))
    out['max_error_m'] = _f(np.max(ew))

    if is_circle(kind):
        radius = radius_m if radius_m is not None else float(np.mean(np.linalg.norm(p_d[window] - center, axis=1)))
        radial = np.linalg.norm(p[window] - center, axis=1) - radius
        out['radius_m'] = _f(radius)
        out['rms_radial_m'] = _f(np.sqrt(np.mean(radial**2)))
        out['mean_radial_error_m'] = _f(np.mean(radial))

    if kind == 'stabilize':
        out['steady_state_error_m'] = _f(np.linalg.norm(np.mean(p[window], axis=0) - np.mean(p_d[window], axis=0)))
        approach = p_d[0] - p[0]
        dist = float(np.linalg.norm(approach))
        if dist > 0.0:
            along = (p - p_d) @ (approach / dist)
            out['overshoot_m'] = _f(max(0.0, float(np.max(along))))
        else:
            out['overshoot_m'] = 0.0
    else:
        out['steady_state_error_m'] = out['rms_tracking_m']

    last = t >= t[-1] - FINAL_WINDOW_S
    out['final_position_m'] = [_f(v) for v in np.mean(p[last], axis=0)]

    band = settling_band_m(p[0], p_d[0])
    out['settling_band_m'] = _f(band)
    # A run that leaves the plate has not settled, whatever its prefix did.
    out['settling_time_s'] = None if diverged else settling_time_s(t, e_norm, band)
    return out
