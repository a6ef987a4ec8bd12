"""Online identification of the plant's rigid-body parameters by equation error (issue 14's
``adaptive`` controller): the model whose inverse dynamics the feedforward is built from.

    from ballplate_control.model_fit import SampleLog, fit_factors
    log = SampleLog(capacity)                      # what the controller measured and commanded
    log.add(state, rate, command)                  # state = (x, y, theta_x, theta_y), rate = d/dt
    result = fit_factors(model_for, design, *log.window(n), period, horizon=5)
    result.params                                  # PlantParams: design x exp(log-factors)
    result.factors()                               # {'m_b': 1.19, ...}

The data: at each control instant t_k the measured state s_k = (x, y, theta_x, theta_y), its
rates v_k and the command tau_k held over [t_k, t_k+1) (zero-order hold). A candidate model
(eq. 16 with the candidate parameters, ``model_for(params)`` -> batched forward dynamics, as
``inverse_dynamics`` takes them) predicts the rates at t_k+m from the measured (s_k, v_k) under
the m held commands, by RK4 (``substeps`` per hold). The residual is the measured
(v_k+m - v_k) / (m T) minus the predicted one, each of the four rows divided by its spread over
the window; scipy's ``least_squares`` minimises it over the log-factors of ``FACTOR_NAMES`` on
the design model, each bounded to +-``limit`` (a fit must stay in a physical range: measurement
noise alone drove an unbounded fit to a singular inverse in the exploration).

Why this form (measured in the exploration, explore/adaptive on branch ``adapt``): the trapezoid
(v_k+1 - v_k)/T ~ (f(s_k) + f(s_k+1))/2 has a quadrature bias of ~3e-4 relative that cost the
feedforward 10x (0.023 vs 0.002 mm); the RK4 prediction has none. One hold divides the camera's
velocity noise (0.01 m/s) by T = 0.01 s: 1.4 m/s^2 against a ~2 m/s^2 signal; a horizon of 5
holds divides it by 5 and reaches the noise-limited bound.

What the fit cannot see: the ball rows fix I_b / (m_b r^2) and r enters them weakly, so r and I_b
may wander together; the inverse depends on the same combination, so that costs no accuracy.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from ballplate_common.params import PlantParams

from .inverse_dynamics import Accelerations

#: the parameters fitted, as log-factors on the design model (eq. 16's rigid-body terms)
FACTOR_NAMES = ('m_b', 'r', 'I_b', 'I_px', 'I_py', 'I_pz')
#: eq. 16's non-ideal terms (ballplate_common.dynamics), fitted additively on the design's values when
#: asked (``non_ideal=True``): name -> (least_squares' scale, lowest value, highest value)
NON_IDEAL_TERMS = {
    'rolling_resistance': (0.01, 0.0, 0.2),
    'joint_viscous_friction': (0.001, 0.0, 0.1),
    'joint_coulomb_friction': (0.003, 0.0, 0.2),
    'level_offset_x': (0.01, -0.1, 0.1),
    'level_offset_y': (0.01, -0.1, 0.1),
}

#: candidate parameters -> eq. 16's forward dynamics on N states (the runner's
#: ballplate_bringup.experiment.plant_accelerations)
ModelFactory = Callable[[PlantParams], Accelerations]


def parameter_names(non_ideal: bool) -> tuple[str, ...]:
    return FACTOR_NAMES + (tuple(NON_IDEAL_TERMS) if non_ideal else ())


def with_factors(base: PlantParams, x) -> PlantParams:
    """`base` with each of FACTOR_NAMES multiplied by exp(its entry of x) and, when x is longer,
    each NON_IDEAL_TERMS entry replaced by base's value + its entry."""
    x = np.asarray(x, dtype=float)
    if x.shape not in ((len(FACTOR_NAMES),), (len(FACTOR_NAMES) + len(NON_IDEAL_TERMS),)):
        raise ValueError(
            f'{len(FACTOR_NAMES)} log-factors ({", ".join(FACTOR_NAMES)}), optionally + '
            f'{len(NON_IDEAL_TERMS)} non-ideal terms, needed; got shape {x.shape}'
        )
    values = {name: getattr(base, name) * math.exp(f) for name, f in zip(FACTOR_NAMES, x, strict=False)}
    for name, added in zip(NON_IDEAL_TERMS, x[len(FACTOR_NAMES) :], strict=False):
        values[name] = getattr(base, name) + float(added)
    return dataclasses.replace(base, **values)


