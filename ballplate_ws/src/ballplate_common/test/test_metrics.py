"""compute_metrics against hand-computed series."""

import json
import math

import numpy as np
import pytest

from ballplate_common.metrics import METRIC_KEYS, compute_metrics, default_steady_state_from_s, settling_time_s

R = 0.06
OMEGA = 6.0


def circle(t, radius, phase=0.0):
    return np.column_stack([radius * np.cos(OMEGA * t + phase), radius * np.sin(OMEGA * t + phase)])


def test_circle_of_radius_r_plus_delta_gives_rms_radial_delta():
    t = np.linspace(0.0, 10.0, 2001)
    delta = 0.003
    m = compute_metrics(t, circle(t, R + delta), circle(t, R), 'circle', 5.0, radius_m=R)
    assert m['rms_radial_m'] == pytest.approx(delta, abs=1e-12)
    assert m['mean_radial_error_m'] == pytest.approx(delta, abs=1e-12)
    # same phase, so the tracking error is the radial offset too
    assert m['rms_tracking_m'] == pytest.approx(delta, abs=1e-12)
    assert m['steady_state_error_m'] == m['rms_tracking_m']
    assert m['overshoot_m'] is None
    assert not m['diverged']


def test_circle_with_phase_lag_separates_radial_and_tracking_error():
    # on the right circle but lagging by phi: radial error 0, tracking error = chord 2 R sin(phi/2)
    t = np.linspace(0.0, 10.0, 2001)
    phi = 0.1
    m = compute_metrics(t, circle(t, R, -phi), circle(t, R), 'circle')
    assert m['rms_radial_m'] == pytest.approx(0.0, abs=1e-12)
    assert m['rms_tracking_m'] == pytest.approx(2 * R * math.sin(phi / 2), rel=1e-12)
    assert m['max_error_m'] == pytest.approx(2 * R * math.sin(phi / 2), rel=1e-12)
    # default rule: circles from t0 + min(5 s, half the run)
    assert m['steady_state_from_s'] == 5.0
    # radius inferred from the reference
    assert m['radius_m'] == pytest.approx(R, rel=1e-12)


def test_radius_inside_gives_negative_mean_radial_error():
    t = np.linspace(0.0, 4.0, 401)
    m = compute_metrics(t, circle(t, R - 0.002), circle(t, R), 'circle-slow')
    assert m['mean_radial_error_m'] == pytest.approx(-0.002, abs=1e-12)
    assert m['steady_state_from_s'] == 2.0  # half of a 4 s run


def exponential_approach(t, target, tau, p0=(0.0, 0.0)):
    target, p0 = np.asarray(target), np.asarray(p0)
    return target + np.outer(np.exp(-t / tau), p0 - target)


def test_stabilize_first_order_settling_and_offset():
    t = np.linspace(0.0, 10.0, 10001)
    target = np.array([0.1, -0.1])
    offset = np.array([-0.0006, 0.0008])  # |offset| = 1 mm
    tau = 0.5
    p = exponential_approach(t, target + offset, tau)
    p_d = np.tile(target, (t.size, 1))
    m = compute_metrics(t, p, p_d, 'stabilize', 5.0)
    # mean over t >= 5 s of p - target = offset - (target + offset) * mean(exp(-t/tau)): 1 mm
    # plus a transient remainder of ~0.14 m * tau/5 s * e^-10 = 0.6 um
    tail = np.mean(np.exp(-t[t >= 5.0] / tau))
    assert m['steady_state_error_m'] == pytest.approx(np.linalg.norm(offset - (target + offset) * tail), rel=1e-9)
    assert m['steady_state_error_m'] == pytest.approx(0.001, abs=1e-6)
    assert m['final_position_m'] == pytest.approx(list(target + offset), abs=1e-9)
    # band = max(5 mm, 2 % of 0.1414 m) = 5 mm; |e| = |p - target| crosses it at the t solving
    # |(target + offset) e^{-t/tau} - offset| = band -- solve by hand with bisection
    band = 0.005
    lo, hi = 0.0, 10.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        err = np.linalg.norm((-(target + offset)) * math.exp(-mid / tau) + offset)
        lo, hi = (mid, hi) if err > band else (lo, mid)
    assert m['settling_band_m'] == band
    assert m['settling_time_s'] == pytest.approx(hi, abs=1.5e-3)  # one sample step
    assert m['overshoot_m'] == 0.0  # monotone approach to a point short of the target
    assert m['rms_radial_m'] is None


