"""Constant-acceleration Kalman filter: exactness on its own model, gating, covariance, bad input."""

import math

import numpy as np
import pytest

from ballplate_vision.estimator import BallKalmanFilter, FilterConfig, _axis_matrices

# numpy >= 2 renamed trapz; the Docker image runs on Ubuntu's numpy 1.26
TRAPEZOID = getattr(np, 'trapezoid', None) or np.trapz

R_MEAS = np.diag([1e-8, 1e-8])


def test_discretisation_matches_the_integrated_white_jerk_model():
    dt, q = 0.01, 2.0
    F, Q = _axis_matrices(dt, q)
    # Q = int_0^dt F(s) G q G' F(s)' ds with G = [0, 0, 1]': integrate numerically
    s = np.linspace(0, dt, 20001)
    g = np.stack([s**2 / 2, s, np.ones_like(s)])
    Qn = q * TRAPEZOID(g[:, None, :] * g[None, :, :], s, axis=2)
    assert np.allclose(Q, Qn, rtol=1e-6)
    assert F @ np.array([1.0, 2.0, 3.0]) == pytest.approx([1 + 2 * dt + 1.5 * dt * dt, 2 + 3 * dt, 3])


def test_tracks_a_constant_acceleration_exactly_with_variable_dt():
    kf = BallKalmanFilter()
    rng = np.random.default_rng(0)
    t = 0.0

    def pos(t):
        return np.array([0.01 + 0.2 * t + 0.5 * 1.5 * t * t, -0.02 - 0.1 * t - 0.5 * 0.7 * t * t])

    kf.initialise(t, pos(t), R_MEAS)
    for _ in range(300):
        t += rng.uniform(0.004, 0.02)  # jittered frame times, occasional long gaps
        assert kf.update(t, pos(t), R_MEAS)
    assert kf.position == pytest.approx(pos(t), abs=1e-6)
    assert kf.velocity == pytest.approx([0.2 + 1.5 * t, -0.1 - 0.7 * t], abs=1e-3)
    assert kf.x[[2, 5]] == pytest.approx([1.5, -0.7], abs=0.05)
    assert np.all(np.linalg.eigvalsh(kf.P) > 0)


def test_outlier_is_gated_and_counted():
    kf = BallKalmanFilter()
    R = np.diag([1e-8, 1e-8])
    kf.initialise(0.0, [0.0, 0.0], R)
    for k in range(1, 50):
        kf.update(k / 120, [0.0, 0.0], R)
    assert not kf.update(50 / 120, [0.03, 0.0], R)  # 3 cm jump: hundreds of sigma
    assert kf.rejected_in_a_row == 1
    assert kf.position == pytest.approx([0, 0], abs=1e-4)
    assert kf.update(51 / 120, [0.0, 0.0], R) and kf.rejected_in_a_row == 0
    # d^2 threshold is the chi-square(2) 0.9999 quantile
    assert kf.config.gate_chi2 == pytest.approx(18.42, abs=0.01)


def test_prediction_covariance_grows_through_missed_frames():
    kf = BallKalmanFilter()
    kf.initialise(0.0, [0.0, 0.0], R_MEAS)
    for k in range(1, 30):
        kf.update(k / 120, [0.0, 0.0], R_MEAS)
    _, P1 = kf.predicted(30 / 120)
    _, P5 = kf.predicted(34 / 120)
    assert P5[0, 0] > P1[0, 0] > kf.P[0, 0]


def test_bad_input_is_an_error():
    kf = BallKalmanFilter()
    with pytest.raises(RuntimeError):
        kf.predicted(0.1)
    kf.initialise(1.0, [0.0, 0.0], R_MEAS)
    with pytest.raises(ValueError, match='backwards'):
        kf.update(0.5, [0.0, 0.0], R_MEAS)
    with pytest.raises(ValueError, match='finite'):
        kf.update(1.1, [math.nan, 0.0], R_MEAS)
    with pytest.raises(ValueError, match='max_dt'):
        kf.predict(5.0)
    with pytest.raises(ValueError):
        FilterConfig(jerk_psd=-1.0)


def test_cached_prediction_and_closed_form_gate_match_the_textbook_update():
    # the same filter written out with numpy.linalg (one fresh F, Q per step, solve for K)
    rng = np.random.default_rng(2)
    kf = BallKalmanFilter()
    R = np.array([[4e-8, 1e-8], [1e-8, 2e-8]])
    kf.initialise(0.0, [0.01, -0.02], R)
    x, P = kf.x.copy(), kf.P.copy()
    H = np.zeros((2, 6))
    H[0, 0] = H[1, 3] = 1.0
    t = 0.0
    for k in range(200):
        t += rng.choice([0.008, 0.009, 0.025])
        z = np.array([0.01 + 0.05 * t, -0.02 + 0.02 * math.sin(5 * t)]) + rng.normal(0, 2e-4, 2)
        if k == 120:
            z += 0.02  # an outlier: both must gate it out
        F3, Q3 = _axis_matrices(t - kf.t, kf.config.jerk_psd)
        F, Q = np.kron(np.eye(2), F3), np.kron(np.eye(2), Q3)
        x, P = F @ x, F @ P @ F.T + Q
        if k % 3 == 0:
            kf.predicted(t)  # the tracker's ROI look-ahead, cached
        S = H @ P @ H.T + R
        nu = z - H @ x
        gated = nu @ np.linalg.solve(S, nu) > kf.config.gate_chi2
        assert gated == (k == 120)
        assert kf.update(t, z, R) is (not gated)
        if not gated:
            K = P @ H.T @ np.linalg.inv(S)
            x, P = x + K @ nu, (np.eye(6) - K @ H) @ P
        assert kf.x == pytest.approx(x, rel=1e-9, abs=1e-12)
        assert kf.P == pytest.approx(P, rel=1e-6, abs=1e-15)
    assert kf.position_covariance == pytest.approx(P[np.ix_([0, 3], [0, 3])])
    assert kf.velocity_covariance == pytest.approx(P[np.ix_([1, 4], [1, 4])])


def test_closed_form_innovation_against_solve_with_correlated_noise():
    from ballplate_vision.estimator import _innovation

    rng = np.random.default_rng(4)
    for _ in range(20):
        A = rng.normal(size=(6, 6))
        P = A @ A.T + 0.1 * np.eye(6)
        B = rng.normal(size=(2, 2))
        R = B @ B.T + 0.05 * np.eye(2)
        x, z = rng.normal(size=6), rng.normal(size=2)
        S = P[np.ix_([0, 3], [0, 3])] + R
        nu = z - x[[0, 3]]
        got_nu, S_inv, d2 = _innovation(x, P, z, R)
        assert got_nu == pytest.approx(nu)
        assert S_inv == pytest.approx(np.linalg.inv(S), rel=1e-9)
        assert d2 == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-9)
