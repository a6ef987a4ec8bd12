"""The combined per-axis controller: interface, y-axis sign mapping, NN schedule, guards, config."""

import math

import numpy as np
import pytest

from ballplate_common.params import PlantParams
from ballplate_control.axis_controller import AxisConfig, AxisController
from ballplate_control.trajectories import make_trajectory

P = PlantParams.paper()
DT = 0.01


def plant_rhs(params, axis):
    """Simplified one-axis model in RAW coordinates, from the potential V = m_b g [0 0 1] Rx Ry p_b.

    z of the ball centre = -cos(tx) sin(ty) x + sin(tx) y + cos(tx) cos(ty) r. With the other
    angle at 0: for x, V = m_b g (-x sin ty + r cos ty) (eq. 17 as printed); for y,
    V = m_b g (y sin tx + r cos tx), so a positive theta_x pushes the ball towards -y.
    """
    m, r, Ib, g = params.m_b, params.r, params.I_b, params.g
    Ip = params.I_py if axis == 'x' else params.I_px
    sgn = 1.0 if axis == 'x' else -1.0

    def rhs(s, tau):
        q, qd, th, thd = s
        qdd = (m * q * thd**2 + sgn * m * g * math.sin(th)) / (m + Ib / r**2)
        thdd = (tau - 2 * m * q * qd * thd + sgn * m * g * q * math.cos(th) + m * g * r * math.sin(th)) / (
            m * q**2 + Ib + Ip
        )
        return np.array([qd, qdd, thd, thdd])

    return rhs


def closed_loop(ctrl, rhs, ref_of_t, seconds, row=0, substeps=5):
    s = np.zeros(4)
    h = DT / substeps
    outs, errors = [], []
    for n in range(int(round(seconds / DT))):
        t = n * DT
        ref = ref_of_t(t)
        out = ctrl.update(t, s[0], s[1], s[2], s[3], ref)
        outs.append(out)
        errors.append(ref[0] - s[0])
        for _ in range(substeps):  # RK4 under zero-order hold
            k1 = rhs(s, out.tau)
            k2 = rhs(s + h / 2 * k1, out.tau)
            k3 = rhs(s + h / 2 * k2, out.tau)
            k4 = rhs(s + h * k3, out.tau)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(errors), outs


STEP = make_trajectory('fixed', x=0.1, y=-0.1)


@pytest.mark.parametrize('axis,row', [('x', 0), ('y', 1)])
@pytest.mark.parametrize('mode', ['afl', 'aflnn'])
def test_stabilises_the_simplified_plant_in_raw_coordinates(axis, row, mode):
    ctrl = AxisController(axis, mode, AxisConfig(), P, seed=0)
    errors, outs = closed_loop(ctrl, plant_rhs(P, axis), lambda t: STEP.sample(t)[row], 4.0)
    assert abs(errors[-1]) < 1e-3
    assert not any(o.diverged or o.saturated for o in outs)
    assert outs[-1].nn_active == (mode == 'aflnn')


def test_without_the_sign_mapping_the_y_axis_runs_away():
    # the x-axis law on the y plant (no mapping) must fail: this is what the mapping fixes
    ctrl = AxisController('x', 'afl', AxisConfig(), P)
    rhs = plant_rhs(P, 'y')
    s = np.zeros(4)
    for n in range(100):
        out = ctrl.update(n * DT, s[0], s[1], s[2], s[3], STEP.sample(n * DT)[1])
        s = s + DT * rhs(s, out.tau)
        if abs(s[0]) > 0.3:
            break
    assert abs(s[0] + 0.1) > 0.1


@pytest.mark.parametrize('mode', ['afl', 'aflnn'])
def test_y_controller_with_mirrored_inputs_gives_the_mirrored_torque(mode):
    cx = AxisController('x', mode, AxisConfig(), P, seed=3)
    cy = AxisController('y', mode, AxisConfig(), P, seed=3)
    rng = np.random.default_rng(0)
    for n in range(200):
        t = n * DT
        pos, vel, ang, rate = rng.normal(0, [0.05, 0.2, 0.05, 0.3])
        ref = rng.normal(0, 0.05, 5)
        ox = cx.update(t, pos, vel, ang, rate, ref)
        oy = cy.update(t, pos, vel, -ang, -rate, ref)
        assert oy.tau == pytest.approx(-ox.tau, rel=1e-12, abs=1e-15)
        assert oy.tau_afl == pytest.approx(-ox.tau_afl, rel=1e-12, abs=1e-15)
        assert oy.tau_nn == pytest.approx(-ox.tau_nn, rel=1e-12, abs=1e-15)
        assert (oy.kp, oy.ki, oy.kd) == pytest.approx((ox.kp, ox.ki, ox.kd))
        assert oy.zeta == pytest.approx(ox.zeta)
        assert oy.jacobian_sign == ox.jacobian_sign
    assert mode == 'afl' or cx.jacobian_counts[1.0] + cx.jacobian_counts[-1.0] > 0


