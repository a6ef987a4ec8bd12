"""AFL base law (Sect. 3.1, Appendix) against the simplified model eq. 17, written out here."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ballplate_common.params import PlantParams
from ballplate_control.afl import AflLaw, closed_loop_matrix, gains_from_poles

P = PlantParams.paper()


def simplified_x_axis(params, torque):
    """Eq. 17 (x axis, theta = theta_y, I_p = I_py) as a first-order ODE under torque(t).

    Written independently of ballplate_control.afl: 17a solved for x'', 17b for theta''.
    """
    m, r, Ib, Ip, g = params.m_b, params.r, params.I_b, params.I_py, params.g

    def accelerations(t, s):
        x, xd, th, thd = s
        xdd = (m * x * thd**2 + m * g * math.sin(th)) / (m + Ib / r**2)
        thdd = (torque(t) - 2 * m * x * xd * thd + m * g * x * math.cos(th) + m * g * r * math.sin(th)) / (
            m * x**2 + Ib + Ip
        )
        return xdd, thdd

    def rhs(t, s):
        xdd, thdd = accelerations(t, s)
        return [s[1], xdd, s[3], thdd]

    return rhs, accelerations


def torque_signal(t):
    return 0.03 * math.sin(3.0 * t) + 0.01 * math.cos(7.0 * t) - 0.005


@pytest.fixture(scope='module')
def trajectory():
    rhs, acc = simplified_x_axis(P, torque_signal)
    sol = solve_ivp(
        rhs, (0.0, 1.5), [0.04, 0.1, 0.05, -0.3], method='DOP853', rtol=1e-12, atol=1e-13, dense_output=True
    )
    assert sol.success
    return sol, acc


def test_gains_of_four_poles_at_minus_seven_are_the_papers():
    # Sect. 5: all roots at -7 -> [K1..K4] = [2401, 1372, 294, 28] = coefficients of (s+7)^4
    assert gains_from_poles([-7, -7, -7, -7]) == pytest.approx((2401, 1372, 294, 28), rel=1e-12)


def test_closed_loop_matrix_has_the_chosen_eigenvalues():
    gains = gains_from_poles([-7, -7, -7, -7])
    a_cl = closed_loop_matrix(gains)
    # characteristic polynomial det(sI - A_cl) = (s + 7)^4 = binomial(4, k) 7^k
    assert np.poly(a_cl) == pytest.approx([1, 4 * 7, 6 * 49, 4 * 343, 2401], rel=1e-9)
    # a 4-fold eigenvalue is ill-conditioned numerically (error ~ eps^(1/4)); 1e-2 is ample
    assert np.max(np.abs(np.linalg.eigvals(a_cl) + 7.0)) < 1e-2
    poles = [-2 + 3j, -2 - 3j, -5, -9]
    eig = np.sort_complex(np.linalg.eigvals(closed_loop_matrix(gains_from_poles(poles))))
    assert eig == pytest.approx(np.sort_complex(np.array(poles)), abs=1e-9)


@pytest.mark.parametrize(
    'poles', [[-7, -7, -7], [-7, -7, -7, 1.0], [-1 + 1j, -1 + 1j, -2, -3], [-7, -7, -7, float('nan')]]
)
def test_bad_poles_are_rejected(poles):
    with pytest.raises(ValueError):
        gains_from_poles(poles)


def test_dzeta4_dt_equals_alpha_plus_beta_tau_along_eq17(trajectory):
    sol, _ = trajectory
    law = AflLaw.for_axis(P, 'x')
    h = 1e-4
    for t in np.linspace(0.1, 1.4, 14):
        z_plus = law.zeta(*sol.sol(t + h))[3]
        z_minus = law.zeta(*sol.sol(t - h))[3]
        dz4 = (z_plus - z_minus) / (2 * h)
        alpha, beta = law.alpha_beta_raw(*sol.sol(t))
        predicted = alpha + beta * torque_signal(t)
        assert dz4 == pytest.approx(predicted, rel=1e-6, abs=1e-6 * abs(alpha))


def test_dzeta3_dt_minus_zeta4_is_exactly_the_dropped_term(trajectory):
    sol, acc = trajectory
    law = AflLaw.for_axis(P, 'x')
    m, Ib, r = P.m_b, P.I_b, P.r
    h = 1e-4
    worst = 0.0
    for t in np.linspace(0.1, 1.4, 14):
        s = sol.sol(t)
        dz3 = (law.zeta(*sol.sol(t + h))[2] - law.zeta(*sol.sol(t - h))[2]) / (2 * h)
        _, thdd = acc(t, s)
        dropped = 2 * m * s[0] * s[3] * thdd / (m + Ib / r**2)  # the term eq. 24 ignores
        assert dz3 - law.zeta(*s)[3] == pytest.approx(dropped, rel=1e-5, abs=1e-8)
        worst = max(worst, abs(dropped))
    assert worst > 1e-3  # the check has teeth: the term is not negligible on this path


def test_zeta3_is_the_ball_acceleration_of_eq17a(trajectory):
    sol, acc = trajectory
    law = AflLaw.for_axis(P, 'x')
    for t in (0.3, 0.9):
        s = sol.sol(t)
        assert law.zeta(*s)[2] == pytest.approx(acc(t, s)[0], rel=1e-12)


def test_tau_is_v_minus_alpha_over_beta_and_linearises():
    law = AflLaw.for_axis(P, 'x')
    state = (0.03, -0.05, 0.02, 0.1)
    ref = (0.1, 0.0, 0.0, 0.0, 0.0)
    out = law.compute(*state, ref)
    z = law.zeta(*state)
    k1, k2, k3, k4 = 2401, 1372, 294, 28
    v = k4 * (0 - z[3]) + k3 * (0 - z[2]) + k2 * (0 - z[1]) + k1 * (0.1 - z[0])
    assert out.v == pytest.approx(v, rel=1e-12)
    assert out.alpha + out.beta * out.tau == pytest.approx(v, rel=1e-12)
    assert not out.beta_guarded


def test_beta_guard_keeps_sign_and_reports():
    law = AflLaw.for_axis(P, 'x', beta_min_fraction=0.1)
    # beta ~ 2 m_b x' theta' + m_b g cos(theta): choose x' theta' so that it nearly vanishes
    th = 0.1
    thd = 2.0
    xd_zero = -P.g * math.cos(th) / (2 * thd)
    out = law.compute(0.0, xd_zero * 0.999, th, thd, (0, 0, 0, 0, 0))
    assert out.beta_guarded and out.beta == pytest.approx(law.beta_min)
    out = law.compute(0.0, xd_zero * 1.001, th, thd, (0, 0, 0, 0, 0))
    assert out.beta_guarded and out.beta == pytest.approx(-law.beta_min)
    assert law.beta_rest == pytest.approx(P.A_x * P.m_b * P.g / (P.I_b + P.I_py))


def test_design_model_enters_the_law():
    right = AflLaw.for_axis(P, 'x')
    wrong = AflLaw.for_axis(PlantParams.printed(), 'x')
    state = (0.05, 0.0, 0.01, 0.0)
    assert right.compute(*state, (0.1, 0, 0, 0, 0)).tau != pytest.approx(
        wrong.compute(*state, (0.1, 0, 0, 0, 0)).tau, rel=1e-2
    )
    y_law = AflLaw.for_axis(P.replace(I_px=2 * P.I_px), 'y')
    assert y_law.I_p == pytest.approx(2 * P.I_px)
    with pytest.raises(ValueError):
        AflLaw.for_axis(P, 'z')
