"""Identifying a plate's parameters from its recorded runs (issue 15): the pure core of
``scripts/identify.sh`` / ``python -m ballplate_bringup.identify`` (no rclpy).

    from ballplate_bringup.identification import extract, identify
    data = extract(load_run('excite.mcap'))          # holds the fit may use, and what was left out
    result = identify([data], start=PlantParams.paper(), free=DEFAULT_FREE)
    result.params, result.std_errors, result.correlation, result.not_identifiable

The data (``extract``): at each control instant t_k of plate/joint_states the plate angles and
rates, the ball's position and velocity on ball/state interpolated to t_k by their own stamps
(sample times, so a camera's delay does not misalign them), and each joint's command on
plate/effort_command answering that sample, held until t_k+1. A hold enters the fit only when
both of its ends have the ball seen and on the plate (``margin`` inside the edge) and its command
was recorded; the rest is left out and said so (``Data.excluded``).

The model (``predict``): eq. 16 with the candidate parameters (ballplate_common.dynamics,
friction and levelling offsets included) driven by what the actuators deliver for the commands:
``torque_scale`` x a first-order lag of time constant ``actuator_time_constant`` (the
integrator's chain without its current quantisation, which is noise here). From each measured
state (s_k, v_k) it predicts the rates ``horizon`` holds later by RK4; the residual is the
measured (v_k+m - v_k)/(m T) minus the predicted one, each row divided by its spread: the
equation error of ballplate_control.model_fit, extended by the actuator and the non-ideal terms.
scipy's ``least_squares`` minimises it over the free parameters, each within bounds: positive
quantities as log-factors on the start (a factor of at most ``LOG_LIMIT`` either way), the others
added to it within their physical range.

What is not identifiable: the standard errors come from the Jacobian at the solution (the
residual's variance, inflated by its integrated autocorrelation time, since neighbouring rows
share their noise), in units of each parameter's typical size (``Parameter.typical``: 10 %
of a positive quantity, or of the hardware profile's size of the others). A parameter whose
standard error exceeds ``RESOLUTION`` of that is not determined by these runs: the direction of
the covariance it lies along is reported (the parameters that move together, e.g. the torque
scale with every inertia and the ball's mass: the plate's rows are linear in them, so only their
ratios are seen unless one is fixed), the parameter of that direction first in ``FIX_ORDER`` is
held at its start value, and the fit is repeated until every free parameter is determined.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import butter, filtfilt

from ballplate_common import interfaces as itf
from ballplate_common.actuation import CURRENT_UNIT_A
from ballplate_common.dynamics import model_accelerations
from ballplate_common.metrics import DEFAULT_PLATE_HALF_SIZE_M
from ballplate_common.params import PlantParams
from ballplate_control.model_fit import rk4_step
from ballplate_record.bag import RunData

#: a positive quantity is fitted as a log-factor within +-ln(3) of its start
LOG_LIMIT = math.log(3.0)
#: a parameter is identifiable when its standard error is below this fraction of its typical size
#: (three standard errors within it: a factor of two for a positive quantity)
RESOLUTION = 1.0 / 3.0


@dataclass(frozen=True)
class Parameter:
    name: str
    log: bool  #: fitted as a log-factor on the start value (positive quantities)
    typical: float  #: its size, for the additive ones (the hardware profile's order of magnitude)
    lower: float = 0.0  #: bounds of the additive ones
    upper: float = 0.0
    what: str = ''


PARAMETERS: dict[str, Parameter] = {
    p.name: p
    for p in (
        Parameter('m_b', True, 1.0, what='ball mass'),
        Parameter('r', True, 1.0, what='ball radius'),
        Parameter('I_b', True, 1.0, what='ball inertia'),
        Parameter('I_px', True, 1.0, what='plate inertia about x'),
        Parameter('I_py', True, 1.0, what='plate inertia about y'),
        Parameter('I_pz', True, 1.0, what='plate inertia about z'),
        Parameter('torque_scale', True, 1.0, what='delivered / commanded torque'),
        Parameter('rolling_resistance', False, 0.02, 0.0, 0.3, 'ball rolling resistance'),
        Parameter('joint_viscous_friction', False, 0.002, 0.0, 0.1, 'joint viscous friction'),
        Parameter('joint_coulomb_friction', False, 0.005, 0.0, 0.2, 'joint Coulomb friction'),
        Parameter('level_offset_x', False, 0.02, -0.15, 0.15, 'levelling offset x'),
        Parameter('level_offset_y', False, 0.02, -0.15, 0.15, 'levelling offset y'),
        Parameter('actuator_time_constant', False, 0.004, 0.0, 0.05, 'actuator lag'),
    )
}
DEFAULT_FREE = tuple(PARAMETERS)
#: which parameter of a flat direction is held at its start value: the one a user knows best
#: first (the driver's eq. 53, a weighed ball, a measured radius), the plate's own last
FIX_ORDER = (
    'torque_scale',
    'm_b',
    'r',
    'I_b',
    'I_pz',
    'actuator_time_constant',
    'joint_coulomb_friction',
    'joint_viscous_friction',
    'rolling_resistance',
    'I_px',
    'I_py',
    'level_offset_x',
    'level_offset_y',
)


def drawn_plant(seed: int, spread: float = 0.3, base: PlantParams | None = None) -> PlantParams:
    """A plate nobody measured, for the ground truth test and bench/bench_identify.py: `base`
    (default the hardware profile) with every identifiable parameter multiplied by a factor drawn
    in [1 - spread, 1 + spread], the levelling offsets with a random sign."""
    rng = np.random.default_rng(seed)
    base = base if base is not None else PlantParams.named('hardware')
    values = {}
    for name in PARAMETERS:
        value = getattr(base, name) * rng.uniform(1.0 - spread, 1.0 + spread)
        if name.startswith('level_offset'):
            value = abs(value) * rng.choice((-1.0, 1.0))
        values[name] = float(value)
    return base.replace(**values)


class IdentifyError(ValueError):
    """Input the identification cannot use, or a fit that failed: a message for the user."""


# ----------------------------------------------------------------------------- data
@dataclass
class Segment:
    """Consecutive usable holds: states, rates (N+1, 4) = (x, y, theta_x, theta_y) and their
    rates; commands (N, 2) = (tau_x, tau_y) held over each; `previous`: the command before the
    first hold (the lag's state at the start), else the first one."""

    t: np.ndarray  #: (N+1,) s since the bag's origin
    states: np.ndarray
    rates: np.ndarray
    commands: np.ndarray
    previous: np.ndarray

    @property
    def holds(self) -> int:
        return int(self.commands.shape[0])


@dataclass
class Data:
    source: str
    period: float
    segments: list[Segment]
    excluded: list[str] = field(default_factory=list)  #: what was left out, and why
    metadata: dict[str, str] = field(default_factory=dict)
    duration: float = 0.0
    #: (t, position (M, 2)) of ground_truth/ball/state when the bag has it (a simulated run)
    truth: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def holds(self) -> int:
        return sum(s.holds for s in self.segments)


def _unique(t: np.ndarray, *values: np.ndarray) -> tuple[np.ndarray, ...]:
    """Samples sorted by time, the first of each repeated stamp kept (a delayed sensor repeats
    its first sample's stamp until its delay has passed)."""
    order = np.argsort(t, kind='stable')
    t = t[order]
    keep = np.concatenate(([True], np.diff(t) > 0))
    return (t[keep], *(v[order][keep] for v in values))


def _spans(mask: np.ndarray, t: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) times of the runs of True in mask."""
    out, k, n = [], 0, mask.size
    while k < n:
        if mask[k]:
            j = k
            while j + 1 < n and mask[j + 1]:
                j += 1
            out.append((float(t[k]), float(t[j])))
            k = j + 1
        else:
            k += 1
    return out


def _describe(spans: list[tuple[float, float]], why: str) -> str:
    text = ', '.join(f'{a:.2f}-{b:.2f} s' for a, b in spans[:5]) + (
        f' and {len(spans) - 5} more' if len(spans) > 5 else ''
    )
    return f'{why}: {text}'


def extract(
    run: RunData,
    half_size: float = DEFAULT_PLATE_HALF_SIZE_M,
    margin: float = 0.01,
    min_holds: int = 50,
) -> Data:
    """The holds of a recorded run the fit may use (module doc); IdentifyError when the bag lacks
    the topics or has too few usable holds."""
    name = str(run.path)
    needed = {
        itf.TOPIC_BALL_STATE: 'the ball',
        itf.TOPIC_JOINT_STATES: 'the plate angles and rates',
        f'{itf.TOPIC_EFFORT_COMMAND}:{itf.JOINT_X}': 'the commands (plate_x)',
        f'{itf.TOPIC_EFFORT_COMMAND}:{itf.JOINT_Y}': 'the commands (plate_y)',
    }
    absent = [
        f'{topic.split(":")[0]} ({what})' for topic, what in needed.items() if not len(run.series.get(topic, []) or [])
    ]
    if absent:
        raise IdentifyError(
            f'{name}: no messages on {", ".join(dict.fromkeys(absent))}; identification needs '
            'ball/state, plate/joint_states and plate/effort_command (docs/identification.md)'
        )
    joints = run.series[itf.TOPIC_JOINT_STATES]
    tj, theta, omega = _unique(joints.t, joints['theta'], joints['omega'])
    if tj.size < 3:
        raise IdentifyError(f'{name}: {tj.size} joint states; too short to identify anything')
    period = float(np.median(np.diff(tj)))
    ball = run.series[itf.TOPIC_BALL_STATE]
    tb, pb, vb = _unique(ball.t, ball['p'], ball['v'])
    # the ball at each joint instant, linearly between the two ball samples around it, when they
    # are at most 2.5 ball periods apart (one late or lost sample bridged; else the ball was lost)
    ball_period = float(np.median(np.diff(tb))) if tb.size > 1 else period
    idx = np.searchsorted(tb, tj)
    lo, hi = np.clip(idx - 1, 0, tb.size - 1), np.clip(idx, 0, tb.size - 1)
    exact = (hi < tb.size) & (np.abs(tb[hi] - tj) < 1e-6)
    lo = np.where(exact, hi, lo)
    gap = tb[hi] - tb[lo]
    seen = exact | ((tb[lo] <= tj) & (tb[hi] >= tj) & (gap > 0) & (gap <= 2.5 * ball_period + 1e-9))
    w = np.where(exact | (gap <= 0), 0.0, (tj - tb[lo]) / np.where(gap > 0, gap, 1.0))[:, None]
    position = (1 - w) * pb[lo] + w * pb[hi]
    velocity = (1 - w) * vb[lo] + w * vb[hi]
    finite = np.all(np.isfinite(theta), axis=1) & np.all(np.isfinite(omega), axis=1)
    finite &= np.all(np.isfinite(position), axis=1) & np.all(np.isfinite(velocity), axis=1)
    on_plate = np.all(np.abs(position) < half_size - margin, axis=1)
    # each joint's command answering sample k (stamped with it, or just after it)
    commands = np.full((tj.size, 2), np.nan)
    for j, joint in enumerate((itf.JOINT_X, itf.JOINT_Y)):
        series = run.series[f'{itf.TOPIC_EFFORT_COMMAND}:{joint}']
        tc, effort = _unique(series.t, series['effort'])
        at = np.clip(np.searchsorted(tc, tj - 1e-6), 0, tc.size - 1)
        ok = np.abs(tc[at] - tj) < 0.5 * period
        commands[ok, j] = effort[at[ok]]
    answered = np.all(np.isfinite(commands), axis=1)
    good = seen & finite & on_plate
    # a hold lasts what its instants say (a real-time run's jitter: the model integrates each hold
    # over its own length), up to 3.5 periods
    usable = good[:-1] & good[1:] & answered[:-1] & (np.diff(tj) < 3.5 * period)
    excluded = []
    for mask, why in (
        (~seen, 'ball lost (no ball/state around the instant)'),
        (seen & ~on_plate, f'ball off the plate (beyond {half_size - margin:.3f} m)'),
        (seen & on_plate & ~finite, 'values not finite'),
        (good & ~answered, 'no command recorded'),
    ):
        spans = _spans(mask, tj)
        if spans:
            excluded.append(_describe(spans, why))
    segments = []
    short, short_holds = 0, 0
    for start, end in _spans(usable, np.arange(usable.size)):
        a, b = int(start), int(end) + 1  # holds a..b-1, instants a..b
        if b - a < min_holds:
            short, short_holds = short + 1, short_holds + (b - a)
            continue
        states = np.column_stack((position[a : b + 1], theta[a : b + 1]))
        rates = np.column_stack((velocity[a : b + 1], omega[a : b + 1]))
        previous = commands[a - 1] if a > 0 and answered[a - 1] else commands[a]
        segments.append(Segment(tj[a : b + 1].copy(), states, rates, commands[a:b].copy(), previous.copy()))
    if short:
        excluded.append(
            f'{short} stretch(es) of fewer than {min_holds} usable holds between those ({short_holds} holds, '
            f'{short_holds * period:.1f} s)'
        )
    truth_series = run.series.get(itf.TOPIC_GROUND_TRUTH)
    truth = None
    if truth_series is not None and len(truth_series):
        t_truth, p_truth = _unique(truth_series.t, truth_series['p'])
        truth = (t_truth, p_truth)
    data = Data(name, period, segments, excluded, dict(run.metadata.get('ballplate', {})), float(tj[-1] - tj[0]), truth)
    if data.holds < min_holds:
        raise IdentifyError(
            f'{name}: {data.holds} usable holds ({data.holds * period:.1f} s); at least {min_holds} '
            f'({min_holds * period:.1f} s) are needed' + (f' ({"; ".join(excluded)})' if excluded else '')
        )
    return data


# ----------------------------------------------------------------------------- the model
def chain_torque(commands: np.ndarray, states: np.ndarray, params: PlantParams) -> np.ndarray:
    """What the motor chain makes of commanded plate torques (N, 2) at the plate angles of
    `states` (N, 4): the integrator's stages 1-2 (ballplate_sim.integrator; saturation at
    torque_limit, then with ``motor_chain`` the linkage, eq. 53 inverted, 2.69 mA register units
    clamped at the current limit, eq. 53 forward), vectorised. The current's rounding is a
    deterministic function of the command: left out of the model, it biased a noise-free fit
    (I_px +26 %, the joint Coulomb friction -14 %; docs/identification.md)."""
    c = np.clip(commands, -params.torque_limit, params.torque_limit)
    if not params.motor_chain:
        return c
    act = params.actuation()
    limit_units = int(act.current_limit / CURRENT_UNIT_A + 1e-9)
    out = np.empty_like(c)
    for j, (angle, cross) in enumerate(((2, 3), (3, 2))):
        motor_angle = states[: c.shape[0], angle] / act.ratio
        cosines = np.cos(motor_angle) * np.cos(states[: c.shape[0], cross])
        tau_m = act.ratio * c[:, j] / cosines
        current = np.sign(tau_m) * (np.abs(tau_m) + act.torque_offset) / act.torque_per_amp
        units = np.clip(np.round(current / CURRENT_UNIT_A), -limit_units, limit_units)
        delivered = act.torque_per_amp * np.abs(units * CURRENT_UNIT_A) - act.torque_offset
        delivered_m = np.where(delivered > 0.0, np.sign(units) * delivered, 0.0)
        out[:, j] = delivered_m * cosines / act.ratio
    return out


def through_chain(segment: Segment, params: PlantParams) -> Segment:
    """The segment with its commands replaced by what the motor chain delivers (chain_torque;
    the command before the segment at the first instant's angles)."""
    delivered = chain_torque(segment.commands, segment.states, params)
    previous = chain_torque(segment.previous[None, :], segment.states[:1], params)[0]
    return dataclasses.replace(segment, commands=delivered, previous=previous)


def delivered_torque(segment: Segment, time_constant: float) -> tuple[np.ndarray, np.ndarray]:
    """(L (N, 2), a (N,)): the lag's state at the start of each hold and exp(-T_k/tc) of each
    hold's length T_k (0 without a lag); within hold k the plate gets torque_scale (c_k + (L_k -
    c_k) exp(-s/tc)), s in [0, T_k)."""
    c = segment.commands
    if time_constant <= 0.0:
        return c.copy(), np.zeros(c.shape[0])
    a = np.exp(-np.diff(segment.t) / time_constant)
    # L_k+1 = a_k L_k + (1 - a_k) c_k from L_0 = the command before the segment
    state = np.empty_like(c)
    level = np.array(segment.previous, dtype=float)
    for k in range(c.shape[0]):
        state[k] = level
        level = c[k] + (level - c[k]) * a[k]
    return state, a


def predict(
    params: PlantParams,
    segment: Segment,
    period: float,
    horizon: int,
    substeps: int,
    start: int = 0,
) -> np.ndarray:
    """The rates predicted `horizon` holds after each measured state k (k = start..N-horizon),
    under what the actuators deliver (module doc): (N - horizon + 1 - start, 4)."""
    rows = np.arange(start, segment.holds - horizon + 1)
    return _advance(params, segment, period, horizon, substeps, rows)[1]


def predict_positions(
    params: PlantParams, segment: Segment, period: float, horizon: int, stride: int, substeps: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Open loop from the (low-passed) measured state at every `stride`-th instant, under the
    recorded commands: (predicted, measured ball positions (M, 2) `horizon` holds later, their times)."""
    start = through_chain(smoothed(segment, period, SMOOTH_HZ), params)  # `period`: the bag's nominal one
    rows = np.arange(0, segment.holds - horizon + 1, stride)
    q, _ = _advance(params, start, period, horizon, substeps, rows)
    return q[:, :2], segment.states[rows + horizon, :2], segment.t[rows + horizon]


def _advance(
    params: PlantParams, segment: Segment, period: float, horizon: int, substeps: int, rows: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(q, v) `horizon` holds after the measured states `rows`, by RK4 in `substeps` per hold, each
    hold over its own length (the instants' stamps; `period` unused, kept for the callers' form)."""
    accelerations = model_accelerations(params)
    lag, _ = delivered_torque(segment, params.actuator_time_constant)
    lengths = np.diff(segment.t)
    q, v = segment.states[rows].copy(), segment.rates[rows].copy()
    tc = params.actuator_time_constant
    k_scale = params.torque_scale
    for i in range(horizon):
        c = segment.commands[rows + i]
        l0 = lag[rows + i]
        h = (lengths[rows + i] / substeps)[:, None]

        def torque(s: np.ndarray, c=c, l0=l0) -> np.ndarray:
            if tc <= 0.0:
                return k_scale * c
            return k_scale * (c + (l0 - c) * np.exp(-s / tc))

        for sub in range(substeps):
            s0 = sub * h
            q, v = rk4_step(accelerations, q, v, h, torque(s0), torque(s0 + 0.5 * h), torque(s0 + h))
    return q, v


def with_values(start: PlantParams, names: Sequence[str], z: np.ndarray) -> PlantParams:
    """`start` with each named parameter moved by its entry of z: x exp(z) for a positive
    quantity, + z x typical for the others."""
    values = {}
    for name, zi in zip(names, z, strict=True):
        p = PARAMETERS[name]
        base = getattr(start, name)
        values[name] = base * math.exp(float(zi)) if p.log else base + float(zi) * p.typical
    return dataclasses.replace(start, **values)


def _bounds(start: PlantParams, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    lower, upper = [], []
    for name in names:
        p = PARAMETERS[name]
        if p.log:
            lower.append(-LOG_LIMIT)
            upper.append(LOG_LIMIT)
        else:
            base = getattr(start, name)
            lower.append((p.lower - base) / p.typical)
            upper.append((p.upper - base) / p.typical)
    return np.array(lower), np.array(upper)


# ----------------------------------------------------------------------------- the fit
#: the ball's state the predictions start from is low-passed (zero phase) at this cut-off: a
#: camera's velocity noise in the model's inputs biases what acts through it, the rolling
#: resistance above all (its sign flips with a noisy slow ball). Measured on a 60 s excite run
#: with 0.01 m/s of velocity noise (docs/identification.md): a true 0.012 came out 0.019 raw,
#: 0.0133 at 8 Hz, 0.0124 at 4 Hz, 0.0121 at 2 Hz, where the filter began to bias the plate
#: inertias through the ball's gravity torque (I_py -5 %). The rows compared stay the raw rates.
SMOOTH_HZ = 4.0


def smoothed(segment: Segment, period: float, cutoff_hz: float) -> Segment:
    """The segment with its ball position and velocity (columns 0, 1) low-passed forward and
    backward (second-order Butterworth at `cutoff_hz`; 0 or a cut-off at Nyquist: unchanged)."""
    nyquist = 0.5 / period
    if cutoff_hz <= 0.0 or cutoff_hz >= nyquist or segment.states.shape[0] < 16:
        return segment
    b, a = butter(2, cutoff_hz / nyquist)
    states, rates = segment.states.copy(), segment.rates.copy()
    states[:, :2] = filtfilt(b, a, states[:, :2], axis=0)
    rates[:, :2] = filtfilt(b, a, rates[:, :2], axis=0)
    return dataclasses.replace(segment, states=states, rates=rates)


@dataclass
class Problem:
    """The residual of every segment of every bag, for one set of free parameters."""

    data: list[Data]
    start: PlantParams
    names: tuple[str, ...]
    horizon: int = 5
    substeps: int = 2
    skip: int = 2  #: holds at each segment's start left out of the rows (the lag's unknown start)
    #: cut-off of the zero-phase low-pass of the ball's state the predictions start from, Hz (0: raw)
    smooth_hz: float = SMOOTH_HZ

    def __post_init__(self) -> None:
        self.measured = []
        self.starts: list[Segment] = []
        for d in self.data:
            for seg in d.segments:
                m = self.horizon
                elapsed = (seg.t[m:] - seg.t[:-m])[:, None]
                self.measured.append(((seg.rates[m:] - seg.rates[:-m]) / elapsed)[self.skip :])
                # the chain's output depends on no fitted parameter: once, here
                self.starts.append(through_chain(smoothed(seg, d.period, self.smooth_hz), self.start))
        stacked = np.concatenate(self.measured)
        self.scale = np.std(stacked, axis=0) + 1e-12
        self.rows = int(stacked.shape[0])

    def residual_of(self, params: PlantParams) -> np.ndarray:
        out = []
        i = 0
        for d in self.data:
            for _ in d.segments:
                seg = self.starts[i]
                predicted = predict(params, seg, d.period, self.horizon, self.substeps, self.skip)
                rows = slice(self.skip, seg.holds - self.horizon + 1)
                elapsed = (seg.t[self.skip + self.horizon :] - seg.t[rows])[:, None]
                change = (predicted - seg.rates[rows]) / elapsed
                out.append((self.measured[i] - change) / self.scale)
                i += 1
        return np.concatenate(out)

    def residual(self, z: np.ndarray) -> np.ndarray:
        try:
            params = with_values(self.start, self.names, z)
        except (ValueError, TypeError):  # a candidate outside PlantParams' ranges
            return np.full(4 * self.rows, 1e3)
        r = self.residual_of(params).reshape(-1)
        if not np.all(np.isfinite(r)):  # a candidate the model cannot integrate
            return np.full(r.size, 1e3)
        return r


def autocorrelation_time(residual: np.ndarray, max_lag: int = 50) -> float:
    """1 + 2 sum of the autocorrelations up to the first lag below 0.05 (per column, the largest):
    how many rows carry the information of one independent row."""
    worst = 1.0
    for col in residual.T:
        col = col - col.mean()
        var = float(col @ col)
        if var <= 0:
            continue
        total = 1.0
        for lag in range(1, min(max_lag, col.size // 4)):
            rho = float(col[:-lag] @ col[lag:]) / var
            if rho < 0.05:
                break
            total += 2.0 * rho
        worst = max(worst, total)
    return worst


@dataclass
class Result:
    params: PlantParams  #: the start with the identified values
    free: tuple[str, ...]  #: the parameters identified
    fixed: dict[str, str]  #: parameters held at their start value -> why
    std_errors: dict[str, float]  #: of each identified parameter, in its own units
    correlation: np.ndarray  #: of the identified parameters, in `free`'s order
    rms: float  #: RMS of the scaled residual (1: the rows' own spread)
    rms_start: float  #: the same at the start
    holds: int
    evaluations: int
    converged: bool
    message: str
    autocorrelation_time: float
    start: PlantParams

    def table(self) -> list[dict[str, Any]]:
        rows = []
        for name in PARAMETERS:
            if name in self.free:
                se = self.std_errors[name]
                rows.append(
                    {
                        'name': name,
                        'value': getattr(self.params, name),
                        'std_error': se,
                        'start': getattr(self.start, name),
                        'identified': True,
                    }
                )
            elif name in self.fixed:
                rows.append(
                    {
                        'name': name,
                        'value': getattr(self.params, name),
                        'std_error': None,
                        'start': getattr(self.start, name),
                        'identified': False,
                        'why': self.fixed[name],
                    }
                )
        return rows


def central_jacobian(problem: Problem, z: np.ndarray, step: float = 1e-4) -> np.ndarray:
    """d residual / d z by central differences (the fit's own forward differences blur the
    model's exact symmetries to ~1e-10 of the largest curvature; these keep them near 1e-13)."""
    lower, upper = _bounds(problem.start, problem.names)
    columns = []
    for i in range(z.size):
        hi, lo = z.copy(), z.copy()
        hi[i] = min(z[i] + step, upper[i])
        lo[i] = max(z[i] - step, lower[i])
        columns.append((problem.residual(hi) - problem.residual(lo)) / (hi[i] - lo[i]))
    return np.column_stack(columns)


#: an eigenvalue of J^T J below this fraction of the largest is an exact symmetry of the model
STRUCTURAL = 1e-9


def identify(
    data: Sequence[Data],
    start: PlantParams,
    free: Sequence[str] = DEFAULT_FREE,
    fixed: Mapping[str, float] | None = None,
    horizon: int = 5,
    substeps: int = 2,
) -> Result:
    """Fit the `free` parameters (module doc) on every segment of `data`, from `start` with
    `fixed` values set first; the not identifiable ones are held at their start value, named."""
    unknown = [n for n in (*free, *(fixed or {})) if n not in PARAMETERS]
    if unknown:
        raise IdentifyError(f'unknown parameter(s) {", ".join(unknown)}; identifiable: {", ".join(PARAMETERS)}')
    if not data:
        raise IdentifyError('no bag to identify from')
    if fixed:
        try:
            held_values: dict[str, Any] = {k: float(v) for k, v in fixed.items()}
            start = dataclasses.replace(start, **held_values)
        except (ValueError, TypeError) as exc:
            raise IdentifyError(f'--fix: {exc}') from None
    names = tuple(n for n in PARAMETERS if n in free and n not in (fixed or {}))
    held: dict[str, str] = {n: 'fixed by the user (--fix)' for n in (fixed or {})}
    held.update({n: 'not asked for (--params)' for n in PARAMETERS if n not in free and n not in held})
    if not names:
        raise IdentifyError('no parameter left to identify')
    z_all = dict.fromkeys(names, 0.0)
    rms_start = None
    evaluations = 0
    while True:
        problem = Problem(list(data), start, names, horizon, substeps)
        if rms_start is None:
            rms_start = float(np.sqrt(np.mean(problem.residual(np.zeros(len(names))) ** 2)))
        lower, upper = _bounds(start, names)
        span = upper - lower
        z0 = np.clip([z_all[n] for n in names], lower + 1e-6 * span, upper - 1e-6 * span)
        sol = least_squares(
            problem.residual, z0, bounds=(lower, upper), x_scale=1.0, diff_step=1e-5, ftol=1e-10, max_nfev=200
        )
        evaluations += int(sol.nfev)
        if not np.all(np.isfinite(sol.fun)) or float(np.sqrt(np.mean(sol.fun**2))) >= 1e3 - 1:
            raise IdentifyError(
                'the fit diverged: no parameters within their bounds let the model follow the data '
                '(is the start model far off, or are the bags not of this plant?); nothing written'
            )
        if sol.status == 0:  # max_nfev
            raise IdentifyError(f'the fit did not converge in {sol.nfev} evaluations; nothing written')
        z_all.update(zip(names, sol.x, strict=True))
        jac = central_jacobian(problem, np.asarray(sol.x))
        evaluations += 2 * len(names)
        info = jac.T @ jac
        w, v = np.linalg.eigh(info)
        if len(names) > 1 and w[0] < STRUCTURAL * w[-1]:
            # the direction as relative changes, so that a friction moving with the masses counts as
            # much as they do
            here = with_values(start, names, np.asarray(sol.x))
            relative = np.array([_relative(n, c, here) for n, c in zip(names, v[:, 0], strict=True)])
            members = [n for n, c in zip(names, relative, strict=True) if abs(c) >= 0.3 * np.abs(relative).max()]
            chosen = next(n for n in FIX_ORDER if n in members)
            others = ', '.join(m for m in members if m != chosen)
            held[chosen] = (
                f'the model is unchanged when it and {others} are scaled together (an exact symmetry: '
                'these runs fix only their ratios); held at its start value, so the others are '
                'relative to it: fix a measured one instead (e.g. --fix m_b=<weighed mass>)'
            )
            names = tuple(n for n in names if n != chosen)
            z_all.pop(chosen)
            continue
        dof = max(1, jac.shape[0] - jac.shape[1])
        residual = np.asarray(sol.fun)
        tau = autocorrelation_time(residual.reshape(-1, 4))
        cov = np.linalg.inv(info) * float(residual @ residual) / dof * tau
        se_z = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        if not np.any(se_z > RESOLUTION) or len(names) == 1:
            break
        worst = int(np.argmax(se_z))
        d = np.sqrt(np.diag(cov))
        corr = cov / np.outer(d, d)
        partners = [n for i, n in enumerate(names) if i != worst and abs(corr[worst, i]) > 0.9]
        candidates = [names[worst]] + [n for n in partners if se_z[names.index(n)] > RESOLUTION]
        chosen = next(n for n in FIX_ORDER if n in candidates)
        text = _se_text(chosen, float(se_z[names.index(chosen)]))
        if partners and chosen != names[worst] or (partners and chosen == names[worst]):
            mates = [n for n in [names[worst], *partners] if n != chosen]
            held[chosen] = (
                f'determined only together with {", ".join(mates)} (correlation > 0.9): standard error '
                f'{text}; held at its start value'
            )
        else:
            held[chosen] = f'these runs hardly excite it: standard error {text}; held at its start value'
        names = tuple(n for n in names if n != chosen)
        z_all.pop(chosen)
    params = with_values(start, names, np.asarray(sol.x))
    std = {}
    for i, name in enumerate(names):
        p = PARAMETERS[name]
        std[name] = float(se_z[i] * (getattr(params, name) if p.log else p.typical))
    d = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    return Result(
        params=params,
        free=names,
        fixed={n: held[n] for n in PARAMETERS if n in held},
        std_errors=std,
        correlation=cov / np.outer(d, d),
        rms=float(np.sqrt(np.mean(sol.fun**2))),
        rms_start=float(rms_start),
        holds=sum(d_.holds for d_ in data),
        evaluations=evaluations,
        converged=bool(sol.success),
        message=str(sol.message),
        autocorrelation_time=tau,
        start=start,
    )


def _relative(name: str, dz: float, params: PlantParams) -> float:
    """A step dz of parameter `name` as a relative change of its value."""
    p = PARAMETERS[name]
    if p.log:
        return dz
    return dz * p.typical / max(abs(getattr(params, name)), 1e-3 * p.typical)


def _se_text(name: str, se_z: float) -> str:
    p = PARAMETERS[name]
    if p.log:
        return f'{100 * se_z:.0f} % of its value'
    return f'{se_z * p.typical:.3g} against a typical size of {p.typical:g}'
