"""PlantSim: convergence order, energy, the actuator chain against hand values, events, bad input."""

import math

import numpy as np
import pytest

from ballplate_common.actuation import CURRENT_UNIT_A, Actuation
from ballplate_common.dynamics import PlantParams, accelerations, energy
from ballplate_sim.integrator import OFF_PLATE_M, ORDER, PlantSim, diverged

PAPER = PlantParams.paper()
Q0 = [0.05, -0.03, 0.02, -0.01]
QD0 = [0.1, 0.05, 0.3, -0.2]


def final_state(method, dt, duration=0.5, tau=(0.01, -0.02)):
    sim = PlantSim(PAPER, dt=dt, method=method, q0=Q0, qd0=QD0)
    sim.run(tau, int(round(duration / dt)))
    assert sim.t == pytest.approx(duration)
    return np.concatenate([sim.q, sim.qd])


@pytest.mark.parametrize('method', ['euler', 'rk2', 'rk4'])
def test_convergence_order(method):
    reference = final_state('rk4', 0.5 / 1600)
    coarse, fine = 0.01, 0.005
    if method == 'euler':  # Euler needs smaller steps to be in its asymptotic range
        coarse, fine = 0.002, 0.001
    err_coarse = np.abs(final_state(method, coarse) - reference).max()
    err_fine = np.abs(final_state(method, fine) - reference).max()
    ratio = err_coarse / err_fine
    expected = 2.0 ** ORDER[method]
    assert expected * 0.8 < ratio < expected * 1.25, ratio


def test_zero_torque_no_friction_conserves_energy_over_10_s():
    # With the plate free (no torque) every equilibrium is unstable: the plate tips and the ball
    # leaves the plate's real extent within ~1 s (the model has no edge). T + V is still an exact
    # invariant of eq. 16; RK4 at 1 ms must hold it over 10 s.
    sim = PlantSim(PAPER, q0=Q0, qd0=QD0)
    e0 = sim.energy()
    worst, largest_kinetic = 0.0, 0.0
    for _ in range(100):
        sim.run([0.0, 0.0], 100)
        worst = max(worst, abs(sim.energy() - e0))
        rest = energy(sim.q, np.zeros(4), PAPER)
        largest_kinetic = max(largest_kinetic, sim.energy() - rest)
    assert sim.t == pytest.approx(10.0)
    assert largest_kinetic > 100 * abs(e0)  # the test is not trivial: energy moved around
    assert worst < 1e-10 * largest_kinetic


def test_small_motion_energy_drift_is_fourth_order_small():
    # near the origin for 0.3 s (the ball stays on the plate): drift far below the energy moved
    sim = PlantSim(PAPER, q0=[0.01, 0.0, 0.0, 0.0], qd0=[0.0, 0.02, 0.05, 0.0])
    e0 = sim.energy()
    sim.run([0.0, 0.0], 300)
    assert abs(sim.energy() - e0) < 1e-12


def test_step_equals_run_of_one_and_state_is_copied():
    a, b = PlantSim(PAPER, q0=Q0, qd0=QD0), PlantSim(PAPER, q0=Q0, qd0=QD0)
    for _ in range(5):
        a.step([0.01, 0.02])
    b.run([0.01, 0.02], 5)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.qd, b.qd)
    q = a.q
    q[0] = 99.0
    assert a.q[0] != 99.0
    np.testing.assert_array_equal(a.tau_applied, [0.01, 0.02])  # ideal chain: applied = commanded


def test_reset_restores_initial_state_time_and_events():
    sim = PlantSim(PAPER.replace(torque_limit=0.1))
    sim.run([1.0, 0.0], 10)
    assert sim.events['torque_saturated'] == 10
    sim.reset(q0=Q0, qd0=QD0)
    assert sim.t == 0.0
    np.testing.assert_array_equal(sim.q, Q0)
    np.testing.assert_array_equal(sim.qd, QD0)
    assert sim.events == {'angle_limit': 0, 'torque_saturated': 0, 'current_clamped': 0}


def test_one_rk4_step_from_rest_matches_the_acceleration():
    # from rest, x(dt) ~ x0 + 1/2 a dt^2
    sim = PlantSim(PAPER, q0=[0, 0, 0, 0.01])
    sim.step([0, 0])
    a = accelerations([0, 0, 0, 0.01], np.zeros(4), [0, 0], PAPER)
    assert sim.q[0] == pytest.approx(0.5 * a[0] * 1e-6, rel=1e-3)


