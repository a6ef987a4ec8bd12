"""Inverse dynamics along a reference (the bound controller's feedforward) on a hand-made linear
plant whose periodic solution is known in closed form; the bound mode of AxisController.

The full plant's inverse is checked against the simulator in ballplate_bringup/test/test_bound.py.
"""

import math

import numpy as np
import pytest

from ballplate_common.params import PlantParams
from ballplate_control.axis_controller import MODES, NODE_MODES, SECTIONS_USED, AxisController
from ballplate_control.inverse_dynamics import HoldFeedforward, plate_dynamics, solve
from ballplate_control.trajectories import make_trajectory

# Per axis (ball u, joint angle a, torque T): u'' + C a'' = G a (the ball rows of eq. 16 with the
# m_b r + I_b/r coupling, linearised) and C u'' + I a'' = T. The y pair is the same with the
# sign of a flipped (a positive theta_x rolls the ball to -y, as in eq. 16).
C, G, I_P = 0.0123, 6.83, 4.5e-3  # k = G/C = 555 s^-2, about the real plant's
M2 = np.array([[1.0, C], [C, I_P]])
M2_INV = np.linalg.inv(M2)


def linear_plant(q, qd, tau):
    """q = (x, y, theta_x, theta_y): x pairs with theta_y and tau_y, y with -theta_x, -tau_x."""
    out = np.empty((q.shape[0], 4))
    for ball, joint, tau_col, sign in ((0, 3, 1, 1.0), (1, 2, 0, -1.0)):
        rhs = np.stack((G * sign * q[:, joint], sign * tau[:, tau_col]), axis=1)
        acc = rhs @ M2_INV.T
        out[:, ball], out[:, joint] = acc[:, 0], sign * acc[:, 1]
    return out


def circle_solution(R, w, t):
    """theta_y(t) = A sin wt for x = R sin wt: -R w^2 - C A w^2 = G A; tau_y = -(C R + I A) w^2 sin wt."""
    A = -R * w**2 / (G + C * w**2)
    return A * np.sin(w * t), -(C * R + I_P * A) * w**2 * np.sin(w * t)


def test_plate_dynamics_solves_the_ball_rows_for_tau():
    # a state on x = 0.05 sin 3t: tau and theta'' from the closed form above
    R, w, t = 0.05, 3.0, 0.4
    theta, tau = circle_solution(R, w, np.array([t]))
    ball = np.array([[[R * math.sin(w * t), R * w * math.cos(w * t), -R * w**2 * math.sin(w * t)], [0.0, 0.0, 0.0]]])
    th = np.array([[0.0, theta[0]]])
    rate = np.array([[0.0, theta[0] / math.tan(w * t) * w]])  # A w cos wt
    acc, torque = plate_dynamics(linear_plant, ball, th, rate)
    assert torque[0] == pytest.approx([0.0, tau[0]], rel=1e-12, abs=1e-15)
    assert acc[0] == pytest.approx([0.0, -(w**2) * theta[0]], rel=1e-12, abs=1e-15)


def test_the_circle_has_its_periodic_angles_and_torques():
    R, w = 0.06, 6.0
    inv = solve(make_trajectory('circle', radius=R, omega=w), linear_plant, 3.0)
    sel = (inv.t >= 0.0) & (inv.t <= 3.0)
    t = inv.t[sel]
    theta_y, tau_y = circle_solution(R, w, t)
    y_theta_x, y_tau_x = circle_solution(R, w, t + math.pi / (2 * w))  # y = R cos wt, sign flipped
    amp = np.max(np.abs(theta_y))
    # second-order differences at 0.25 ms: theta within 1e-7 of its amplitude
    assert np.max(np.abs(inv.theta[sel, 1] - theta_y)) < 1e-7 * amp  # measured 1.2e-8
    assert np.max(np.abs(inv.theta[sel, 0] + y_theta_x)) < 1e-7 * amp
    assert np.max(np.abs(inv.tau[sel, 1] - tau_y)) < 1e-6 * np.max(np.abs(tau_y))  # 4.0e-7: D1 theta
    assert np.max(np.abs(inv.tau[sel, 0] + y_tau_x)) < 1e-6 * np.max(np.abs(tau_y))
    assert inv.residual <= 1e-6 and 1 <= inv.iterations <= 3  # linear: one Newton step (and round-off)
    # the hold's mean: -(B/(w T)) (cos w(t + T) - cos wt) for tau = B sin wt
    B = -(C * R + I_P * (-R * w**2 / (G + C * w**2))) * w**2
    T, t0 = 0.01, 1.234
    mean = -B / (w * T) * (math.cos(w * (t0 + T)) - math.cos(w * t0))
    assert inv.hold_torque(t0, T)[1] == pytest.approx(mean, rel=1e-6)
    assert inv.torque(t0)[1] == pytest.approx(B * math.sin(w * t0), rel=1e-6)
    with pytest.raises(ValueError, match=r'solved on \[-1, 4\] s, asked for \[3.995, 4.005\] s'):
        inv.hold_torque(3.995, T)


