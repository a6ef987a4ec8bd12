"""Fixed-step integration of the plant with the actuator chain of the "hardware" profile.

    from ballplate_sim.integrator import PlantSim
    sim = PlantSim(params, dt=1e-3, method='rk4', q0=None, qd0=None, seed=None)
    sim.step(tau_cmd)              # one dt under commanded plate torques (tau_x, tau_y), held
    sim.run(tau_cmd, n_steps)      # n steps under the same held command (njit loop)
    sim.t, sim.q, sim.qd, sim.tau_applied, sim.events, sim.reset(q0=None, qd0=None)
    diverged(sim.q)                # the ball left the plate or the state is not finite: end the run

Per step, the commanded plate torque goes through (each stage off in ``PlantParams.paper()``):

1. saturation at ``torque_limit`` (counter 'torque_saturated');
2. the motor chain (``motor_chain``), through ``ballplate_common.actuation.Actuation``: plate torque
   -> motor torque via the linkage at the current plate angles -> current by eq. 53 inverted ->
   2.69 mA register units clamped at the current limit (counter 'current_clamped') -> delivered
   current -> eq. 53 forward -> plate torque;
3. the actuators' torque scale ``torque_scale`` (delivered / commanded; 1 in every shipped set);
4. a first-order lag of time constant ``actuator_time_constant``, solved exactly for the held
   target; the torque held during the step is the lag's average over the step (``tau_applied``).

Then the plant (``plant.accel_kernel``, including friction and levelling offset) advances by one
explicit Runge-Kutta step, and the plate angle hard stop (``angle_limit``) clamps the angle and
zeroes an outward rate (counter 'angle_limit', one per axis and step in contact).

The motor chain depends on the plate angles, so with it on ``run`` loops in Python (one chain
evaluation per step, kernel per step); otherwise ``run`` is one compiled loop.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ballplate_common.actuation import CURRENT_UNIT_A
from ballplate_common.dynamics import _vector, accel_kernel, jit, param_vector
from ballplate_common.params import PlantParams

METHODS = {'euler': 0, 'rk2': 1, 'rk4': 2}
#: Order of accuracy of each method (for the convergence test).
ORDER = {'euler': 1, 'rk2': 2, 'rk4': 4}
EVENT_NAMES = ('angle_limit', 'torque_saturated', 'current_clamped')
#: |x| or |y| (m) beyond which a run is over: the ball is far off the plate (half side 0.15 m),
#: so a ball merely rolling over the edge in a transient is not cut short, and a state that
#: grows without bound is caught long before it overflows.
OFF_PLATE_M = 1.0


def diverged(q: Any) -> bool:
    """The run's end test, one for the simulator node and the headless runner: q = (x, y,
    theta_x, theta_y) is not finite, or the ball is beyond OFF_PLATE_M on either axis."""
    q = np.asarray(q, dtype=float)
    return not bool(np.all(np.isfinite(q))) or bool(np.any(np.abs(q[:2]) > OFF_PLATE_M))


@jit
def _derivative(s, tau_x, tau_y, P):
    a0, a1, a2, a3 = accel_kernel(s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], tau_x, tau_y, P)
    return np.array([s[4], s[5], s[6], s[7], a0, a1, a2, a3])


@jit
def _rk_step(s, tau_x, tau_y, dt, method, P):
    """One explicit step of s' = f(s) with the torque held: Euler, midpoint (RK2) or classic RK4."""
    k1 = _derivative(s, tau_x, tau_y, P)
    if method == 0:
        return s + dt * k1
    if method == 1:
        k2 = _derivative(s + 0.5 * dt * k1, tau_x, tau_y, P)
        return s + dt * k2
    k2 = _derivative(s + 0.5 * dt * k1, tau_x, tau_y, P)
    k3 = _derivative(s + 0.5 * dt * k2, tau_x, tau_y, P)
    k4 = _derivative(s + dt * k3, tau_x, tau_y, P)
    return s + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@jit
def _advance(s, lag, n_steps, target_x, target_y, lag_end, lag_avg, dt, method, angle_limit, P, applied):
    """n_steps steps with a held torque target. Updates s (8), lag (2), applied (2) in place;
    returns the number of (axis, step) hard-stop contacts."""
    stops = 0
    for _ in range(n_steps):
        # first-order lag toward the target, exact over the step: end value and step average
        tau_x = target_x + (lag[0] - target_x) * lag_avg
        tau_y = target_y + (lag[1] - target_y) * lag_avg
        lag[0] = target_x + (lag[0] - target_x) * lag_end
        lag[1] = target_y + (lag[1] - target_y) * lag_end
        applied[0] = tau_x
        applied[1] = tau_y
        s[:] = _rk_step(s, tau_x, tau_y, dt, method, P)
        for i in (2, 3):
            if s[i] > angle_limit:
                s[i] = angle_limit
                if s[i + 4] > 0.0:
                    s[i + 4] = 0.0
                stops += 1
            elif s[i] < -angle_limit:
                s[i] = -angle_limit
                if s[i + 4] < 0.0:
                    s[i + 4] = 0.0
                stops += 1
    return stops