# ---------------------------------------------------------------- the hardware profile
def test_hardware_profile_has_every_effect_on():
    hw = PlantParams.named('hardware')
    assert not hw.ideal and PAPER.ideal
    assert hw.rolling_resistance > 0 and hw.joint_coulomb_friction > 0 and hw.joint_viscous_friction > 0
    # an assembly error of about a degree (tuned to the paper's AFL offset, docs/reproduction.md)
    assert 0.5 <= abs(math.degrees(hw.level_offset_x)) <= 1.5
    assert 0.5 <= abs(math.degrees(hw.level_offset_y)) <= 1.5
    assert hw.motor_chain and hw.actuator_time_constant > 0
    assert math.isfinite(hw.torque_limit) and math.isfinite(hw.angle_limit)
    PlantSim(hw).run([0.05, -0.05], 200)  # runs


def test_rolling_resistance_stops_a_slowly_rolling_ball_after_the_hand_computed_distance():
    mu, v0 = 0.003, 0.02
    # a massive plate stays level: the ball alone decelerates at mu g m_b/(m_b + I_b/r^2)
    p = PAPER.replace(rolling_resistance=mu, I_px=1e5, I_py=1e5, I_pz=2e5)
    sim = PlantSim(p, qd0=[v0, 0, 0, 0])
    sim.run([0, 0], 3000)
    deceleration = mu * p.g * p.m_b * p.A_x
    assert abs(sim.qd[0]) < 1e-3 * v0
    assert sim.q[0] == pytest.approx(v0**2 / (2 * deceleration), rel=0.02)
    free = PlantSim(p.replace(rolling_resistance=0.0), qd0=[v0, 0, 0, 0])
    free.run([0, 0], 3000)
    assert free.qd[0] == pytest.approx(v0, rel=1e-3)


def test_level_offset_makes_a_ball_at_rest_roll_on_the_read_level_plate():
    offset = math.radians(0.8)
    p = PAPER.replace(level_offset_y=offset, I_px=1e5, I_py=1e5, I_pz=2e5)
    sim = PlantSim(p)
    sim.run([0, 0], 200)
    a = p.A_x * p.m_b * p.g * math.sin(offset)
    assert sim.q[0] == pytest.approx(0.5 * a * 0.2**2, rel=1e-3)
    assert abs(sim.q[3]) < 1e-6  # reading stays ~0


def test_joint_coulomb_friction_stops_a_rotating_plate_at_the_hand_computed_angle():
    tc, b, w0 = 0.005, 0.0, 0.2
    # a (nearly) massless ball: the plate alone decelerates at tau_c / I_px (smoothed sign: ~1 % tail)
    p = PAPER.replace(joint_coulomb_friction=tc, joint_viscous_friction=b, m_b=1e-12, I_b=1e-19)
    sim = PlantSim(p, qd0=[0, 0, w0, 0])
    sim.run([0, 0], 400)
    assert abs(sim.qd[2]) < 1e-3 * w0
    assert sim.q[2] == pytest.approx(p.I_px * w0**2 / (2 * tc), rel=0.01)


def test_joint_viscous_friction_decays_the_plate_rate_exponentially():
    b, w0 = 0.002, 0.2
    p = PAPER.replace(joint_viscous_friction=b, m_b=1e-12, I_b=1e-19)
    sim = PlantSim(p, qd0=[0, 0, 0, w0])
    sim.run([0, 0], 1000)
    assert sim.qd[3] == pytest.approx(w0 * math.exp(-b / p.I_py * 1.0), rel=1e-6)


def test_torque_saturation():
    sim = PlantSim(PAPER.replace(torque_limit=0.5))
    sim.step([2.0, -0.3])
    np.testing.assert_array_equal(sim.tau_applied, [0.5, -0.3])
    assert sim.events['torque_saturated'] == 1


def test_actuator_lag_is_the_exact_first_order_response():
    tc, dt, tau0, n = 0.004, 1e-3, 0.2, 5
    sim = PlantSim(PAPER.replace(actuator_time_constant=tc), dt=dt)
    sim.run([0.0, tau0], n)
    # average of tau0 (1 - exp(-t/T)) over the n-th step, by hand
    t0, t1 = (n - 1) * dt, n * dt
    expected = tau0 * (1 - tc / dt * (math.exp(-t0 / tc) - math.exp(-t1 / tc)))
    assert sim.tau_applied[1] == pytest.approx(expected, rel=1e-12)
    assert sim.tau_applied[0] == 0.0


def test_torque_scale_multiplies_the_delivered_torque_after_the_chain():
    sim = PlantSim(PAPER.replace(torque_scale=0.8))
    sim.step([0.25, -0.5])
    np.testing.assert_array_equal(sim.tau_applied, [0.2, -0.4])
    chained = PlantSim(PAPER.replace(motor_chain=True, torque_scale=0.8))
    chained.step([0.0, 0.3])
    # the chain's 0.301555 N m of the hand computation below, times 0.8
    assert chained.tau_applied[1] == pytest.approx(0.8 * (1.3 * 126 * 2.69e-3 - 0.32) / 0.4, rel=1e-12)
    assert not PAPER.replace(torque_scale=0.8).ideal