def rk4_hold(
    accelerations: Accelerations, q: np.ndarray, v: np.ndarray, tau: np.ndarray, period: float, substeps: int
) -> tuple[np.ndarray, np.ndarray]:
    """The states (q, v) of N rows one hold later under the held torques tau (N, 2): classical
    RK4 in `substeps` steps of period / substeps."""
    h = period / substeps
    for _ in range(substeps):
        q, v = rk4_step(accelerations, q, v, h, tau, tau, tau)
    return q, v


def rk4_step(accelerations: Accelerations, q, v, h, tau_start, tau_mid, tau_end) -> tuple[np.ndarray, np.ndarray]:
    """One classical RK4 step of q'' = a(q, q', tau) over h (a number, or (N, 1) per row) with the
    torque at the step's start, middle and end (the same three for a held torque: rk4_hold; an
    actuator lag's values within the hold: ballplate_bringup.identification)."""
    k1v = accelerations(q, v, tau_start)
    k2v = accelerations(q + 0.5 * h * v, v + 0.5 * h * k1v, tau_mid)
    k3v = accelerations(q + 0.5 * h * (v + 0.5 * h * k1v), v + 0.5 * h * k2v, tau_mid)
    k4v = accelerations(q + h * (v + 0.5 * h * k2v), v + h * k3v, tau_end)
    return q + h * v + h * h / 6.0 * (k1v + k2v + k3v), v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)


def predicted_rate_change(
    accelerations: Accelerations,
    states: np.ndarray,
    rates: np.ndarray,
    commands: np.ndarray,
    period: float,
    horizon: int,
    substeps: int,
) -> np.ndarray:
    """(v_k+m - v_k) / (m T) predicted from each measured (s_k, v_k), k = 0..N-m, under the held
    commands tau_k..tau_k+m-1 (states, rates (N+1, 4); commands (N, 2))."""
    n = commands.shape[0]
    q, v = states[: n - horizon + 1], rates[: n - horizon + 1]
    v0 = v
    for i in range(horizon):
        q, v = rk4_hold(accelerations, q, v, commands[i : n - horizon + 1 + i], period, substeps)
    return (v - v0) / (horizon * period)


@dataclass(frozen=True)
class FitResult:
    x: np.ndarray  #: log-factors of FACTOR_NAMES (+ the non-ideal terms added), on the design
    params: PlantParams  #: the design with x applied (with_factors)
    rms: float  #: RMS of the scaled residual at the solution (1 = the rows' own spread)
    samples: int  #: equations per row
    evaluations: int  #: residual evaluations least_squares made
    #: J^T J of the whole residual at the solution (the window's rows and the prior's): what this
    #: fit and the ones it carried learned about each direction of x (adaptive.memory's prior)
    information: np.ndarray | None = None

    def factors(self) -> dict[str, float]:
        """The rigid-body factors exp(x) and the non-ideal terms' fitted values, by name."""
        out = {name: math.exp(f) for name, f in zip(FACTOR_NAMES, self.x, strict=False)}
        out.update({name: getattr(self.params, name) for name in NON_IDEAL_TERMS if self.x.size > len(FACTOR_NAMES)})
        return out