@pytest.mark.parametrize('lag', [0, 1])
@pytest.mark.parametrize('axis', ['x', 'y'])
def test_eq44_sign_is_taken_in_law_coordinates(axis, lag):
    cfg = AxisConfig.from_mapping({'nn.activation_delay': 0.0, 'jacobian.tau_lag': lag})
    ctrl = AxisController(axis, 'aflnn', cfg, P)
    law_sign = 1.0 if axis == 'x' else -1.0
    rng = np.random.default_rng(5)
    positions, taus = [], []
    for n in range(100):
        pos, vel, ang, rate = rng.normal(0, [0.05, 0.2, 0.05, 0.3])
        out = ctrl.update(n * DT, pos, vel, ang, rate, (0.05, 0, 0, 0, 0))
        positions.append(pos)
        taus.append(law_sign * out.tau)
        if n >= 1 + lag:
            dtau = taus[-1 - lag] - taus[-2 - lag]
            assert out.jacobian_sign == math.copysign(1.0, (positions[-1] - positions[-2]) / dtau)


@pytest.mark.parametrize('reading,expected', [('total', -1.0), ('nn', 1.0)])
def test_eq44_readings_of_dtau_differ_in_sign(reading, expected):
    # Gains pinned by the clamp (gain_min = gain_max): tau_NN = Kp e exactly, Kp = -0.01.
    # The command saturates at tau_max = 0.01 N m, so tau = +-0.01 whatever AFL's exact value.
    # Step 0: x = 0, x_d = +0.1: e = 0.1, tau_NN = -0.001; AFL pushes towards +x, tau = +0.01.
    # Step 1: x = 0.01, x_d = -0.1: e = -0.11, tau_NN = +0.0011; AFL pushes towards -x, tau = -0.01.
    # dx = +0.01; total: dtau = -0.02 -> sgn -1; NN share: dtau = +0.0021 -> sgn +1.
    cfg = AxisConfig.from_mapping(
        {
            'nn.activation_delay': 0.0,
            'nn.eta': 0.0,
            'nn.gain_min': [-0.01, 0.0, 0.0],
            'nn.gain_max': [-0.01, 0.0, 0.0],
            'limits.tau_max': 0.01,
            'jacobian.delta_tau': reading,
        }
    )
    ctrl = AxisController('x', 'aflnn', cfg, P)
    o0 = ctrl.update(0.0, 0.0, 0.0, 0.0, 0.0, (0.1, 0, 0, 0, 0))
    o1 = ctrl.update(DT, 0.01, 0.0, 0.0, 0.0, (-0.1, 0, 0, 0, 0))
    assert (o0.tau_nn, o1.tau_nn) == pytest.approx((-0.001, 0.0011), rel=1e-12)
    assert (o0.tau, o1.tau) == (0.01, -0.01)  # the premise: AFL dominates and saturates
    assert o1.jacobian_sign == expected


@pytest.mark.parametrize('rule,expected', [('keep', 1.0), ('zero', 0.0), ('constant', -1.0)])
def test_zero_dtau_rule(rule, expected):
    cfg = AxisConfig.from_mapping(
        {'nn.activation_delay': 0.0, 'jacobian.zero_dtau': rule, 'jacobian.constant_sign': -1.0}
    )
    ctrl = AxisController('x', 'aflnn', cfg, P)
    # ball held exactly on a moving-free reference: e = 0, so tau is the same every step
    signs = [ctrl.update(n * DT, 0.05, 0.0, 0.01, 0.0, (0.05, 0, 0, 0, 0)).jacobian_sign for n in range(5)]
    assert signs[1:] == [expected] * 4


def test_output_fields_and_flags():
    ctrl = AxisController('x', 'aflnn', AxisConfig(), P)
    out = ctrl.update(0.0, 0.0, 0.0, 0.0, 0.0, (0.1, 0, 0, 0, 0))
    for name in ('tau', 'tau_afl', 'tau_nn', 'kp', 'ki', 'kd'):
        assert isinstance(getattr(out, name), float)
    assert isinstance(out.message, str) and len(out.zeta) == 4
    assert out.nn_active is False and out.tau_nn == 0.0 and out.tau == out.tau_afl
    # pre-trained gains are reported before activation
    assert (out.kp, out.ki, out.kd) == pytest.approx((1.0, 1.0, 0.1), abs=2e-3)