class PlantSim:
    """The plant plus actuator chain, stepped at a fixed dt (default 1 ms, RK4)."""

    def __init__(
        self,
        params: PlantParams,
        dt: float = 1e-3,
        method: str = 'rk4',
        q0: Any = None,
        qd0: Any = None,
        seed: int | None = None,
    ) -> None:
        if not isinstance(params, PlantParams):
            raise TypeError(f'params must be a PlantParams, got {type(params).__name__}')
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (math.isfinite(dt) and 0.0 < dt <= 0.1):
            raise ValueError(f'dt must be a finite step in (0, 0.1] s, got {dt!r}')
        if method not in METHODS:
            raise ValueError(f'unknown integration method {method!r}; known: {", ".join(METHODS)}')
        self.params = params
        self.dt = float(dt)
        self.method = method
        self._method_code = METHODS[method]
        self._P = param_vector(params)
        self._actuation = params.actuation() if params.motor_chain else None
        tc = params.actuator_time_constant
        self._lag_end = math.exp(-self.dt / tc) if tc > 0.0 else 0.0
        self._lag_avg = (tc / self.dt) * (1.0 - self._lag_end) if tc > 0.0 else 0.0
        #: random generator for the sensor model of whoever uses this plant (the dynamics are deterministic)
        self.rng = np.random.default_rng(seed)
        self.reset(q0, qd0)

    # ------------------------------------------------------------------ state
    def reset(self, q0: Any = None, qd0: Any = None) -> None:
        q = np.zeros(4) if q0 is None else _vector(q0, 4, 'q0')
        qd = np.zeros(4) if qd0 is None else _vector(qd0, 4, 'qd0')
        limit = self.params.angle_limit
        if abs(q[2]) > limit or abs(q[3]) > limit:
            raise ValueError(f'initial plate angles {q[2:].tolist()} exceed angle_limit {limit}')
        self._s = np.concatenate([q, qd]).astype(np.float64)
        self._lag = np.zeros(2)
        self._applied = np.zeros(2)
        self.t = 0.0
        self._steps = 0
        self._events = dict.fromkeys(EVENT_NAMES, 0)

    @property
    def q(self) -> np.ndarray:
        return self._s[:4].copy()

    @property
    def qd(self) -> np.ndarray:
        return self._s[4:].copy()

    @property
    def tau_applied(self) -> np.ndarray:
        """Plate torques (tau_x, tau_y) held during the last step, after the actuator chain."""
        return self._applied.copy()

    @property
    def events(self) -> dict[str, int]:
        """Counters: steps with a saturated command / a clamped current (per axis), hard-stop contacts."""
        return dict(self._events)

    # ------------------------------------------------------------------ stepping
    def step(self, tau_cmd: Any) -> None:
        """Advance one dt under the commanded plate torques (tau_x, tau_y), held over the step."""
        self.run(tau_cmd, 1)

    def run(self, tau_cmd: Any, n_steps: int) -> None:
        """Advance n_steps steps under the same held command."""
        if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 0:
            raise ValueError(f'n_steps must be a non-negative integer, got {n_steps!r}')
        tau = _vector(tau_cmd, 2, 'tau_cmd')
        limit = self.params.torque_limit
        saturated = np.abs(tau) > limit
        tau = np.clip(tau, -limit, limit)
        self._events['torque_saturated'] += int(np.count_nonzero(saturated)) * int(n_steps)
        scale = self.params.torque_scale
        if self._actuation is None:
            self._integrate(scale * tau[0], scale * tau[1], int(n_steps))
        else:
            for _ in range(int(n_steps)):
                target_x, target_y = self._motor_chain(tau)
                self._integrate(scale * target_x, scale * target_y, 1)

    def _integrate(self, target_x: float, target_y: float, n: int) -> None:
        if n == 0:
            return
        stops = _advance(
            self._s,
            self._lag,
            n,
            float(target_x),
            float(target_y),
            self._lag_end,
            self._lag_avg,
            self.dt,
            self._method_code,
            self.params.angle_limit,
            self._P,
            self._applied,
        )
        self._events['angle_limit'] += int(stops)
        self._steps += n
        self.t = self._steps * self.dt
        if not np.all(np.isfinite(self._s)):
            raise FloatingPointError(f'plant state diverged at t = {self.t:.6f} s: {self._s.tolist()}')

    def _motor_chain(self, tau: np.ndarray) -> tuple[float, float]:
        """Delivered plate torques for commanded (tau_x, tau_y) at the present plate angles."""
        act = self._actuation
        if act is None:
            raise RuntimeError('the motor chain needs the actuation parameters (params.motor_chain)')
        theta_x, theta_y = self._s[2], self._s[3]
        limit_units = int(act.current_limit / CURRENT_UNIT_A + 1e-9)
        delivered = []
        for tau_plate, theta, cross in ((tau[0], theta_x, theta_y), (tau[1], theta_y, theta_x)):
            motor_angle = act.motor_angle(theta)
            current = act.current_for_torque(act.motor_torque(tau_plate, motor_angle, cross))
            if abs(round(current / CURRENT_UNIT_A)) > limit_units:
                self._events['current_clamped'] += 1
            units = act.current_to_units(current)
            delivered.append(act.delivered_plate_torque(units, motor_angle, cross))
        return delivered[0], delivered[1]

    def energy(self) -> float:
        """T + V of the present state (plant.energy)."""
        from ballplate_common.dynamics import energy

        return energy(self._s[:4], self._s[4:], self.params)