def test_motor_chain_round_trip_equals_hand_values_and_actuation():
    sim = PlantSim(PAPER.replace(motor_chain=True))
    sim.step([0.0, 0.3])
    # by hand at theta = 0: tau_m = (d/l) tau = 0.4 * 0.3 = 0.12 N m; i = (0.12 + 0.32)/1.3 = 0.338462 A;
    # units = round(0.338462 / 2.69e-3) = 126; i' = 126 * 2.69e-3 = 0.33894 A;
    # tau_m' = 1.3 i' - 0.32 = 0.120622 N m; tau = tau_m' / 0.4 = 0.301555 N m
    assert sim.tau_applied[1] == pytest.approx((1.3 * 126 * 2.69e-3 - 0.32) / 0.4, rel=1e-12)
    assert sim.tau_applied[1] == pytest.approx(0.301555, abs=1e-6)
    assert sim.tau_applied[0] == 0.0
    act = Actuation()
    q = sim.q
    sim.step([0.0, 0.3])  # now at a non-zero angle: the linkage's cosines enter
    units = act.units_for_plate_torque(0.3, act.motor_angle(q[3]), q[2])
    assert sim.tau_applied[1] == act.delivered_plate_torque(units, act.motor_angle(q[3]), q[2])


def test_motor_chain_clamps_current_at_the_limit():
    limit = 0.5
    sim = PlantSim(PAPER.replace(motor_chain=True, current_limit=limit))
    sim.step([-2.0, 0.0])
    units = int(limit / CURRENT_UNIT_A)  # 185
    assert sim.tau_applied[0] == pytest.approx(-(1.3 * units * CURRENT_UNIT_A - 0.32) / 0.4, rel=1e-12)
    assert sim.events['current_clamped'] == 1


def test_angle_limit_holds_under_a_large_torque():
    limit = 0.1
    sim = PlantSim(PAPER.replace(angle_limit=limit))
    sim.run([0.5, -0.5], 500)
    assert sim.q[2] == limit and sim.q[3] == -limit
    assert sim.qd[2] == 0.0 and sim.qd[3] == 0.0
    assert sim.events['angle_limit'] > 0
    sim.run([-0.5, 0.5], 50)  # leaves the stop freely
    assert abs(sim.q[2]) < limit and abs(sim.q[3]) < limit


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize('tau', [[math.nan, 0.0], [0.0, math.inf], [0.0], [[0, 0]], 'ab'])
def test_bad_command_is_rejected(tau):
    sim = PlantSim(PAPER)
    with pytest.raises((ValueError, TypeError)):
        sim.step(tau)
    assert sim.t == 0.0


@pytest.mark.parametrize(
    'kwargs',
    [
        dict(dt=0.0),
        dict(dt=-1e-3),
        dict(dt=math.nan),
        dict(method='rk45'),
        dict(q0=[0, 0, 0]),
        dict(qd0=[0, 0, math.nan, 0]),
    ],
)
def test_bad_construction_is_rejected(kwargs):
    with pytest.raises(ValueError):
        PlantSim(PAPER, **kwargs)


def test_bad_params_and_step_count_are_rejected():
    with pytest.raises(TypeError):
        PlantSim({'m_b': 0.067})
    with pytest.raises(ValueError):
        PlantSim(PAPER).run([0, 0], -1)
    with pytest.raises(ValueError):
        PlantSim(PAPER.replace(angle_limit=0.1), q0=[0, 0, 0.2, 0])


@pytest.mark.parametrize(
    'q, expected',
    [
        ([0.0, 0.0, 0.0, 0.0], False),
        ([0.15, -0.15, 0.2, -0.2], False),  # on the plate's corner, tilted
        ([1.0, -1.0, 0.0, 0.0], False),  # at the limit: still on (strictly beyond ends)
        ([1.0 + 1e-9, 0.0, 0.0, 0.0], True),
        ([0.0, -1.5, 0.0, 0.0], True),
        ([0.0, 0.0, 5.0, 0.0], False),  # the plate angle is the hard stop's job, not this test's
        ([math.nan, 0.0, 0.0, 0.0], True),
        ([0.0, 0.0, 0.0, math.inf], True),  # a non-finite angle too
    ],
)
def test_diverged_is_off_the_plate_by_a_metre_or_not_finite(q, expected):
    assert OFF_PLATE_M == 1.0
    assert diverged(q) is expected
    assert diverged(np.array(q)) is expected
