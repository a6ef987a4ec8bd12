"""Inverse dynamics of the full model (eq. 16) along a reference: the `bound` controller's
feedforward, the accuracy a perfect model buys (issue 14).

    from ballplate_control.inverse_dynamics import solve
    inv = solve(trajectory, accelerations, t_end=20.0)    # accelerations: the plant's, batched
    inv.hold_torque(t, 0.01)      # (tau_x, tau_y), N m: the mean of tau over the hold [t, t + T)
    inv.torque(t)                 # the same at the instant t (the 'sampled' variant)
    inv.state(t)                  # (theta_x, theta_y, theta_x', theta_y') along the reference

The model enters as its forward dynamics, ``accelerations(q, qd, tau) -> q''`` on arrays of N
states (q, qd of shape (N, 4), tau (N, 2)): eq. 16 with the true parameters, so that this
package needs no copy of the derived M, C, G (ballplate_sim owns them; this layer may not import
it, and the headless runner passes them in: ballplate_bringup.experiment.plant_accelerations).
Whatever the forward model includes (the rolling resistance, joint friction and levelling
offset of ballplate_common.dynamics) the inverse includes too; the actuator chain (lag, saturation,
motor current) is not in it.

Eq. 16 is M(q) q'' + h(q, q') = Q + F with Q = (0, 0, tau_x, tau_y), so q'' is affine in tau:
q'' = a0 + W tau with a0 = q''(tau = 0) and the columns of W the responses to a unit torque
minus a0 (three forward evaluations, exact). Given the ball's reference (x, y and their first
two derivatives) and the plate angles and rates, the two ball rows fix tau
(tau = W_ball^-1 (x_d'' - a0_ball)) and then the plate rows give theta'' = a0_plate + W_plate tau:
the plate angles obey a second-order ODE theta'' = g(t, theta, theta'). Its linear part about
the level plate is theta'' = k theta + ..., k = m_b g/(m_b r + I_b/r) ~ 555 s^-2 (the ball rows
carry theta'' through the mass-matrix entry m_b r + I_b/r that eq. 17 drops): a saddle, so the
bounded solution is found as a boundary-value problem, not by integrating forward. On a grid of
step h over [-margin, t_end + margin], central differences give theta', theta''; Newton's method
on the residuals D2 theta - g(t, theta, D1 theta) (a banded system, its 2x2 blocks by finite
differences) with theta = 0 at both ends; the ends' error decays into the interval as
exp(-sqrt(k) s), 6e-11 of itself after a 1 s margin. For a periodic reference the solution is
periodic (no phase shift: issue 14's 0.279 / 0.262 rad on the fast circle).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_banded

#: The plant's forward dynamics on N states: (q (N, 4), qd (N, 4), tau (N, 2)) -> q'' (N, 4).
Accelerations = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

#: the finite-difference step of the Jacobian blocks, rad and rad/s (g is smooth; 1e-7 leaves
#: ~1e-8 relative error in the blocks, which costs Newton an iteration at most, not accuracy)
_FD_EPS = 1e-7


@dataclass(frozen=True)
class InverseDynamics:
    """theta(t), tau(t) on the grid ``t`` along the reference; the columns are the joints
    (theta_x, theta_y), in the plant's convention (q[2], q[3]; tau = (tau_x, tau_y))."""

    t: np.ndarray  #: grid, s (a whole multiple of the step each)
    theta: np.ndarray  #: (N, 2) plate angles (readings), rad
    theta_rate: np.ndarray  #: (N, 2) rad/s (central differences of theta)
    tau: np.ndarray  #: (N, 2) joint torques, N m, from the plate rows at (theta, theta')
    ball: np.ndarray  #: (N, 2) the reference x_d, y_d it was solved for, m
    residual: float  #: max |D2 theta - g| at the end of Newton, rad/s^2
    iterations: int

    def _cumulative(self) -> np.ndarray:
        cached = self.__dict__.get('_cum')
        if cached is None:
            h = np.diff(self.t)[:, None]
            cached = np.vstack((np.zeros((1, 2)), np.cumsum(0.5 * h * (self.tau[1:] + self.tau[:-1]), axis=0)))
            object.__setattr__(self, '_cum', cached)  # frozen: a cache, not state
        return cached

    def _check(self, t0: float, t1: float) -> None:
        if not (self.t[0] <= t0 and t1 <= self.t[-1]):
            raise ValueError(
                f'inverse dynamics solved on [{self.t[0]:g}, {self.t[-1]:g}] s, asked for [{t0:g}, {t1:g}] s'
            )

    def hold_torque(self, t: float, period: float) -> np.ndarray:
        """The mean of tau over [t, t + period): the zero-order hold that delivers, over each
        hold, the impulse the continuous inverse would (trapezoidal rule on the grid)."""
        self._check(t, t + period)
        cum = self._cumulative()
        return np.array(
            [(np.interp(t + period, self.t, cum[:, j]) - np.interp(t, self.t, cum[:, j])) / period for j in range(2)]
        )

    def torque(self, t: float) -> np.ndarray:
        """tau at the instant t (linear between grid points)."""
        self._check(t, t)
        return np.array([np.interp(t, self.t, self.tau[:, j]) for j in range(2)])

    def state(self, t: float) -> np.ndarray:
        """(theta_x, theta_y, theta_x', theta_y') at t (linear between grid points)."""
        self._check(t, t)
        th = [np.interp(t, self.t, self.theta[:, j]) for j in range(2)]
        rate = [np.interp(t, self.t, self.theta_rate[:, j]) for j in range(2)]
        return np.array(th + rate)

    def reference(self, t: float) -> np.ndarray:
        """(x_d, y_d) at t as solved for (a check that the caller's reference is this one)."""
        self._check(t, t)
        return np.array([np.interp(t, self.t, self.ball[:, j]) for j in range(2)])