def test_activation_delay_and_integrator_start():
    ctrl = AxisController('x', 'aflnn', AxisConfig(), P)
    active = [ctrl.update(n * DT, 0.05, 0.0, 0.0, 0.0, (0.1, 0, 0, 0, 0)).nn_active for n in range(150)]
    assert not any(active[:100]) and all(active[100:])  # on at t = 1.0 s (Sect. 6)


def test_saturation_is_clamped_and_reported():
    cfg = AxisConfig.from_mapping({'limits': {'tau_max': 0.05}})
    out = AxisController('x', 'afl', cfg, P).update(0.0, 0.0, 0.0, 0.0, 0.0, (0.14, 0, 0, 0, 0))
    assert out.saturated and out.tau == pytest.approx(0.05) and abs(out.tau_afl) > 0.05
    assert 'saturated' in out.message
    out = AxisController('y', 'afl', cfg, P).update(0.0, 0.0, 0.0, 0.0, 0.0, (0.14, 0, 0, 0, 0))
    assert out.tau == pytest.approx(-0.05)


def test_beta_guard_is_reported():
    ctrl = AxisController('x', 'afl', AxisConfig(), P)
    # 2 m_b x' theta' + m_b g cos(theta) = 0 at x' = -g cos(theta)/(2 theta')
    out = ctrl.update(0.0, 0.0, -P.g * math.cos(0.1) / 4.0, 0.1, 2.0, (0, 0, 0, 0, 0))
    assert out.beta_guarded and 'beta' in out.message


def test_gain_clamp_and_anti_windup():
    cfg = AxisConfig.from_mapping(
        {
            'pretrain.gains': [30.0, 1.0, 0.1],
            'nn.eta': 0.0,
            'nn.momentum': 0.0,
            'nn.activation_delay': 0.0,
            'nn.integral_limit': 0.05,
            'divergence.tau_nn_max': 10.0,
            'limits.tau_max': 10.0,
        }
    )
    ctrl = AxisController('x', 'aflnn', cfg, P)
    e = 0.1
    for n in range(300):
        out = ctrl.update(n * DT, 0.0, 0.0, 0.0, 0.0, (e, 0, 0, 0, 0))
    assert out.kp == pytest.approx(20.0)  # gain_max[0]
    # int e dt would be 0.3 m s after 3 s; the clamp holds it at 0.05
    assert out.tau_nn == pytest.approx(out.kp * e + out.ki * 0.05, rel=1e-9)


def test_learning_direction_with_a_positive_jacobian():
    def kp_trace(rule):
        cfg = AxisConfig.from_mapping(
            {'jacobian.mode': 'constant', 'nn.activation_delay': 0.0, 'nn.momentum_rule': rule}
        )
        ctrl = AxisController('x', 'aflnn', cfg, P)
        return [ctrl.update(n * DT, 0.0, 0.0, 0.0, 0.0, (0.1, 0, 0, 0, 0)).kp for n in range(50)]

    # dE/dKp = -e * (+1) * e < 0: gradient descent raises Kp while the error persists ...
    classic = kp_trace('classic')
    assert classic[-1] > classic[0] + 1e-3
    # ... but the rule as printed, w(n+1) = w(n) - 0.3 dw(n) + 0.6 dw(n-1), nets +0.3 dw for a
    # steady gradient: it climbs E, and Kp falls
    paper = kp_trace('paper')
    assert paper[-1] < paper[0] - 1e-3


def test_momentum_rules_give_different_weights():
    runs = {}
    for rule in ('paper', 'classic'):
        cfg = AxisConfig.from_mapping(
            {'nn.momentum_rule': rule, 'nn.activation_delay': 0.0, 'jacobian.mode': 'constant'}
        )
        ctrl = AxisController('x', 'aflnn', cfg, P)
        for n in range(20):
            ctrl.update(n * DT, 0.0, 0.0, 0.0, 0.0, (0.1, 0, 0, 0, 0))
        runs[rule] = list(ctrl.network.params)
    assert runs['paper'] != runs['classic']