def test_the_table_of_holds_is_on_the_control_grid():
    inv = solve(make_trajectory('circle', radius=0.06, omega=6.0), linear_plant, 1.0)
    ff = HoldFeedforward.from_inverse(inv, 0.01, 101)
    assert ff.tau[37] == pytest.approx(inv.hold_torque(0.37, 0.01))
    assert ff.index(0.37) == 37
    for bad in (0.375, 1.01, -0.01):
        with pytest.raises(ValueError, match='defined at t = k 0.01 s, k = 0..100'):
            ff.index(bad)
    sampled = HoldFeedforward.from_inverse(inv, 0.01, 101, hold='sample')
    assert sampled.tau[37] == pytest.approx(inv.torque(0.37))
    with pytest.raises(ValueError, match='hold must be one of mean, sample'):
        HoldFeedforward.from_inverse(inv, 0.01, 101, hold='middle')


def test_bound_on_the_reference_commands_the_feedforward_alone():
    # at the desired state the AFL terms cancel: the command is the hold's torque, both axes
    traj = make_trajectory('circle', radius=0.06, omega=6.0)
    ff = HoldFeedforward.from_inverse(solve(traj, linear_plant, 1.0), 0.01, 101)
    design = PlantParams.paper()
    for axis, joint in (('x', 1), ('y', 0)):
        ctrl = AxisController(axis, 'bound', design=design, feedforward=ff)
        for k in (0, 20, 57):
            t = k * 0.01
            ref = traj.sample(t)[0 if axis == 'x' else 1]
            out = ctrl.update(t, ref[0], ref[1], ff.state[k, joint], ff.state[k, 2 + joint], ref)
            assert out.tau == pytest.approx(ff.tau[k, joint], abs=1e-15)
            assert out.tau_afl + out.tau_nn == pytest.approx(out.tau, abs=1e-15) and out.nn_active
        # off the reference AFL's feedback acts: 1 mm off moves the command
        k = 58
        ref = traj.sample(k * 0.01)[0 if axis == 'x' else 1]
        off = ctrl.update(k * 0.01, ref[0] - 1e-3, ref[1], ff.state[k, joint], ff.state[k, 2 + joint], ref)
        assert abs(off.tau - ff.tau[k, joint]) > 1e-4
        # another reference than the table's is refused
        with pytest.raises(ValueError, match='built for another reference'):
            ctrl.update(0.6, ref[0] + 0.01, ref[1], 0.0, 0.0, ref + np.array([0.01, 0, 0, 0, 0]))


def test_bound_is_a_mode_for_the_runner_and_the_sweep_but_not_the_node():
    assert 'bound' in MODES and 'bound' not in NODE_MODES and set(NODE_MODES) < set(MODES)
    assert SECTIONS_USED['bound'] == ('afl', 'limits')
    with pytest.raises(ValueError, match='mode bound needs the inverse dynamics of its whole reference'):
        AxisController('x', 'bound')
    ff = HoldFeedforward.from_inverse(
        solve(make_trajectory('circle', radius=0.06, omega=6.0), linear_plant, 0.1), 0.01, 11
    )
    with pytest.raises(ValueError, match='mode afl takes no feedforward'):
        AxisController('x', 'afl', feedforward=ff)


def test_a_reference_the_plant_cannot_follow_is_an_error():
    with pytest.raises(ValueError, match='did not converge'):
        solve(make_trajectory('circle', radius=0.06, omega=6.0), linear_plant, 0.2, max_iterations=0)
    with pytest.raises(ValueError, match='step must be finite and > 0'):
        solve(make_trajectory('circle'), linear_plant, 1.0, step=0.0)
