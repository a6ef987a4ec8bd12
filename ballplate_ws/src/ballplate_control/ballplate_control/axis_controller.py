"""One axis of the paper's controller: AFL base law (Sect. 3.1) + NN-tuned PID compensator (Sect. 3.2).

    from ballplate_control.axis_controller import AxisController, AxisConfig
    ctrl = AxisController(axis='x', mode='aflnn', config=AxisConfig(), design=PlantParams.paper(), seed=0)
    out = ctrl.update(t, pos, vel, joint_angle, joint_rate, ref)

Coordinates. ``pos``/``vel`` are the ball's coordinate along this axis in the plate frame (x for
'x', y for 'y'); ``joint_angle``/``joint_rate`` are the raw joint this axis commands (theta_y for
'x', theta_x for 'y'); every torque in the output is in that raw joint's convention. Inside, the
law runs in "law coordinates" where eq. 17 holds: for 'x' they are the raw ones; for 'y' the
angle and rate are negated and so is the torque (a positive theta_x rolls the ball towards -y,
so y obeys eq. 17 with theta = -theta_x and tau = -tau_x). In law coordinates a positive torque
increases the ball coordinate, for both axes; the NN's Jacobian (eq. 44) is taken there.

One ``update`` call = one control period: AFL torque, NN gains and tau_NN, the sum (eq. 33)
clamped to the torque limit, then one NN learning step (forward, command, learn, in that order:
eq. 44 uses x(n) and tau(n), both known once the command is formed).

Mode ``bound`` (issue 14's yardstick, docs/controller.md): AFL plus the full model's inverse
dynamics along the reference, a ``HoldFeedforward`` (ballplate_control.inverse_dynamics) built
ahead of time with the true plant parameters. The command is tau_AFL(state) + tau_ff,k -
tau_AFL(desired state): on the reference the AFL terms cancel and the inverse alone drives the
plant; off it AFL's feedback corrects the residual. It needs the whole reference in advance, so
it is headless only (the runner and the sweep); the controller node runs ``NODE_MODES``.

Mode ``adaptive``: the same law, its table the inverse of a model refitted online
(ballplate_control.adaptive.AdaptiveFeedforward, which the runner asks at each control instant
and whose new table it swaps into ``feedforward``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ballplate_common.params import PlantParams

from .afl import AflLaw
from .config import AxisConfig
from .inverse_dynamics import HoldFeedforward
from .nnpid import PidNetwork, momentum_step

__all__ = [
    'AxisController',
    'AxisConfig',
    'AxisOutput',
    'AXES',
    'FEEDFORWARD_MODES',
    'MODES',
    'NODE_MODES',
    'SECTIONS_USED',
]

AXES = ('x', 'y')
MODES = ('afl', 'aflnn', 'bound', 'adaptive')
#: modes whose law adds a HoldFeedforward table (built by the headless runner)
FEEDFORWARD_MODES = ('bound', 'adaptive')
#: the modes the controller node runs: bound is headless only (it knows the true plant);
#: adaptive builds its table along the trajectory the reference node is given (lockstep only)
NODE_MODES = ('afl', 'aflnn', 'adaptive')
#: the AxisConfig sections each mode's law reads (a study varies a key only where it acts)
SECTIONS_USED = {
    'afl': ('afl', 'limits'),
    'aflnn': ('afl', 'limits', 'nn', 'jacobian', 'pretrain', 'divergence'),
    'bound': ('afl', 'limits'),
    'adaptive': ('afl', 'limits', 'adaptive', 'divergence'),
}

#: (seed, network shape, pretrain settings) -> pretrained parameters. Pre-training is a pure
#: function of these, and a sweep builds many controllers.
_PRETRAIN_CACHE: dict = {}


@dataclass(slots=True)
class AxisOutput:
    tau: float  #: joint torque to command, N m, raw joint convention ((tau_afl + tau_nn) / torque_scale, clamped)
    tau_afl: float  #: AFL share (eq. 26 solved for tau), raw joint convention, unclamped
    tau_nn: float  #: NN-PID share (eq. 28), raw joint convention; 0 when the NN is off; in mode
    #: bound the feedforward's share, tau_ff - tau_AFL(desired state)
    kp: float  #: gains of eq. 28 after the clamp (0 in mode 'afl' or after divergence)
    ki: float
    kd: float
    nn_active: bool  #: the compensator (NN, or bound's feedforward) contributed to this command
    saturated: bool  #: |tau_afl + tau_nn| exceeded limits.tau_max and was clamped
    beta_guarded: bool  #: |beta| was raised to its minimum this step
    diverged: bool  #: the NN has been shut off (latched until reset)
    message: str  #: '' or what happened (divergence reason, saturation, beta guard)
    zeta: tuple  #: (zeta_1..zeta_4), eqs. 21-24, law coordinates (= the ball's x, x', ~x'', ~x''')
    jacobian_sign: float  #: sgn(dx/dtau) used by this step's learning (eq. 44), 0 if no step


class AxisController:
    """AFL (+ NN-PID) controller of one plate joint. See the module doc for conventions."""

    def __init__(
        self,
        axis: str = 'x',
        mode: str = 'aflnn',
        config: AxisConfig | None = None,
        design: PlantParams | None = None,
        seed: int = 0,
        feedforward: HoldFeedforward | None = None,
    ) -> None:
        if axis not in AXES:
            raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
        if mode not in MODES:
            raise ValueError(f'mode must be one of {", ".join(MODES)}, got {mode!r}')
        if (mode in FEEDFORWARD_MODES) != (feedforward is not None):
            raise ValueError(
                f'mode {mode} needs the inverse dynamics of its whole reference (feedforward=HoldFeedforward, '
                'built by the headless runner): it runs headless only (experiment, sweep), not in the node'
                if mode in FEEDFORWARD_MODES
                else f'mode {mode} takes no feedforward'
            )
        self.feedforward = feedforward
        #: mode adaptive: why the feedforward was dropped ('' while it is used)
        self.feedforward_dropped = ''
        # the joint this axis drives in the feedforward's (theta_x, theta_y) columns: x tilts theta_y
        self._joint = 1 if axis == 'x' else 0
        if config is None:
            config = AxisConfig()
        elif not isinstance(config, AxisConfig):
            config = AxisConfig.from_mapping(config)
        if design is None:
            design = PlantParams.paper()
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f'seed must be an int, got {seed!r}')
        self.axis, self.mode, self.config, self.design, self.seed = axis, mode, config, design, seed
        self._sign = 1.0 if axis == 'x' else -1.0
        self.law = AflLaw.for_axis(design, axis, config.afl.complex_poles, config.afl.beta_min_fraction)
        if mode == 'adaptive' and config.adaptive.integral_rate > 0.0:
            _check_integral_stable(self.law.gains, config.adaptive.integral_rate)
        nn = config.nn
        self.network: PidNetwork | None = None
        self.pretrain_error = math.nan
        if mode == 'aflnn':
            self.network = PidNetwork(nn.hidden, nn.init_scale, seed, nn.input_scale)
            pre = config.pretrain
            if pre.enabled:
                key = (seed, nn.hidden, nn.init_scale, nn.input_scale, pre)
                cached = _PRETRAIN_CACHE.get(key)
                if cached is None:
                    err = self.network.pretrain(
                        pre.gains, pre.input_range, pre.samples, pre.epochs, pre.learning_rate, 0.9, pre.tolerance, seed
                    )
                    cached = (tuple(self.network.params), err)
                    if len(_PRETRAIN_CACHE) > 256:
                        _PRETRAIN_CACHE.clear()
                    _PRETRAIN_CACHE[key] = cached
                self.network.params = list(cached[0])
                self.pretrain_error = cached[1]
            self._initial_params = tuple(self.network.params)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the state right after construction (pre-trained weights, no history)."""
        if self.network is not None:
            self.network.params = list(self._initial_params)
            self._memory = [0.0] * len(self.network.params)
        self._t_start: float | None = None
        self._t_prev: float | None = None
        self._integral = 0.0
        #: mode adaptive: the integral of e (m s) behind its integral action, and whether the last
        #: command saturated (no integration then: anti-windup)
        self._ff_integral = 0.0
        self._last_saturated = False
        self._x_prev: float | None = None
        self._tau_hist: list = []  # law torques of eq. 44 (jacobian.delta_tau), newest last (<= 3 kept)
        self._jac_prev = self.config.jacobian.initial_sign
        self._calls = 0
        self.diverged = False
        self.divergence_reason = ''
        #: counts of the signs eq. 44 produced in learning steps: {+1: n, -1: n, 0: n}
        self.jacobian_counts = {1.0: 0, -1.0: 0, 0.0: 0}

    # ------------------------------------------------------------------ the step
    def update(
        self, t: float, pos: float, vel: float, joint_angle: float, joint_rate: float, ref: Sequence[float]
    ) -> AxisOutput:
        t, pos, vel = float(t), float(pos), float(vel)
        joint_angle, joint_rate = float(joint_angle), float(joint_rate)
        try:
            r = ref.tolist() if isinstance(ref, np.ndarray) else [float(v) for v in ref]
        except (TypeError, ValueError):
            raise ValueError(f'ref must be a sequence of 5 numbers, got {ref!r}') from None
        if len(r) != 5 or not all(isinstance(v, float) for v in r):
            raise ValueError(f'ref must hold 5 numbers (x_d and 4 derivatives), got {ref!r}')
        # one test for all ten inputs: nan/inf propagate through the sum (an overflow of finite
        # values near 1e308 is rejected too, which is just as well)
        if not math.isfinite(t + pos + vel + joint_angle + joint_rate + r[0] + r[1] + r[2] + r[3] + r[4]):
            raise ValueError(
                f'non-finite controller input: t={t}, pos={pos}, vel={vel}, '
                f'joint_angle={joint_angle}, joint_rate={joint_rate}, ref={r}'
            )
        if self._t_start is None or self._t_prev is None:  # both None until the first step
            self._t_start = self._t_prev = t
        elif t < self._t_prev:
            raise ValueError(f'time went backwards: {t} < {self._t_prev}')
        dt = t - self._t_prev
        self._t_prev = t

        sign = self._sign
        cfg = self.config
        afl = self.law.compute(pos, vel, sign * joint_angle, sign * joint_rate, r)
        tau_afl = afl.tau
        messages = []
        if afl.beta_guarded:
            messages.append('beta guarded')

        e = r[0] - pos
        de = r[1] - vel
        tau_nn = 0.0
        kp = ki = kd = 0.0
        active = False
        net = self.network
        if net is not None and cfg.divergence.enabled and not self.diverged:
            self._check_weights()  # before use, so that a diverged net never adds to a command
        if net is not None and not self.diverged:
            nn = cfg.nn
            active = (t - self._t_start) >= nn.activation_delay
            if active or nn.integrator_start == 'start':
                ie = self._integral
                if nn.integral_leak > 0.0:
                    ie *= math.exp(-nn.integral_leak * dt)
                ie += e * dt
                lim = nn.integral_limit
                self._integral = lim if ie > lim else (-lim if ie < -lim else ie)
            ie = self._integral
            phi = net.forward(e, ie, de)
            lo, hi = nn.gain_min, nn.gain_max
            kp = min(max(phi[0], lo[0]), hi[0])
            ki = min(max(phi[1], lo[1]), hi[1])
            kd = min(max(phi[2], lo[2]), hi[2])
            if not (math.isfinite(kp) and math.isfinite(ki) and math.isfinite(kd)):
                self._diverge('non-finite NN output (weights)')
                active = False
                kp = ki = kd = 0.0
            elif active:
                tau_nn = kp * e + ki * ie + kd * de  # eq. 28
                dv = cfg.divergence
                if dv.enabled:
                    if not math.isfinite(tau_nn) or abs(tau_nn) > dv.tau_nn_max:
                        self._diverge(f'|tau_NN| = {abs(tau_nn):.3g} N m beyond {dv.tau_nn_max:g}')
                    elif abs(e) > dv.error_limit:
                        self._diverge(f'|e| = {abs(e):.3g} m beyond {dv.error_limit:g} with the NN on')
                    if self.diverged:
                        tau_nn = 0.0
                        active = False
                        kp = ki = kd = 0.0

        ff = self.feedforward
        if ff is not None:
            problem = ''
            try:
                k = ff.index(t)
            except ValueError as exc:
                problem = str(exc)
            else:
                planned = ff.ball[k, AXES.index(self.axis)]
                if abs(planned - r[0]) > 1e-9:
                    problem = (
                        f'the {self.mode} feedforward was built for another reference: x_d {planned!r} '
                        f'at t = {t!r} s, the reference gives {r[0]!r}'
                    )
            if problem and self.mode == 'bound':
                raise ValueError(problem)  # the runner's own table: a programming error
            if problem:
                # adaptive in a node: the reference was retargeted, or the run outlived the table;
                # a feedforward along another path would push the ball off it: AFL alone from here
                self.feedforward = ff = None
                self.feedforward_dropped = problem
                messages.append(f'feedforward dropped ({problem}); AFL alone')
            else:
                j = self._joint
                desired = self.law.compute(r[0], r[1], sign * ff.state[k, j], sign * ff.state[k, 2 + j], r)
                tau_nn = sign * ff.tau[k, j] - desired.tau
                dv = cfg.divergence
                if self.mode == 'adaptive' and dv.enabled:
                    # a learned model gone wrong must not keep pushing: AFL alone from here, said once
                    if not math.isfinite(tau_nn) or abs(tau_nn) > dv.tau_nn_max:
                        problem = f'|tau_ff share| = {abs(tau_nn):.3g} N m beyond {dv.tau_nn_max:g}'
                    elif abs(e) > dv.error_limit:
                        problem = f'|e| = {abs(e):.3g} m beyond {dv.error_limit:g} with the feedforward on'
                    if problem:
                        self.feedforward = ff = None
                        self.feedforward_dropped = problem
                        messages.append(f'feedforward dropped ({problem}); AFL alone')
                        tau_nn = 0.0
                if self.mode == 'adaptive' and ff is not None:
                    tau_nn += self._integral_action(e, dt, afl.beta)

        tau_total = tau_afl + tau_nn  # eq. 33
        tmax = cfg.limits.tau_max
        # the laws ask for the torque the plate should get; actuators that deliver torque_scale x
        # the command (the design model's, e.g. an identified one: docs/identification.md) are
        # asked for 1/torque_scale of it (1 in every shipped set: the same command to the bit)
        wanted = tau_total / self.design.torque_scale
        saturated = abs(wanted) > tmax
        self._last_saturated = saturated
        tau_cmd = max(-tmax, min(tmax, wanted))
        if saturated:
            messages.append('torque saturated')

        # eq. 44's tau: the command as printed (eq. 33), or the NN's share, whose own effect on x
        # is what dE/dphi needs (dtau/dtau_NN = 1 either way)
        jac = self._jacobian(pos, tau_cmd if cfg.jacobian.delta_tau == 'total' else tau_nn)
        used_jac = 0.0
        if active:
            self._calls += 1
            if self._calls % cfg.nn.learn_every == 0:
                used_jac = jac
                self.jacobian_counts[jac] += 1
                self._learn(e, self._integral, de, phi, jac)
        if self.diverged:
            messages.append(f'NN diverged ({self.divergence_reason}); AFL only')
        return AxisOutput(
            sign * tau_cmd,
            sign * tau_afl,
            sign * tau_nn,
            kp,
            ki,
            kd,
            active or ff is not None,
            saturated,
            afl.beta_guarded,
            self.diverged,
            '; '.join(messages),
            afl.zeta,
            used_jac,
        )

    # ------------------------------------------------------------------ pieces
    def _jacobian(self, x: float, tau: float) -> float:
        """sgn(dx/dtau) of eq. 44 in law coordinates; updates the history every call."""
        jc = self.config.jacobian
        hist = self._tau_hist
        hist.append(tau)
        if len(hist) > 3:
            del hist[0]
        x_prev, self._x_prev = self._x_prev, x
        if jc.mode == 'constant':
            return jc.constant_sign
        lag = jc.tau_lag
        if x_prev is None or len(hist) < 2 + lag:
            return self._jac_prev
        dx = x - x_prev
        dtau = hist[-1 - lag] - hist[-2 - lag]
        if abs(dtau) <= jc.dtau_eps:
            if jc.zero_dtau == 'keep':
                return self._jac_prev
            return 0.0 if jc.zero_dtau == 'zero' else jc.constant_sign
        q = dx / dtau
        s = 1.0 if q > 0.0 else (-1.0 if q < 0.0 else 0.0)
        self._jac_prev = s if s != 0.0 else self._jac_prev
        return s

    def _learn(self, e: float, ie: float, de: float, phi: list, jac: float) -> None:
        """One gradient step on E = 1/2 e^2 (eqs. 34-52); health is checked before the next use."""
        nn = self.config.nn
        # dE/dphi_k = dE/dx * dx/dtau * dtau/dtau_NN * dtau_NN/dphi_k = -e * J * 1 * [e, ie, de]_k
        g = -e * jac
        seeds = [g * e, g * ie, g * de]
        lo, hi = nn.gain_min, nn.gain_max
        for k in range(3):
            # through the gain clamp: no gradient that would push a clamped output further out
            if (phi[k] > hi[k] and seeds[k] < 0.0) or (phi[k] < lo[k] and seeds[k] > 0.0):
                seeds[k] = 0.0
        net = self._require_network()
        grads = net.backprop(seeds)
        momentum_step(net.params, grads, self._memory, nn.eta, nn.momentum, nn.momentum_rule)

    def _require_network(self) -> PidNetwork:
        # the NN paths run only when a network was built (cfg.nn enabled)
        if self.network is None:
            raise RuntimeError('NN step on an axis controller built without a PID network')
        return self.network

    def _check_weights(self) -> None:
        norm = self._require_network().weight_norm()
        if not math.isfinite(norm):
            self._diverge('non-finite NN weights')
        elif norm > self.config.divergence.max_weight_norm:
            self._diverge(f'NN weight norm {norm:.3g} beyond {self.config.divergence.max_weight_norm:g}')

    def _integral_action(self, e: float, dt: float, beta: float) -> float:
        """Mode adaptive's integral action (adaptive.integral_rate lambda): k1 lambda integral(e) added to
        AFL's linear input v (eq. 27), as a torque through AFL's beta. It turns the error dynamics'
        (s + p)^4 into s^5 + ... + k1 s + k1 lambda: a slow pole near -lambda, the four of the design
        barely moved, and a constant disturbance AFL's model lacks (a levelling offset, the rolling
        resistance holding a ball at rest) leaves no offset. The integral is bounded so that k1 lambda
        integral(e) never exceeds what k1 times adaptive.integral_limit (m) of position error would
        give, and it does not grow while the command saturates."""
        sec = self.config.adaptive
        rate = sec.integral_rate
        if rate <= 0.0:
            return 0.0
        if not self._last_saturated:
            bound = sec.integral_limit / rate
            self._ff_integral = min(bound, max(-bound, self._ff_integral + e * dt))
        return self.law.gains[0] * rate * self._ff_integral / beta

    def set_feedforward(self, table: HoldFeedforward) -> bool:
        """Swap in a new table (mode adaptive's learning); refused (False) once the feedforward was
        dropped (a divergence, another reference): the law stays AFL alone."""
        if self.feedforward_dropped:
            return False
        if table is not self.feedforward:
            # the integral made up for the old model's error; kept, it would push against the new
            # model's correct torque until the slow pole drained it
            self._ff_integral = 0.0
        self.feedforward = table
        return True

    def _diverge(self, reason: str) -> None:
        self.diverged = True
        self.divergence_reason = reason

    # ------------------------------------------------------------------ introspection
    @property
    def gains_afl(self) -> tuple:
        """[K1, K2, K3, K4] of eq. 27 from the configured poles."""
        return self.law.gains


def _check_integral_stable(gains: Sequence[float], rate: float) -> None:
    """ValueError unless s^5 + k4 s^4 + k3 s^3 + k2 s^2 + k1 s + k1 rate (AFL's error dynamics with the
    integral action) has every root in the left half-plane: with (s + 7)^4 that holds up to
    rate < 3.98 1/s."""
    k1, k2, k3, k4 = gains
    roots = np.roots([1.0, k4, k3, k2, k1, k1 * rate])
    worst = float(np.max(roots.real))
    if not worst < 0.0:
        raise ValueError(
            f'controller parameter adaptive.integral_rate {rate:g} 1/s makes the error dynamics with the '
            f'AFL poles unstable (a root at real part {worst:.3g}); lower it'
        )