def fit_factors(
    model_for: ModelFactory,
    design: PlantParams,
    states: np.ndarray,
    rates: np.ndarray,
    commands: np.ndarray,
    period: float,
    *,
    start=None,
    horizon: int = 1,
    substeps: int = 2,
    limit: float = 0.5,
    non_ideal: bool = False,
    prior: tuple[np.ndarray, np.ndarray] | None = None,
) -> FitResult:
    """Least-squares equation-error fit (module doc) on N holds: states, rates (N+1, 4), commands
    (N, 2). `start`: the parameter vector to start from (default 0, the design); `non_ideal`: fit
    NON_IDEAL_TERMS too, each within its range. `prior`: (x_p, H), what earlier windows taught:
    the cost gains (x - x_p)^T H (x - x_p), the batch form of recursive least squares, so that a
    direction this window does not excite stays where earlier data put it instead of wandering
    (H = 0: no prior)."""
    states, rates, commands = (np.asarray(a, dtype=float) for a in (states, rates, commands))
    n = commands.shape[0]
    if states.shape != (n + 1, 4) or rates.shape != (n + 1, 4) or commands.shape != (n, 2):
        raise ValueError(
            f'fit needs states, rates (N+1, 4) and commands (N, 2); got {states.shape}, {rates.shape}, {commands.shape}'
        )
    if horizon < 1 or substeps < 1:
        raise ValueError(f'horizon and substeps must be >= 1, got {horizon}, {substeps}')
    names = parameter_names(non_ideal)
    if n - horizon + 1 < 2 * len(names):
        raise ValueError(f'fit needs at least {2 * len(names) + horizon - 1} holds, got {n}')
    if not (np.all(np.isfinite(states)) and np.all(np.isfinite(rates)) and np.all(np.isfinite(commands))):
        raise ValueError('fit data not finite')
    if not (math.isfinite(limit) and limit > 0):
        raise ValueError(f'limit must be finite and > 0, got {limit!r}')
    m = horizon
    measured = (rates[m:] - rates[:-m]) / (m * period)
    scale = np.std(measured, axis=0) + 1e-9  # rows of m/s^2 and rad/s^2 made comparable

    prior_rows, prior_x = _prior_rows(prior, len(names))

    def residual(x: np.ndarray) -> np.ndarray:
        model = model_for(with_factors(design, x))
        predicted = predicted_rate_change(model, states, rates, commands, period, m, substeps)
        data = ((measured - predicted) / scale).reshape(-1)
        if prior_rows is None:
            return data
        return np.concatenate((data, prior_rows @ (x - prior_x)))

    extra = [NON_IDEAL_TERMS[name] for name in names[len(FACTOR_NAMES) :]]
    design_extra = np.array([getattr(design, name) for name in names[len(FACTOR_NAMES) :]])
    lower = np.concatenate((np.full(len(FACTOR_NAMES), -limit), [lo for _, lo, _ in extra] - design_extra))
    upper = np.concatenate((np.full(len(FACTOR_NAMES), limit), [hi for _, _, hi in extra] - design_extra))
    x_scale = np.concatenate((np.full(len(FACTOR_NAMES), 0.1), [sc for sc, _, _ in extra]))
    x0 = np.zeros(len(names)) if start is None else np.asarray(start, float)
    if x0.shape != (len(names),):
        raise ValueError(f'start needs {len(names)} entries ({", ".join(names)}), got shape {x0.shape}')
    span = upper - lower
    x0 = np.clip(x0, lower + 1e-9 * span, upper - 1e-9 * span)
    sol = least_squares(residual, x0, x_scale=x_scale, diff_step=1e-6, bounds=(lower, upper))
    data_rows = 4 * (n - m + 1)
    return FitResult(
        x=np.array(sol.x),
        params=with_factors(design, sol.x),
        rms=float(np.sqrt(np.mean(sol.fun[:data_rows] ** 2))),
        samples=int(n - m + 1),
        evaluations=int(sol.nfev),
        information=np.asarray(sol.jac.T @ sol.jac),
    )


def _prior_rows(prior, size: int) -> tuple[np.ndarray | None, np.ndarray]:
    """Rows R with R^T R = H (H's symmetric square root; H positive semi-definite) and x_p."""
    if prior is None:
        return None, np.zeros(size)
    x_p, h = (np.asarray(a, dtype=float) for a in prior)
    if x_p.shape != (size,) or h.shape != (size, size) or not (np.all(np.isfinite(x_p)) and np.all(np.isfinite(h))):
        raise ValueError(f'prior needs x ({size},) and H ({size}, {size}), finite; got {x_p.shape}, {h.shape}')
    w, v = np.linalg.eigh(0.5 * (h + h.T))
    if not np.any(w > 0.0):
        return None, x_p
    return np.sqrt(np.clip(w, 0.0, None))[:, None] * v.T, x_p


class SampleLog:
    """The measured states, rates and held commands of a run, appended one control instant at a
    time (a command follows its state); ``window(n)`` gives the last n complete holds."""

    def __init__(self, capacity: int) -> None:
        self.states = np.zeros((capacity, 4))
        self.rates = np.zeros((capacity, 4))
        self.commands = np.zeros((capacity, 2))
        self.n_states = self.n_commands = 0

    def add_state(self, state, rate) -> None:
        if self.n_states != self.n_commands:
            raise ValueError("a state follows the previous state's command")
        self.states[self.n_states], self.rates[self.n_states] = state, rate
        self.n_states += 1

    def add_command(self, tau) -> None:
        if self.n_commands != self.n_states - 1:
            raise ValueError('a command follows its state')
        self.commands[self.n_commands] = tau
        self.n_commands += 1

    def holds(self) -> int:
        """Complete holds: a state, its command and the next state."""
        return max(0, min(self.n_commands, self.n_states - 1))

    def window(self, holds: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(states, rates (n+1, 4), commands (n, 2)) of the last n = min(holds, available) holds."""
        end = self.holds()
        n = min(holds, end)
        k0 = end - n
        return (
            self.states[k0 : end + 1].copy(),
            self.rates[k0 : end + 1].copy(),
            self.commands[k0:end].copy(),
        )