def test_deterministic_for_a_fixed_seed():
    def run(seed):
        ctrl = AxisController('x', 'aflnn', AxisConfig(), P, seed=seed)
        _, outs = closed_loop(
            ctrl, plant_rhs(P, 'x'), lambda t: make_trajectory('circle').sample(t)[0], 2.0, substeps=2
        )
        return [(o.tau, o.kp, o.ki, o.kd) for o in outs]

    assert run(0) == run(0)
    assert run(0) != run(1)


def test_reset_restores_the_initial_state():
    ctrl = AxisController('x', 'aflnn', AxisConfig.from_mapping({'nn.activation_delay': 0.0}), P)
    first = [ctrl.update(n * DT, 0.01 * n, 0.1, 0.0, 0.0, (0.1, 0, 0, 0, 0)) for n in range(30)]
    ctrl.reset()
    second = [ctrl.update(n * DT, 0.01 * n, 0.1, 0.0, 0.0, (0.1, 0, 0, 0, 0)) for n in range(30)]
    assert [o.tau for o in first] == [o.tau for o in second]


@pytest.mark.parametrize('inject,reason', [(math.nan, 'non-finite'), (1e6, '')])
def test_divergence_falls_back_to_afl(inject, reason):
    ctrl = AxisController('x', 'aflnn', AxisConfig.from_mapping({'nn.activation_delay': 0.0}), P)
    ref = (0.1, 0, 0, 0, 0)
    out = ctrl.update(0.0, 0.05, 0.0, 0.0, 0.0, ref)
    assert not out.diverged and out.nn_active
    ctrl.network.params[7] = inject
    out = ctrl.update(0.01, 0.05, 0.0, 0.0, 0.0, ref)
    later = ctrl.update(0.02, 0.05, 0.0, 0.0, 0.0, ref)
    for o in (out, later):
        assert o.diverged and not o.nn_active and o.tau_nn == 0.0
        assert o.tau == pytest.approx(o.tau_afl) and math.isfinite(o.tau)
        assert 'diverged' in o.message and reason in o.message
    ctrl.reset()
    assert not ctrl.update(0.0, 0.05, 0.0, 0.0, 0.0, ref).diverged


def test_large_weight_norm_is_caught_before_use():
    cfg = AxisConfig.from_mapping(
        {'nn.activation_delay': 0.0, 'divergence.max_weight_norm': 5.0, 'divergence.tau_nn_max': 1e9}
    )
    ctrl = AxisController('x', 'aflnn', cfg, P)
    ctrl.network.params[0] = 6.0  # a hidden weight: barely changes the output, norm > 5
    out = ctrl.update(0.0, 0.05, 0.0, 0.0, 0.0, (0.1, 0, 0, 0, 0))
    assert out.diverged and 'weight norm' in out.message


def test_error_limit_triggers_fallback():
    ctrl = AxisController('x', 'aflnn', AxisConfig.from_mapping({'nn.activation_delay': 0.0}), P)
    out = ctrl.update(0.0, -0.25, 0.0, 0.0, 0.0, (0.1, 0, 0, 0, 0))
    assert out.diverged and '|e|' in out.message


@pytest.mark.parametrize(
    'args',
    [
        (0.0, math.nan, 0.0, 0.0, 0.0, (0, 0, 0, 0, 0)),
        (0.0, 0.0, 0.0, math.inf, 0.0, (0, 0, 0, 0, 0)),
        (math.nan, 0.0, 0.0, 0.0, 0.0, (0, 0, 0, 0, 0)),
        (0.0, 0.0, 0.0, 0.0, 0.0, (0, 0, math.nan, 0, 0)),
        (0.0, 0.0, 0.0, 0.0, 0.0, (0, 0, 0, 0)),
        (0.0, 0.0, 0.0, 0.0, 0.0, 3.0),
    ],
)
def test_bad_inputs_raise_value_error(args):
    with pytest.raises(ValueError):
        AxisController('x', 'aflnn', AxisConfig(), P).update(*args)


def test_time_must_not_go_backwards():
    ctrl = AxisController('x', 'afl', AxisConfig(), P)
    ctrl.update(1.0, 0, 0, 0, 0, (0, 0, 0, 0, 0))
    with pytest.raises(ValueError):
        ctrl.update(0.5, 0, 0, 0, 0, (0, 0, 0, 0, 0))


def test_bad_construction():
    with pytest.raises(ValueError):
        AxisController('z', 'afl')
    with pytest.raises(ValueError):
        AxisController('x', 'pid')