def _ball_reference(trajectory, t: np.ndarray) -> np.ndarray:
    """(N, 2, 3): x_d, x_d', x_d'' of both axes at every grid time."""
    return trajectory.sample_many(t)[:, :, :3]


def plate_dynamics(accelerations: Accelerations, ball: np.ndarray, theta: np.ndarray, rate: np.ndarray) -> tuple:
    """(theta'', tau) at each of N states where the ball is exactly on its reference: ball (N, 2, 3)
    = x_d, x_d', x_d'' per axis, theta, rate (N, 2). From three forward evaluations (q'' is affine
    in tau, eq. 16): the ball rows give tau, the plate rows theta''."""
    n = ball.shape[0]
    q = np.concatenate((ball[:, :, 0], theta), axis=1)
    qd = np.concatenate((ball[:, :, 1], rate), axis=1)
    zero = np.zeros((n, 2))
    a0 = accelerations(q, qd, zero)
    unit = np.zeros((n, 2))
    unit[:, 0] = 1.0
    wx = accelerations(q, qd, unit) - a0
    unit[:, 0], unit[:, 1] = 0.0, 1.0
    wy = accelerations(q, qd, unit) - a0
    W = np.stack((wx, wy), axis=2)  # (N, 4, 2): dq''/dtau
    tau = np.linalg.solve(W[:, :2, :], (ball[:, :, 2] - a0[:, :2])[:, :, None])[:, :, 0]
    theta_acc = a0[:, 2:] + np.einsum('nij,nj->ni', W[:, 2:, :], tau)
    return theta_acc, tau


