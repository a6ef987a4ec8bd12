"""Reference trajectories with analytic derivatives up to 4th order (the AFL needs x_d'''').

``traj.sample(t)`` returns an array of shape (2, 5): row 0 the x axis [x_d, x_d', x_d'', x_d''',
x_d''''], row 1 the y axis. ``make_trajectory(kind, **params)`` builds one of:

* ``'fixed'``  -- go from (x0, y0) to (x, y) (or ``target=(x, y)``), starting at t0, along the
  rest-to-rest 7th-order polynomial s(u) = 35u^4 - 84u^5 + 70u^6 - 20u^7 (zero velocity,
  acceleration and jerk at both ends; the minimum-snap rest-to-rest profile) over ``duration``
  (alias ``transition_s``) s. duration = 0 is a step, which is what the paper's stabilisation
  uses (target (0.1, -0.1) from a ball at rest at the centre).
* ``'circle'`` -- x = cx + R sin(w t + phase), y = cy + R cos(w t + phase) (eqs. 54-55); with
  ``ramp_duration`` > 0 the radius grows from 0 to R along the same polynomial (smooth start).
* ``'figure8'`` -- Lissajous x = cx + ax sin(w t), y = cy + ay sin(2 w t), optional radius ramp;
  ``size=S`` is short for ax = S, ay = S/2 (x = S sin wt, y = (S/2) sin 2wt: the eight is twice
  as wide as high, the ``figure8`` scenario's form), ``radius=R`` for ax = ay = R.
* ``'square'`` -- the corners of a square of side ``side`` visited in turn, each side a
  rest-to-rest polynomial of ``period``/4 s (the ball stops at each corner).
* ``'wander'`` -- a band-limited random path that never repeats: per axis a sum of
  ``components`` sinusoids, frequencies drawn in (0, ``bandwidth``] Hz, random phases and weights
  from ``numpy.random.default_rng(path_seed)``, the amplitudes summing to ``amplitude`` (so
  |x|, |y| <= amplitude), times the radius ramp over ``ramp_duration`` s (it starts at rest at
  the centre).

Every point must stay within ``half_width`` (default 0.15 m, the plate's half-width) of the centre
on each axis; bad parameters raise ValueError (off the plate: the message names the parameters
and the bound).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from ballplate_common.metrics import DEFAULT_PLATE_HALF_SIZE_M

if TYPE_CHECKING:
    from ballplate_common.scenarios import Scenario

PLATE_HALF_WIDTH = DEFAULT_PLATE_HALF_SIZE_M  #: m; default bound on |x_d|, |y_d|
KINDS = ('fixed', 'circle', 'figure8', 'square', 'wander')


def _num(name: str, value, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f'trajectory parameter {name} must be a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'trajectory parameter {name} must be finite, got {value!r}')
    if positive and not value > 0.0:
        raise ValueError(f'trajectory parameter {name} must be > 0, got {value!r}')
    if nonneg and not value >= 0.0:
        raise ValueError(f'trajectory parameter {name} must be >= 0, got {value!r}')
    return value


def _time(t) -> float:
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f'trajectory time must be finite, got {t!r}')
    return t


def _times(t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise ValueError('trajectory times must be a finite 1-d array')
    return t


def smoothstep7(u: float) -> tuple:
    """s(u) = 35u^4 - 84u^5 + 70u^6 - 20u^7 and its derivatives d^k s/du^k, k = 0..4, u clipped to [0, 1]."""
    if u <= 0.0:
        return (0.0, 0.0, 0.0, 0.0, 0.0)
    if u >= 1.0:
        return (1.0, 0.0, 0.0, 0.0, 0.0)
    u2 = u * u
    u3 = u2 * u
    u4 = u3 * u
    return (
        35 * u4 - 84 * u4 * u + 70 * u4 * u2 - 20 * u4 * u3,
        140 * u3 - 420 * u4 + 420 * u4 * u - 140 * u4 * u2,
        420 * u2 - 1680 * u3 + 2100 * u4 - 840 * u4 * u,
        840 * u - 5040 * u2 + 8400 * u3 - 4200 * u4,
        840 - 10080 * u + 25200 * u2 - 16800 * u3,
    )


def _ramp(t: float, t0: float, duration: float) -> tuple:
    """A 0 -> 1 transition starting at t0, derivatives in time (duration 0 = step at t0)."""
    if duration <= 0.0:
        return (1.0 if t >= t0 else 0.0, 0.0, 0.0, 0.0, 0.0)
    s = smoothstep7((t - t0) / duration)
    inv = 1.0 / duration
    return (s[0], s[1] * inv, s[2] * inv**2, s[3] * inv**3, s[4] * inv**4)


def _sin_derivs(amplitude: float, omega: float, phase: float, t: float) -> tuple:
    """d^k/dt^k of amplitude sin(omega t + phase), k = 0..4."""
    a = omega * t + phase
    s, c = math.sin(a), math.cos(a)
    w = omega
    return (amplitude * s, amplitude * w * c, -amplitude * w**2 * s, -amplitude * w**3 * c, amplitude * w**4 * s)


_BINOM4 = ((1,), (1, 1), (1, 2, 1), (1, 3, 3, 1), (1, 4, 6, 4, 1))


def _sin_derivs_many(amplitude: float, omega: float, phase: float, t: np.ndarray) -> np.ndarray:
    """_sin_derivs on an array of times: (5, N)."""
    a = omega * t + phase
    s, c = np.sin(a), np.cos(a)
    w = omega
    return np.array(
        (amplitude * s, amplitude * w * c, -amplitude * w**2 * s, -amplitude * w**3 * c, amplitude * w**4 * s)
    )


def _ramp_many(t: np.ndarray, t0: float, duration: float) -> np.ndarray:
    """_ramp on an array of times: (5, N) (duration > 0)."""
    u = np.clip((t - t0) / duration, 0.0, 1.0)
    inside = (u > 0.0) & (u < 1.0)
    u2 = u * u
    u3 = u2 * u
    u4 = u3 * u
    out = np.array(
        (
            35 * u4 - 84 * u4 * u + 70 * u4 * u2 - 20 * u4 * u3,
            140 * u3 - 420 * u4 + 420 * u4 * u - 140 * u4 * u2,
            420 * u2 - 1680 * u3 + 2100 * u4 - 840 * u4 * u,
            840 * u - 5040 * u2 + 8400 * u3 - 4200 * u4,
            840 - 10080 * u + 25200 * u2 - 16800 * u3,
        )
    )
    out[1:, ~inside] = 0.0  # at rest before the start and after the end, as _ramp
    out[0] = np.where(u >= 1.0, 1.0, np.where(u <= 0.0, 0.0, out[0]))
    return out * (1.0 / duration) ** np.arange(5)[:, None]


def _product(f: tuple, g: tuple) -> tuple:
    """Leibniz: derivatives of f*g up to 4th order."""
    return tuple(sum(_BINOM4[n][k] * f[k] * g[n - k] for k in range(n + 1)) for n in range(5))


class Trajectory:
    """Base: ``sample(t)`` -> (2, 5) array; ``kind`` and ``params`` describe it."""

    kind = ''

    def __init__(self, params: dict, half_width: float) -> None:
        self.params = dict(params)
        self.half_width = half_width

    def _rows(self, t: float) -> tuple:  # pragma: no cover - abstract
        raise NotImplementedError

    def sample(self, t: float) -> np.ndarray:
        rx, ry = self._rows(_time(t))
        return np.array((rx, ry), dtype=float)

    def sample_many(self, t) -> np.ndarray:
        """``sample`` at each of N times: (N, 2, 5) (the inverse dynamics samples ~1e5 of them;
        the sinusoidal kinds compute them as arrays, equal to ``sample``'s to rounding)."""
        t = _times(t)
        return np.array([self.sample(v) for v in t]).reshape(t.size, 2, 5)

    def _sinusoids_many(self, t: np.ndarray, axes: tuple, centre: tuple, ramp_duration: float, t0: float):
        """(N, 2, 5) of sum_i a_i sin(w_i (t - t0) + phi_i) per axis, times the ramp, plus the centre."""
        out = np.zeros((t.size, 2, 5))
        ramp = _ramp_many(t, t0, ramp_duration) if ramp_duration > 0.0 else None
        for row, comps in enumerate(axes):
            acc = np.zeros((5, t.size))
            for amp, omega, phase in comps:
                acc += _sin_derivs_many(amp, omega, phase, t - t0)
            if ramp is not None:
                acc = np.array([sum(_BINOM4[n][k] * ramp[k] * acc[n - k] for k in range(n + 1)) for n in range(5)])
            acc[0] += centre[row]
            out[:, row, :] = acc.T
        return out

    def _check_bound(self, extent_x: float, extent_y: float, given: dict) -> None:
        """ValueError if the path reaches beyond half_width; `given`: the parameters that set
        its extent, as the caller named them (the message repeats them)."""
        hw = self.half_width
        if extent_x > hw + 1e-12 or extent_y > hw + 1e-12:
            named = ', '.join(f'{k}={v:g}' if isinstance(v, float) else f'{k}={v}' for k, v in given.items())
            raise ValueError(
                f'{self.kind} trajectory with {named} reaches (|x|, |y|) = ({extent_x:.4g}, {extent_y:.4g}) m, '
                f'beyond the plate half-width {hw:g} m'
            )

    def _shape(self, *names: str) -> dict:
        """The named parameters and any off-centre cx, cy: what sets the path's extent."""
        keys = names + tuple(k for k in ('cx', 'cy') if self.params.get(k))
        return {k: self.params[k] for k in keys}

    def __repr__(self) -> str:
        args = ', '.join(f'{k}={v!r}' for k, v in self.params.items())
        return f'make_trajectory({self.kind!r}, {args})'


class FixedPoint(Trajectory):
    kind = 'fixed'

    def __init__(
        self,
        x: float | None = None,
        y: float | None = None,
        x0: float = 0.0,
        y0: float = 0.0,
        duration: float | None = None,
        t0: float = 0.0,
        half_width: float = PLATE_HALF_WIDTH,
        target=None,
        transition_s: float | None = None,
    ) -> None:
        # aliases: target=(x, y), transition_s=duration (the names the scenarios use)
        if target is not None:
            if x is not None or y is not None:
                raise ValueError('give the fixed point as target=(x, y) or as x=, y=, not both')
            try:
                x, y = target
            except (TypeError, ValueError):
                raise ValueError(f'target must be a pair (x, y), got {target!r}') from None
        if transition_s is not None:
            if duration is not None:
                raise ValueError('give the transition time as duration= or transition_s=, not both')
            duration = transition_s
        x = 0.1 if x is None else x
        y = -0.1 if y is None else y
        duration = 0.0 if duration is None else duration
        vals = {
            'x': _num('x', x),
            'y': _num('y', y),
            'x0': _num('x0', x0),
            'y0': _num('y0', y0),
            'duration': _num('duration', duration, nonneg=True),
            't0': _num('t0', t0),
        }
        super().__init__(vals, half_width)
        self.x, self.y, self.x0, self.y0 = vals['x'], vals['y'], vals['x0'], vals['y0']
        self.duration, self.t0 = vals['duration'], vals['t0']
        given: dict = {'target': f'({self.x:g}, {self.y:g})'} if target is not None else {'x': self.x, 'y': self.y}
        if self.x0 or self.y0:
            given.update(x0=self.x0, y0=self.y0)
        self._check_bound(max(abs(self.x), abs(self.x0)), max(abs(self.y), abs(self.y0)), given)

    def _rows(self, t: float) -> tuple:
        s = _ramp(t, self.t0, self.duration)
        dx, dy = self.x - self.x0, self.y - self.y0
        return (
            (self.x0 + dx * s[0],) + tuple(dx * v for v in s[1:]),
            (self.y0 + dy * s[0],) + tuple(dy * v for v in s[1:]),
        )


class Circle(Trajectory):
    kind = 'circle'
    radius: float  # the parameters, set from the validated values in __init__
    omega: float
    phase: float
    cx: float
    cy: float
    ramp_duration: float
    t0: float

    def __init__(
        self,
        radius: float = 0.06,
        omega: float = 6.0,
        phase: float = 0.0,
        cx: float = 0.0,
        cy: float = 0.0,
        ramp_duration: float = 0.0,
        t0: float = 0.0,
        half_width: float = PLATE_HALF_WIDTH,
    ) -> None:
        vals = {
            'radius': _num('radius', radius, nonneg=True),
            'omega': _num('omega', omega, nonneg=True),
            'phase': _num('phase', phase),
            'cx': _num('cx', cx),
            'cy': _num('cy', cy),
            'ramp_duration': _num('ramp_duration', ramp_duration, nonneg=True),
            't0': _num('t0', t0),
        }
        super().__init__(vals, half_width)
        for k, v in vals.items():
            setattr(self, k, v)
        self._check_bound(abs(self.cx) + self.radius, abs(self.cy) + self.radius, self._shape('radius'))

    def _rows(self, t: float) -> tuple:
        tr = t - self.t0
        sx = _sin_derivs(self.radius, self.omega, self.phase, tr)
        sy = _sin_derivs(self.radius, self.omega, self.phase + math.pi / 2, tr)  # R cos(.)
        if self.ramp_duration > 0.0:
            ramp = _ramp(t, self.t0, self.ramp_duration)
            sx, sy = _product(ramp, sx), _product(ramp, sy)
        return ((self.cx + sx[0],) + sx[1:], (self.cy + sy[0],) + sy[1:])

    def sample_many(self, t) -> np.ndarray:
        t = _times(t)
        axes = (((self.radius, self.omega, self.phase),), ((self.radius, self.omega, self.phase + math.pi / 2),))
        return self._sinusoids_many(t, axes, (self.cx, self.cy), self.ramp_duration, self.t0)


class FigureEight(Trajectory):
    kind = 'figure8'
    ax: float  # the parameters, set from the validated values in __init__
    ay: float
    omega: float
    cx: float
    cy: float
    ramp_duration: float
    t0: float

    def __init__(
        self,
        ax: float | None = None,
        ay: float | None = None,
        omega: float = 1.0,
        cx: float = 0.0,
        cy: float = 0.0,
        ramp_duration: float = 0.0,
        t0: float = 0.0,
        half_width: float = PLATE_HALF_WIDTH,
        radius: float | None = None,
        size: float | None = None,
    ) -> None:
        # aliases: size=S means ax = S, ay = S/2; radius=R means ax = ay = R (the eight fills the
        # square a circle of radius R fits)
        if sum(v is not None for v in (radius, size, ax if ax is not None else ay)) > 1:
            raise ValueError('give the figure-eight size as one of size=, radius= or ax=, ay=')
        given: dict = {'ax': ax, 'ay': ay}
        if radius is not None:
            ax = ay = _num('radius', radius, nonneg=True)
            given = {'radius': ax}
        if size is not None:
            ax = _num('size', size, nonneg=True)
            ay = ax / 2.0
            given = {'size': ax}
        ax = 0.08 if ax is None else ax
        ay = 0.05 if ay is None else ay
        vals = {
            'ax': _num('ax', ax, nonneg=True),
            'ay': _num('ay', ay, nonneg=True),
            'omega': _num('omega', omega, nonneg=True),
            'cx': _num('cx', cx),
            'cy': _num('cy', cy),
            'ramp_duration': _num('ramp_duration', ramp_duration, nonneg=True),
            't0': _num('t0', t0),
        }
        super().__init__(vals, half_width)
        for k, v in vals.items():
            setattr(self, k, v)
        given = {k: v for k, v in given.items() if v is not None} or {'ax': self.ax, 'ay': self.ay}
        given.update(self._shape())
        self._check_bound(abs(self.cx) + self.ax, abs(self.cy) + self.ay, given)

    def _rows(self, t: float) -> tuple:
        tr = t - self.t0
        sx = _sin_derivs(self.ax, self.omega, 0.0, tr)
        sy = _sin_derivs(self.ay, 2.0 * self.omega, 0.0, tr)
        if self.ramp_duration > 0.0:
            ramp = _ramp(t, self.t0, self.ramp_duration)
            sx, sy = _product(ramp, sx), _product(ramp, sy)
        return ((self.cx + sx[0],) + sx[1:], (self.cy + sy[0],) + sy[1:])

    def sample_many(self, t) -> np.ndarray:
        t = _times(t)
        axes = (((self.ax, self.omega, 0.0),), ((self.ay, 2.0 * self.omega, 0.0),))
        return self._sinusoids_many(t, axes, (self.cx, self.cy), self.ramp_duration, self.t0)


class SmoothSquare(Trajectory):
    kind = 'square'
    side: float  # the parameters, set from the validated values in __init__
    period: float
    cx: float
    cy: float
    t0: float

    def __init__(
        self,
        side: float = 0.1,
        period: float = 8.0,
        cx: float = 0.0,
        cy: float = 0.0,
        t0: float = 0.0,
        half_width: float = PLATE_HALF_WIDTH,
    ) -> None:
        vals = {
            'side': _num('side', side, positive=True),
            'period': _num('period', period, positive=True),
            'cx': _num('cx', cx),
            'cy': _num('cy', cy),
            't0': _num('t0', t0),
        }
        super().__init__(vals, half_width)
        for k, v in vals.items():
            setattr(self, k, v)
        h = self.side / 2
        self._check_bound(abs(self.cx) + h, abs(self.cy) + h, self._shape('side'))
        # counter-clockwise from the (+,+) corner; the reference rests there before t0
        self._corners = ((h, h), (-h, h), (-h, -h), (h, -h))

    def _rows(self, t: float) -> tuple:
        leg = self.period / 4.0
        tr = max(t - self.t0, 0.0)
        n = int(tr // leg)
        start = self._corners[n % 4]
        end = self._corners[(n + 1) % 4]
        s = _ramp(tr - n * leg, 0.0, leg)
        dx, dy = end[0] - start[0], end[1] - start[1]
        return (
            (self.cx + start[0] + dx * s[0],) + tuple(dx * v for v in s[1:]),
            (self.cy + start[1] + dy * s[0],) + tuple(dy * v for v in s[1:]),
        )


class Wander(Trajectory):
    kind = 'wander'
    path_seed: int  # the parameters, set from the validated values in __init__
    amplitude: float
    bandwidth: float
    components: int
    ramp_duration: float
    t0: float

    def __init__(
        self,
        path_seed: int = 0,
        amplitude: float = 0.06,
        bandwidth: float = 0.5,
        components: int = 6,
        ramp_duration: float = 2.0,
        t0: float = 0.0,
        half_width: float = PLATE_HALF_WIDTH,
    ) -> None:
        vals = {
            'path_seed': _count('path_seed', path_seed),
            'amplitude': _num('amplitude', amplitude, nonneg=True),
            'bandwidth': _num('bandwidth', bandwidth, positive=True),
            'components': _count('components', components, minimum=1),
            'ramp_duration': _num('ramp_duration', ramp_duration, nonneg=True),
            't0': _num('t0', t0),
        }
        super().__init__(vals, half_width)
        for k, v in vals.items():
            setattr(self, k, v)
        # the sum of the amplitudes bounds |x| (the ramp is within [0, 1]): the bound the check sees
        self._check_bound(self.amplitude, self.amplitude, self._shape('amplitude'))
        rng = np.random.default_rng(self.path_seed)
        axes = []
        for _ in range(2):  # x, then y
            freq = self.bandwidth * (1.0 - rng.random(self.components))  # in (0, bandwidth]
            phase = rng.uniform(0.0, 2.0 * math.pi, self.components)
            weight = rng.uniform(0.5, 1.0, self.components)
            amp = self.amplitude * weight / weight.sum()
            axes.append(tuple(zip(amp.tolist(), (2.0 * math.pi * freq).tolist(), phase.tolist(), strict=True)))
        #: per axis, (amplitude m, angular frequency rad/s, phase rad) of each component
        self.components_xy = tuple(axes)

    def _rows(self, t: float) -> tuple:
        tr = t - self.t0
        rows = []
        for comps in self.components_xy:
            acc = [0.0] * 5
            for amp, omega, phase in comps:
                for k, v in enumerate(_sin_derivs(amp, omega, phase, tr)):
                    acc[k] += v
            row = tuple(acc)
            if self.ramp_duration > 0.0:
                row = _product(_ramp(t, self.t0, self.ramp_duration), row)
            rows.append(row)
        return tuple(rows)

    def sample_many(self, t) -> np.ndarray:
        t = _times(t)
        return self._sinusoids_many(t, self.components_xy, (0.0, 0.0), self.ramp_duration, self.t0)


def _count(name: str, value, *, minimum: int = 0) -> int:
    """A whole number >= minimum; an integral float (a ROS double, argparse's float) is one."""
    number = _num(name, value)
    if number != int(number) or number < minimum:
        raise ValueError(f'trajectory parameter {name} must be a whole number >= {minimum}, got {value!r}')
    return int(number)


_FACTORIES: dict[str, Callable[..., Trajectory]] = {
    'fixed': FixedPoint,
    'circle': Circle,
    'figure8': FigureEight,
    'square': SmoothSquare,
    'wander': Wander,
}


def make_trajectory(kind: str, **params) -> Trajectory:
    """A trajectory by name (one of KINDS); unknown names/params -> ValueError."""
    factory = _FACTORIES.get(kind)
    if factory is None:
        raise ValueError(f'unknown trajectory kind {kind!r}; known: {", ".join(KINDS)}')
    try:
        return factory(**params)
    except TypeError as exc:  # unexpected keyword
        raise ValueError(f'bad parameters for {kind!r} trajectory: {exc}') from None


def scenario_trajectory(scenario: Scenario) -> Trajectory:
    """The reference of a named scenario (ballplate_common.scenarios): its kind and parameters."""
    return make_trajectory(scenario.trajectory, **scenario.trajectory_params)