# ---------------------------------------------------------------------------- config
def test_config_defaults_are_the_papers():
    cfg = AxisConfig()
    assert cfg.afl.poles == (-7.0,) * 4 and cfg.nn.eta == 0.3 and cfg.nn.momentum == 0.6
    assert cfg.pretrain.gains == (1.0, 1.0, 0.1) and cfg.nn.activation_delay == 1.0
    assert AxisController('x', 'afl', cfg, P).gains_afl == pytest.approx((2401, 1372, 294, 28))


def test_config_nested_and_flat_keys():
    nested = AxisConfig.from_mapping({'nn': {'eta': 0.1, 'momentum_rule': 'classic'}, 'afl.poles': [-5] * 4})
    assert nested.nn.eta == 0.1 and nested.nn.momentum_rule == 'classic' and nested.afl.poles == (-5.0,) * 4
    assert AxisConfig.from_mapping(nested.to_flat()) == nested
    assert AxisConfig.from_mapping(nested.to_nested()) == nested
    assert AxisConfig.from_mapping({}) == AxisConfig()
    assert nested.replace(**{'nn.eta': 0.2}).nn.eta == 0.2


@pytest.mark.parametrize(
    'bad',
    [
        {'nn.etaa': 0.1},
        {'bogus': 1},
        {'nn': {'eta': 'fast'}},
        {'nn.momentum_rule': 'adam'},
        {'afl.poles': [-7, -7, -7]},
        {'afl.poles': [-7, -7, -7, 1]},
        {'nn.gain_min': [5, 0, 0], 'nn.gain_max': [1, 1, 1]},
        {'limits.tau_max': -1.0},
        {'nn.eta': math.nan},
        {'jacobian.tau_lag': 2},
        {'jacobian.delta_tau': 'afl'},
    ],
)
def test_config_rejects_bad_values(bad):
    with pytest.raises(ValueError):
        cfg = AxisConfig.from_mapping(bad)
        AxisController('x', 'afl', cfg, P)  # unstable poles are caught at the law


def test_shipped_yaml_is_the_defaults():
    assert AxisConfig.from_yaml(AxisConfig.default_yaml_path()) == AxisConfig()


def test_adaptive_drops_a_feedforward_gone_wrong_for_afl_alone_and_refuses_new_tables():
    # a table whose torques are far beyond divergence.tau_nn_max (1 N m): the first step runs AFL
    # alone, says so once, and a later table (the learning's next swap) is refused
    from ballplate_control.inverse_dynamics import HoldFeedforward

    traj = make_trajectory('circle', radius=0.06, omega=6.0)
    ball = np.array([traj.sample(k * 0.01)[:, 0] for k in range(5)])
    wild = HoldFeedforward(0.01, 'mean', np.full((5, 2), 5.0), np.zeros((5, 4)), ball)
    law = AxisController('x', 'adaptive', AxisConfig(), PlantParams.paper(), seed=0, feedforward=wild)
    afl = AxisController('x', 'afl', AxisConfig(), PlantParams.paper(), seed=0)
    ref = traj.sample(0.0)[0]
    out = law.update(0.0, 0.06, 0.0, 0.0, 0.0, ref)
    assert out.tau == afl.update(0.0, 0.06, 0.0, 0.0, 0.0, ref).tau and out.tau_nn == 0.0
    assert 'feedforward dropped' in out.message and 'beyond 1' in law.feedforward_dropped
    assert law.set_feedforward(wild) is False and law.feedforward is None
    assert 'feedforward dropped' not in law.update(0.01, 0.06, 0.0, 0.0, 0.0, traj.sample(0.01)[0]).message


@pytest.mark.parametrize('axis', ['x', 'y'])
def test_a_design_torque_scale_divides_the_command_and_nothing_else(axis):
    """Actuators that deliver k x the command (an identified torque_scale) are asked for 1/k of
    what the laws want; the laws' own shares stay in the plate's torque."""
    paper = PlantParams.paper()
    ref = np.array([0.02, 0.0, 0.0, 0.0, 0.0])
    outs = {}
    for k in (1.0, 1.25):
        ctrl = AxisController(axis=axis, mode='afl', design=paper.replace(torque_scale=k))
        outs[k] = ctrl.update(0.0, 0.01, 0.02, 0.03, -0.1, ref)
    assert outs[1.25].tau_afl == outs[1.0].tau_afl
    assert outs[1.25].tau == pytest.approx(outs[1.0].tau / 1.25, rel=1e-15)
    assert outs[1.0].tau == outs[1.0].tau_afl  # k = 1: the command as before, to the bit