def solve(
    trajectory,
    accelerations: Accelerations,
    t_end: float,
    *,
    step: float = 2.5e-4,
    margin: float = 1.0,
    tolerance: float = 1e-6,
    max_iterations: int = 30,
    initial: InverseDynamics | None = None,
) -> InverseDynamics:
    """The plate angles and torques that make the ball follow `trajectory` exactly over
    [0, t_end] (grid t_i = i step over [-margin, t_end + margin]; `trajectory.sample(t)` gives
    x_d..x_d'''' per axis, of which the first three are used). ValueError if Newton does not
    reach `tolerance` (rad/s^2; theta then within ~tolerance/k ~ 2e-9 rad; the round-off of D2 at
    the default step is ~4e-9) in `max_iterations` (a reference the plant cannot follow).
    `initial`: a solution on the same grid to start Newton from (a nearby model's: the adaptive
    mode's re-solves), instead of the level plate."""
    for name, value in (('t_end', t_end), ('step', step), ('margin', margin), ('tolerance', tolerance)):
        if not (math.isfinite(value) and value >= 0.0) or (name != 't_end' and value == 0.0):
            raise ValueError(f'inverse dynamics: {name} must be finite and > 0, got {value!r}')
    i0 = -math.ceil(margin / step - 1e-9)
    i1 = math.ceil((t_end + margin) / step - 1e-9)
    t = np.arange(i0, i1 + 1) * step
    n = t.size
    ball = _ball_reference(trajectory, t)
    inner = ball[1:-1]
    theta = np.zeros((n, 2))  # theta = 0 at both ends (see the module doc); Newton from the level plate
    if initial is not None:
        if initial.t.shape != t.shape or not np.array_equal(initial.t, t):
            raise ValueError('inverse dynamics: the initial solution is on another grid')
        theta[1:-1] = initial.theta[1:-1]
    m = n - 2  # interior nodes
    h2 = 1.0 / step**2
    half = 0.5 / step
    residual = math.inf
    iterations = 0
    for _ in range(max_iterations + 1):  # the last pass only measures
        d1 = (theta[2:] - theta[:-2]) * half
        d2 = (theta[2:] - 2.0 * theta[1:-1] + theta[:-2]) * h2
        g = plate_dynamics(accelerations, inner, theta[1:-1], d1)[0]
        res = d2 - g
        residual = float(np.max(np.abs(res)))
        if residual <= tolerance or iterations == max_iterations:
            break
        iterations += 1
        # dg/dtheta and dg/dtheta' (2x2 per node) by forward differences
        g_th = np.empty((m, 2, 2))
        g_v = np.empty((m, 2, 2))
        for b in range(2):
            dth = theta[1:-1].copy()
            dth[:, b] += _FD_EPS
            g_th[:, :, b] = (plate_dynamics(accelerations, inner, dth, d1)[0] - g) / _FD_EPS
            dv = d1.copy()
            dv[:, b] += _FD_EPS
            g_v[:, :, b] = (plate_dynamics(accelerations, inner, theta[1:-1], dv)[0] - g) / _FD_EPS
        ab = _banded_jacobian(g_th, g_v, h2, half)
        delta = solve_banded((3, 3), ab, -res.reshape(-1))
        theta[1:-1] += delta.reshape(m, 2)
    if residual > tolerance:
        raise ValueError(
            f'inverse dynamics did not converge: residual {residual:.3g} rad/s^2 after {max_iterations} '
            'Newton steps (a reference the plant cannot follow?)'
        )
    rate = np.zeros((n, 2))
    rate[1:-1] = (theta[2:] - theta[:-2]) * half
    rate[0], rate[-1] = (theta[1] - theta[0]) / step, (theta[-1] - theta[-2]) / step  # in the margins
    _, tau = plate_dynamics(accelerations, ball, theta, rate)
    return InverseDynamics(t, theta, rate, tau, ball[:, :, 0].copy(), residual, iterations)


def _banded_jacobian(g_th: np.ndarray, g_v: np.ndarray, h2: float, half: float) -> np.ndarray:
    """d residual / d theta of the interior nodes in scipy's (3, 3) banded layout.

    Unknowns and residuals are interleaved per node, row 2i + a (axis a of node i), column
    2j + b; the residual of node i depends on nodes i - 1, i, i + 1, so col - row is within +-3."""
    m = g_th.shape[0]
    ab = np.zeros((7, 2 * m))
    eye = np.eye(2)
    blocks = {
        -1: h2 * eye + half * g_v,  # theta_{i-1}: D2 and -g(., D1) (D1 has -theta_{i-1}/2h)
        0: -2.0 * h2 * eye - g_th,
        1: h2 * eye - half * g_v,
    }
    nodes = np.arange(m)
    for d, block in blocks.items():
        i = nodes[(nodes + d >= 0) & (nodes + d < m)]
        for a in range(2):
            for b in range(2):
                row = 2 * i + a
                col = 2 * (i + d) + b
                values = block[i, a, b] if block.ndim == 3 else np.full(i.size, block[a, b])
                ab[3 + row - col, col] = values
    return ab