def test_stabilize_overshoot_along_approach():
    # goes straight from 0 to 1.2 x target, then back to target: overshoot = 0.2 |target|
    t = np.linspace(0.0, 3.0, 301)
    target = np.array([0.1, -0.1])
    s = np.interp(t, [0.0, 1.0, 2.0, 3.0], [0.0, 1.2, 1.0, 1.0])
    p = np.outer(s, target)
    m = compute_metrics(t, p, np.tile(target, (t.size, 1)), 'stabilize')
    assert m['overshoot_m'] == pytest.approx(0.2 * np.linalg.norm(target), rel=1e-12)


def test_default_stabilize_window_is_after_settling_and_midpoint():
    t = np.linspace(0.0, 10.0, 1001)
    target = np.array([0.1, -0.1])
    p = exponential_approach(t, target, 0.5)
    p_d = np.tile(target, (t.size, 1))
    assert default_steady_state_from_s(t, p, p_d, 'stabilize') == pytest.approx(5.0)
    slow = exponential_approach(t, target, 3.0)  # settles at 3 ln(0.1414/0.005) = 10.02 s: never
    assert default_steady_state_from_s(t, slow, p_d, 'stabilize') == pytest.approx(5.0)
    assert compute_metrics(t, slow, p_d, 'stabilize')['settling_time_s'] is None


def test_settling_time_hand_series():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    assert settling_time_s(t, np.array([5, 3, 0.5, 2, 0.1]), 1.0) == 4.0
    assert settling_time_s(t, np.array([0.1, 0.1, 0.1, 0.1, 0.1]), 1.0) == 0.0
    assert settling_time_s(t, np.array([0.1, 0.1, 0.1, 0.1, 3.0]), 1.0) is None


def test_divergence_nan_and_off_plate():
    t = np.linspace(0.0, 2.0, 201)
    p_d = np.zeros((t.size, 2))
    p = np.zeros((t.size, 2))
    p[150:, 0] = np.linspace(0.0, 0.5, 51)  # rolls off a 0.15 m half-width plate
    m = compute_metrics(t, p, p_d, 'stabilize', 0.5)
    assert m['diverged'] is True
    assert m['settling_time_s'] is None
    p2 = np.zeros((t.size, 2))
    p2[100, 1] = np.nan
    assert compute_metrics(t, p2, p_d, 'stabilize', 0.5)['diverged'] is True
    assert compute_metrics(t, np.zeros((t.size, 2)), p_d, 'stabilize', 0.5)['diverged'] is False


def test_keys_json_and_context():
    t = np.linspace(0.0, 2.0, 21)
    m = compute_metrics(t, circle(t, R), circle(t, R), 'circle', controller='afl', seed=3)
    assert set(METRIC_KEYS) <= set(m)
    assert m['controller'] == 'afl' and m['seed'] == 3
    json.loads(json.dumps(m, allow_nan=False))


@pytest.mark.parametrize(
    'args, match',
    [
        (dict(kind='spiral'), 'unknown scenario kind'),
        (dict(p=np.zeros((3, 2))), 'shape'),
        (dict(t=np.array([0.0, 2.0, 1.0, 3.0])), 'increasing'),
        (dict(p_d=np.full((4, 2), np.nan)), 'reference'),
        (dict(steady_state_from_s=99.0), 'after the last sample'),
    ],
)
def test_bad_input(args, match):
    base = dict(t=np.arange(4.0), p=np.zeros((4, 2)), p_d=np.zeros((4, 2)), kind='stabilize', steady_state_from_s=None)
    base.update(args)
    with pytest.raises(ValueError, match=match):
        compute_metrics(base['t'], base['p'], base['p_d'], base['kind'], base['steady_state_from_s'])
