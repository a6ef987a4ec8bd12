"""The full plant against an independent Lagrangian, energy, symmetry, signs, effects and bad input."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from ballplate_common import dynamics as plant
from ballplate_common.dynamics import PlantParams, accelerations, energy, mass_matrix
from ballplate_sim.simplified import simplified_accelerations

PAPER = PlantParams.paper()
RNG_SEED = 20240601


def random_states(n, seed=RNG_SEED):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = np.concatenate([rng.uniform(-0.15, 0.15, 2), rng.uniform(-0.3, 0.3, 2)])
        qd = np.concatenate([rng.uniform(-0.5, 0.5, 2), rng.uniform(-2.0, 2.0, 2)])
        tau = rng.uniform(-0.2, 0.2, 2)
        yield q, qd, tau


# ---------------------------------------------------------------- an independent Lagrangian
def lagrangian(q, qd, p):
    """L = T - V from eqs. 2-14, written out with numpy (complex-safe, for complex-step derivatives).

    The plate rate comes from S(w) = R' R^T (eq. 3) numerically, not from the printed eq. 4.
    """
    x, y, tx, ty = q
    dx, dy, dtx, dty = qd
    cx, sx, cy, sy = np.cos(tx), np.sin(tx), np.cos(ty), np.sin(ty)
    zero, one = 0 * tx, 0 * tx + 1
    Rx = np.array([[one, zero, zero], [zero, cx, -sx], [zero, sx, cx]])
    Ry = np.array([[cy, zero, sy], [zero, one, zero], [-sy, zero, cy]])
    dRx = np.array([[zero, zero, zero], [zero, -sx, -cx], [zero, cx, -sx]]) * dtx
    dRy = np.array([[-sy, zero, cy], [zero, zero, zero], [-cy, zero, -sy]]) * dty
    R = Rx @ Ry
    dR = dRx @ Ry + Rx @ dRy
    S = dR @ R.T
    omega_p0 = np.array([S[2, 1], S[0, 2], S[1, 0]])
    omega_p1 = R.T @ omega_p0
    p_b1 = np.array([x, y, p.r + zero])
    v_b0 = dR @ p_b1 + R @ np.array([dx, dy, zero])
    omega_b1 = np.array([-dy / p.r, dx / p.r, zero]) + omega_p1
    I_p = np.diag([p.I_px, p.I_py, p.I_pz])
    T = 0.5 * omega_p1 @ I_p @ omega_p1 + 0.5 * p.m_b * v_b0 @ v_b0 + 0.5 * p.I_b * omega_b1 @ omega_b1
    V = p.m_b * p.g * (R @ p_b1)[2]
    return T - V


def grad_complex_step(f, z, h=1e-30):
    z = np.asarray(z, dtype=complex)
    out = np.empty(len(z))
    for i in range(len(z)):
        dz = z.copy()
        dz[i] += 1j * h
        out[i] = f(dz).imag / h
    return out


def euler_lagrange_residual(q, qd, qdd, tau, p, h=1e-4):
    """d/dt(dL/dq') - dL/dq - Q along q(t) = q + t q' + t^2/2 q'' (4th-order central difference in t)."""

    def momentum(t):
        qt = q + t * qd + 0.5 * t * t * qdd
        qdt = qd + t * qdd
        return grad_complex_step(lambda v: lagrangian(qt, v, p), qdt)

    dp_dt = (-momentum(2 * h) + 8 * momentum(h) - 8 * momentum(-h) + momentum(-2 * h)) / (12 * h)
    dL_dq = grad_complex_step(lambda v: lagrangian(v, qd, p), q)
    Q = np.array([0.0, 0.0, tau[0], tau[1]])
    # the size of the terms that cancel: M q'' can be large where M is ill-conditioned (printed set)
    inertial = np.linalg.norm(mass_matrix(q, p), 2) * np.linalg.norm(qdd)
    scale = max(np.abs(dp_dt).max(), np.abs(dL_dq).max(), np.abs(Q).max(), inertial)
    return dp_dt - dL_dq - Q, scale


@pytest.mark.parametrize(
    'params, tolerance',
    [
        (PAPER, 1e-11),
        (PAPER.replace(I_px=3e-3, I_py=5e-3, I_pz=7e-3), 1e-11),
        # the printed Table 2 makes M ill-conditioned (cond ~ 1e6) and q'' huge: looser, relative to M q''
        (PlantParams.printed(), 1e-8),
    ],
    ids=['paper', 'unequal-inertia', 'printed'],
)
def test_derived_model_satisfies_an_independent_euler_lagrange_residual(params, tolerance):
    for q, qd, tau in random_states(8):
        qdd = accelerations(q, qd, tau, params)
        residual, scale = euler_lagrange_residual(q, qd, qdd, tau, params)
        assert np.abs(residual).max() < tolerance * scale, (q, qd, residual, scale)


def test_euler_lagrange_residual_detects_a_small_error():
    for q, qd, tau in random_states(3):
        qdd = accelerations(q, qd, tau, PAPER)
        wrong, scale = euler_lagrange_residual(q, qd, qdd * (1 + 1e-6), tau, PAPER)
        assert np.abs(wrong).max() > 1e-8 * scale


def test_mass_matrix_is_the_hessian_of_the_independent_kinetic_energy():
    for q, qd, _ in random_states(4):
        M = mass_matrix(q, PAPER)
        h = 1e-3  # L is quadratic in q': the central second difference is exact up to rounding
        H = np.empty((4, 4))
        for i in range(4):
            for j in range(4):
                ei, ej = np.eye(4)[i] * h, np.eye(4)[j] * h
                H[i, j] = (
                    lagrangian(q, qd + ei + ej, PAPER)
                    - lagrangian(q, qd + ei - ej, PAPER)
                    - lagrangian(q, qd - ei + ej, PAPER)
                    + lagrangian(q, qd - ei - ej, PAPER)
                ) / (4 * h * h)
        np.testing.assert_allclose(M, H, rtol=1e-6, atol=1e-9)
        assert np.all(np.linalg.eigvalsh(M) > 0)


def test_energy_is_t_plus_v_of_the_independent_lagrangian():
    for q, qd, _ in random_states(4):
        L = lagrangian(q, qd, PAPER)
        L_rest = lagrangian(q, np.zeros(4), PAPER)  # = -V
        T = L - L_rest
        assert energy(q, qd, PAPER) == pytest.approx(T - L_rest, rel=1e-12, abs=1e-15)


def test_power_balance_dE_dt_equals_torque_times_plate_rate():
    # independent of integration: d/dt (T + V) along (q', q'') must be tau . theta'
    for q, qd, tau in random_states(6):
        qdd = accelerations(q, qd, tau, PAPER)
        h = 1e-5
        e = [energy(q + t * qd + 0.5 * t * t * qdd, qd + t * qdd, PAPER) for t in (-h, h)]
        assert (e[1] - e[0]) / (2 * h) == pytest.approx(tau @ qd[2:], rel=1e-6, abs=1e-9)


def test_numba_kernel_agrees_with_numpy_solve():
    P = plant.param_vector(PlantParams.named('hardware'))
    for q, qd, tau in random_states(6):
        a = np.array(plant.accel_kernel(*q, *qd, *tau, P))
        np.testing.assert_allclose(a, plant.accelerations_numpy(q, qd, tau, P), rtol=1e-10, atol=1e-12)


def test_fallback_without_numba_gives_the_same_accelerations():
    q, qd, tau = next(random_states(1))
    code = (
        'import json, numpy as np; from ballplate_common import dynamics as plant; '
        f'a = plant.accelerations({q.tolist()}, {qd.tolist()}, {tau.tolist()}, plant.PlantParams.paper()); '
        'print(json.dumps([plant.NUMBA_ENABLED, a.tolist()]))'
    )
    env = dict(os.environ, BALLPLATE_NO_NUMBA='1')
    out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True, check=True)
    enabled, a = json.loads(out.stdout)
    assert enabled is False
    np.testing.assert_allclose(a, accelerations(q, qd, tau, PAPER), rtol=1e-12)


# ---------------------------------------------------------------- signs and symmetry
def test_theta_y_positive_rolls_ball_to_plus_x_at_five_sevenths_g():
    theta = 0.02
    a = accelerations([0, 0, 0, theta], np.zeros(4), [0, 0], PAPER)
    assert a[0] == pytest.approx(PAPER.A_x * PAPER.m_b * PAPER.g * math.sin(theta), rel=1e-12)
    solid = PAPER.replace(I_b=0.4 * PAPER.m_b * PAPER.r**2)
    a_solid = accelerations([0, 0, 0, theta], np.zeros(4), [0, 0], solid)
    assert a_solid[0] == pytest.approx(5 / 7 * 9.81 * math.sin(theta), rel=1e-12)
    assert a[1] == 0.0


def test_theta_x_positive_rolls_ball_to_minus_y():
    theta = 0.02
    a = accelerations([0, 0, theta, 0], np.zeros(4), [0, 0], PAPER)
    assert a[1] == pytest.approx(-PAPER.A_x * PAPER.m_b * PAPER.g * math.sin(theta), rel=1e-12)
    assert a[0] == 0.0


def test_positive_torque_accelerates_its_plate_angle_positively():
    a = accelerations(np.zeros(4), np.zeros(4), [0.1, 0.0], PAPER)
    assert a[2] > 0 and a[3] == 0
    a = accelerations(np.zeros(4), np.zeros(4), [0.0, 0.1], PAPER)
    assert a[3] > 0 and a[2] == 0


def test_mirror_symmetries_hold_at_random_states():
    # mirror x -> -x maps (x, y, theta_x, theta_y) to (-x, y, theta_x, -theta_y), tau_y -> -tau_y;
    # mirror y -> -y maps it to (x, -y, -theta_x, theta_y), tau_x -> -tau_x (R = Rx Ry commutes with both)
    for flip_q, flip_tau in (([-1, 1, 1, -1], [1, -1]), ([1, -1, -1, 1], [-1, 1])):
        flip_q, flip_tau = np.array(flip_q), np.array(flip_tau)
        for q, qd, tau in random_states(5):
            a = accelerations(q, qd, tau, PAPER)
            a_mirror = accelerations(flip_q * q, flip_q * qd, flip_tau * tau, PAPER)
            np.testing.assert_allclose(a_mirror, flip_q * a, rtol=1e-11, atol=1e-13)


def test_x_and_y_axes_are_the_same_ball_on_beam_up_to_the_y_sign():
    # on its own axis (other axis at rest), y with theta_x behaves like -x with theta_y
    for q, qd, tau in random_states(5):
        x, th, dx, dth, t = q[0], q[3], qd[0], qd[3], tau[1]
        a_x = accelerations([x, 0, 0, th], [dx, 0, 0, dth], [0, t], PAPER)
        a_y = accelerations([0, -x, th, 0], [0, -dx, dth, 0], [t, 0], PAPER)
        np.testing.assert_allclose([a_y[1], a_y[2]], [-a_x[0], a_x[3]], rtol=1e-11, atol=1e-13)
        assert a_x[1] == 0 and a_x[2] == 0 and a_y[0] == 0 and a_y[3] == 0


# ---------------------------------------------------------------- simplified model (eqs. 17/18)
def test_simplified_model_matches_eq17_by_hand():
    m, r, I_b, I_p, g = PAPER.m_b, PAPER.r, PAPER.I_b, PAPER.I_py, PAPER.g
    x, dx, th, dth, tau = 0.05, 0.1, 0.03, -0.4, 0.02
    a = simplified_accelerations([x, 0, 0, th], [dx, 0, 0, dth], [0, tau], PAPER)
    assert a[0] == pytest.approx((m * x * dth**2 + m * g * math.sin(th)) / (m + I_b / r**2))
    assert a[3] == pytest.approx(
        (tau - 2 * m * x * dx * dth + m * g * x * math.cos(th) + m * g * r * math.sin(th)) / (m * x**2 + I_b + I_p)
    )


def test_simplified_model_with_corrected_y_sign_agrees_with_full_model_to_first_order():
    # near the origin at rest the coupling terms are small: both models' ball accelerations agree
    for axis_q, ball in (([0, 0, 0, 0.01], 0), ([0, 0, 0.01, 0], 1)):
        full = accelerations(axis_q, np.zeros(4), [0, 0], PAPER)
        simple = simplified_accelerations(axis_q, np.zeros(4), [0, 0], PAPER)
        assert simple[ball] == pytest.approx(full[ball], rel=0.02)
        assert np.sign(simple[ball]) == np.sign(full[ball]) != 0


def test_simplified_model_and_full_model_differ_by_the_dropped_coupling():
    # with the plate accelerating, the full model's x'' carries -(I_b/r + m_b r) theta_y''/(m_b + I_b/r^2)
    tau = [0.0, 0.2]
    full = accelerations(np.zeros(4), np.zeros(4), tau, PAPER)
    simple = simplified_accelerations(np.zeros(4), np.zeros(4), tau, PAPER)
    assert simple[0] == 0.0
    coupling = PAPER.I_b / PAPER.r + PAPER.m_b * PAPER.r
    assert full[0] == pytest.approx(-coupling * full[3] / (PAPER.m_b + PAPER.I_b / PAPER.r**2), rel=1e-12)


# ---------------------------------------------------------------- non-ideal effects in the dynamics
def test_dissipative_forces_are_the_hand_computed_generalised_forces():
    p = PAPER.replace(
        rolling_resistance=0.003,
        rolling_resistance_speed=2e-4,
        joint_viscous_friction=0.002,
        joint_coulomb_friction=0.005,
        joint_friction_speed=2e-3,
    )
    q = np.array([0.05, -0.02, 0.03, -0.04])
    qd = np.array([0.03, -0.04, 0.5, -0.2])
    tau = np.array([0.01, 0.02])
    delta = accelerations(q, qd, tau, p) - accelerations(q, qd, tau, PAPER)
    normal = p.m_b * p.g * math.cos(q[2]) * math.cos(q[3])
    speed = math.sqrt(qd[0] ** 2 + qd[1] ** 2 + 2e-4**2)
    expected = np.array(
        [
            -0.003 * normal * qd[0] / speed,
            -0.003 * normal * qd[1] / speed,
            -0.002 * qd[2] - 0.005 * qd[2] / math.hypot(qd[2], 2e-3),
            -0.002 * qd[3] - 0.005 * qd[3] / math.hypot(qd[3], 2e-3),
        ]
    )
    np.testing.assert_allclose(mass_matrix(q, p) @ delta, expected, rtol=1e-9, atol=1e-14)


def test_friction_only_removes_energy():
    p = PlantParams.named('hardware')
    for q, qd, _ in random_states(5):
        qdd = accelerations(q, qd, [0, 0], p)
        h = 1e-5
        e = [energy(q + t * qd + 0.5 * t * t * qdd, qd + t * qdd, p) for t in (-h, h)]
        assert (e[1] - e[0]) / (2 * h) < 0


def test_level_offset_makes_a_ball_at_rest_on_the_read_level_plate_accelerate():
    offset = math.radians(0.8)
    p = PAPER.replace(level_offset_y=offset, level_offset_x=-offset)
    a = accelerations(np.zeros(4), np.zeros(4), [0, 0], p)
    # true angles (-offset, offset): x'' = A m g sin(offset) cos(-offset), y'' = +A m g sin(offset)
    hand = p.A_x * p.m_b * p.g * math.sin(offset)
    assert a[0] == pytest.approx(hand * math.cos(offset), rel=1e-9)
    assert a[1] == pytest.approx(hand, rel=1e-9)
    assert accelerations(np.zeros(4), np.zeros(4), [0, 0], PAPER)[:2].tolist() == [0.0, 0.0]
    # and it is the same physics as reading the true angle
    np.testing.assert_allclose(a, accelerations([0, 0, -offset, offset], np.zeros(4), [0, 0], PAPER))


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    'q, qd, tau, error',
    [
        ([0, 0, 0], np.zeros(4), [0, 0], ValueError),
        (np.zeros(4), np.zeros((2, 2)), [0, 0], ValueError),
        (np.zeros(4), np.zeros(4), [0, 0, 0], ValueError),
        ([0, 0, math.nan, 0], np.zeros(4), [0, 0], ValueError),
        (np.zeros(4), [0, math.inf, 0, 0], [0, 0], ValueError),
        (np.zeros(4), np.zeros(4), [0, 'a'], TypeError),
        (np.zeros(4), np.zeros(4), None, ValueError),
    ],
)
def test_bad_state_or_torque_is_rejected(q, qd, tau, error):
    with pytest.raises(error):
        accelerations(q, qd, tau, PAPER)


def test_bad_params_are_rejected():
    with pytest.raises(TypeError):
        accelerations(np.zeros(4), np.zeros(4), [0, 0], {'m_b': 0.067})
    with pytest.raises(ValueError):
        PlantParams(m_b=-0.067)
    with pytest.raises(ValueError):
        PlantParams.from_mapping({'m_b': 0.067, 'friction': 0.1})
    with pytest.raises(TypeError):
        mass_matrix(np.zeros(4), None)