#: how a hold's command is taken from tau(t): its mean over the hold, or tau at its start
HOLDS = ('mean', 'sample')


@dataclass(frozen=True)
class HoldFeedforward:
    """The inverse dynamics at the control instants t_k = k period, k = 0..n - 1: what the
    `bound` mode of ballplate_control.axis_controller adds to AFL. Build with ``from_inverse``."""

    period: float  #: s
    hold: str  #: one of HOLDS
    tau: np.ndarray  #: (n, 2) command of hold k (tau_x, tau_y), N m
    state: np.ndarray  #: (n, 4) (theta_x, theta_y, theta_x', theta_y') at t_k
    ball: np.ndarray  #: (n, 2) (x_d, y_d) at t_k

    @classmethod
    def from_inverse(cls, inverse: InverseDynamics, period: float, n: int, hold: str = 'mean') -> HoldFeedforward:
        if hold not in HOLDS:
            raise ValueError(f'feedforward hold must be one of {", ".join(HOLDS)}, got {hold!r}')
        if not (math.isfinite(period) and period > 0.0) or n < 1:
            raise ValueError(f'feedforward needs a period > 0 and n >= 1, got {period!r}, {n!r}')
        tk = np.arange(n) * period
        inverse._check(0.0, tk[-1] + period)
        t = inverse.t

        def at(times: np.ndarray, columns: np.ndarray) -> np.ndarray:
            return np.stack([np.interp(times, t, columns[:, j]) for j in range(columns.shape[1])], axis=1)

        if hold == 'mean':  # as InverseDynamics.hold_torque, on every hold at once
            cum = inverse._cumulative()
            tau = (at(tk + period, cum) - at(tk, cum)) / period
        else:
            tau = at(tk, inverse.tau)
        state = np.concatenate((at(tk, inverse.theta), at(tk, inverse.theta_rate)), axis=1)
        return cls(float(period), hold, tau, state, at(tk, inverse.ball))

    def index(self, t: float) -> int:
        """k of t = k period; ValueError off that grid or beyond it (the table is the runner's)."""
        k = int(round(t / self.period))
        if abs(t - k * self.period) > 1e-6 * self.period or not 0 <= k < self.tau.shape[0]:
            raise ValueError(
                f'the bound feedforward is defined at t = k {self.period:g} s, k = 0..{self.tau.shape[0] - 1}; '
                f'asked for t = {t!r} s'
            )
        return k


def feedforward_table(
    trajectory, accelerations: Accelerations, period: float, n_samples: int, hold: str = 'mean'
) -> HoldFeedforward:
    """The inverse of `accelerations` along `trajectory` at the control instants k period,
    k < n_samples, solved on a grid of period/40 (0.25 ms at 10 ms): the table of modes bound
    (the true plant) and adaptive (a fitted model)."""
    return solve_table(trajectory, accelerations, period, n_samples, hold)[0]


def solve_table(
    trajectory,
    accelerations: Accelerations,
    period: float,
    n_samples: int,
    hold: str = 'mean',
    initial: InverseDynamics | None = None,
) -> tuple[HoldFeedforward, InverseDynamics]:
    """feedforward_table, and the inverse it came from (a re-solve's `initial`)."""
    step = period / max(1, math.ceil(period / 2.5e-4 - 1e-9))
    inverse = solve(trajectory, accelerations, n_samples * period, step=step, initial=initial)
    return HoldFeedforward.from_inverse(inverse, period, n_samples, hold), inverse
