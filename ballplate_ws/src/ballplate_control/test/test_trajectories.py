"""Reference trajectories: analytic derivatives against finite differences, shapes, bad input."""

import math

import numpy as np
import pytest

from ballplate_common.scenarios import SCENARIOS, TRAJECTORY_OPTIONS, get_scenario
from ballplate_control.trajectories import make_trajectory, scenario_trajectory, smoothstep7

CASES = [
    ('fixed', dict(x=0.1, y=-0.1, duration=2.0, t0=0.5), (0.6, 1.2, 2.3)),
    ('circle', dict(radius=0.06, omega=6.0), (0.0, 0.37, 2.0)),
    ('circle', dict(radius=0.08, omega=2.0, phase=0.4, cx=0.01, ramp_duration=3.0), (0.4, 1.7, 2.9)),
    ('figure8', dict(ax=0.08, ay=0.05, omega=1.5), (0.2, 1.1, 4.0)),
    ('figure8', dict(ax=0.08, ay=0.05, omega=1.5, ramp_duration=2.0), (0.3, 1.9)),
    ('figure8', dict(size=0.08, omega=2.0), (0.1, 0.9, 2.6)),
    ('square', dict(side=0.1, period=8.0), (0.5, 1.3, 2.7, 5.1)),
    ('wander', dict(path_seed=3, amplitude=0.06, bandwidth=0.5), (0.4, 1.3, 2.5, 17.9)),  # in and after the ramp
    ('wander', dict(path_seed=101, amplitude=0.1, bandwidth=2.0, ramp_duration=0.0), (0.3, 6.1)),
]


@pytest.mark.parametrize('kind,params,times', CASES)
def test_derivatives_match_central_differences(kind, params, times):
    traj = make_trajectory(kind, **params)
    h = 1e-5
    for t in times:
        now, up, down = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
        assert now.shape == (2, 5)
        fd = (up[:, :4] - down[:, :4]) / (2 * h)
        scale = np.max(np.abs(now[:, 1:])) + 1e-12
        assert np.max(np.abs(fd - now[:, 1:])) < 1e-6 * scale + 1e-9, (kind, t)


def test_circle_is_eqs_54_55():
    traj = make_trajectory('circle', radius=0.06, omega=6.0)
    for t in (0.0, 0.3, 1.7):
        s = traj.sample(t)
        assert s[0, 0] == pytest.approx(0.06 * math.sin(6 * t))
        assert s[1, 0] == pytest.approx(0.06 * math.cos(6 * t))
        assert s[0, 4] == pytest.approx(0.06 * 6**4 * math.sin(6 * t))


def test_circle_ramp_starts_at_rest_and_reaches_the_radius():
    traj = make_trajectory('circle', radius=0.06, omega=6.0, ramp_duration=2.0)
    assert traj.sample(0.0)[:, :4] == pytest.approx(np.zeros((2, 4)), abs=1e-15)
    assert np.hypot(*traj.sample(2.5)[:, 0]) == pytest.approx(0.06)


def test_fixed_step_and_transition():
    step = make_trajectory('fixed', x=0.1, y=-0.1)  # the paper's stabilisation target
    assert step.sample(0.0) == pytest.approx(np.array([[0.1, 0, 0, 0, 0], [-0.1, 0, 0, 0, 0]]))
    smooth = make_trajectory('fixed', x=0.1, y=-0.1, duration=1.0)
    assert smooth.sample(0.0)[:, 0] == pytest.approx([0.0, 0.0])
    assert smooth.sample(0.5)[:, 0] == pytest.approx([0.05, -0.05])  # s(1/2) = 1/2 by symmetry
    assert smooth.sample(1.0) == pytest.approx(step.sample(0.0))


def test_smoothstep7_is_the_rest_to_rest_polynomial():
    poly = np.polynomial.Polynomial([0, 0, 0, 0, 35, -84, 70, -20])
    for k in (1, 2, 3):  # velocity, acceleration and jerk vanish at both ends
        assert poly.deriv(k)(0.0) == 0.0 and poly.deriv(k)(1.0) == pytest.approx(0.0, abs=1e-9)
    for u in (0.1, 0.37, 0.8):
        assert smoothstep7(u) == pytest.approx([poly.deriv(k)(u) for k in range(5)], rel=1e-12, abs=1e-12)


def test_aliases_used_by_the_scenarios():
    a = make_trajectory('fixed', target=(0.1, -0.1), transition_s=0.0)
    b = make_trajectory('fixed', x=0.1, y=-0.1, duration=0.0)
    assert a.sample(0.3) == pytest.approx(b.sample(0.3))
    eight = make_trajectory('figure8', radius=0.05, omega=2.0)
    assert eight.sample(math.pi / 4)[:, 0] == pytest.approx([0.05 * math.sin(math.pi / 2), 0.05 * math.sin(math.pi)])
    with pytest.raises(ValueError):
        make_trajectory('fixed', target=(0.1, -0.1), x=0.1)
    with pytest.raises(ValueError):
        make_trajectory('fixed', target=0.1)
    with pytest.raises(ValueError):
        make_trajectory('figure8', radius=0.05, ax=0.05)


def test_square_visits_the_corners():
    sq = make_trajectory('square', side=0.1, period=8.0)
    corners = [sq.sample(t)[:, 0] for t in (0.0, 2.0, 4.0, 6.0, 8.0)]
    assert corners == [
        pytest.approx(c) for c in ([0.05, 0.05], [-0.05, 0.05], [-0.05, -0.05], [0.05, -0.05], [0.05, 0.05])
    ]


@pytest.mark.parametrize(
    'kind,params',
    [
        ('circle', dict(radius=0.2, omega=1.0)),  # beyond the 0.15 m half-width
        ('circle', dict(radius=0.06, omega=-6.0)),
        ('circle', dict(radius=float('nan'), omega=6.0)),
        ('circle', dict(radius=0.06, omega=6.0, cx=0.1)),
        ('fixed', dict(x=0.2, y=0.0)),
        ('fixed', dict(x=0.1, y=0.1, duration=-1.0)),
        ('figure8', dict(ax=0.08, ay=0.05, omega=float('inf'))),
        ('square', dict(side=0.0)),
        ('circle', dict(radius=0.06, omega=6.0, speed=3)),
        ('spiral', dict()),
    ],
)
def test_bad_parameters_raise_value_error(kind, params):
    with pytest.raises(ValueError):
        make_trajectory(kind, **params)


def test_non_finite_time_is_rejected():
    with pytest.raises(ValueError):
        make_trajectory('circle').sample(float('nan'))


# ----------------------------------------------------------------------------- the scenarios' paths
def test_figure8_size_is_the_x_half_extent_and_y_runs_at_twice_the_rate():
    w, size = 2.0, 0.08
    eight = scenario_trajectory(get_scenario('figure8'))
    # x = S sin wt peaks at wt = pi/2, y = (S/2) sin 2wt at wt = pi/4
    assert eight.sample(math.pi / (2 * w))[0, 0] == pytest.approx(size)
    assert eight.sample(math.pi / (4 * w))[1, 0] == pytest.approx(size / 2)
    # a sinusoid of rate r has x'' = -r^2 x; the accelerations by central differences of the
    # sampled velocities, so the rates come from the samples, not from the formula
    h = 1e-5
    for t in (0.3, 1.1, 2.0):
        now = eight.sample(t)
        acc = (eight.sample(t + h)[:, 1] - eight.sample(t - h)[:, 1]) / (2 * h)
        rate_x, rate_y = (math.sqrt(-acc[i] / now[i, 0]) for i in (0, 1))
        assert rate_x == pytest.approx(w, rel=1e-6)
        assert rate_y == pytest.approx(2 * w, rel=1e-6)


def test_the_square_scenario_rests_at_each_corner_and_crosses_each_side_in_a_quarter_period():
    sq = scenario_trajectory(get_scenario('square'))
    h, leg = 0.06, 2.0  # side 0.12 m, period 8 s
    for k, corner in enumerate(([h, h], [-h, h], [-h, -h], [h, -h], [h, h])):
        at = sq.sample(k * leg)
        assert at[:, 0] == pytest.approx(corner, abs=1e-12)
        assert np.abs(at[:, 1:4]).max() == pytest.approx(0.0, abs=1e-9)  # at rest: v, a, jerk zero
    # halfway along the first side (x from +h to -h): s'(1/2) = 140/8 - 420/16 + 420/32 - 140/64
    # = 2.1875, so x' = -2h s'(1/2) / leg
    mid = sq.sample(leg / 2)
    assert mid[:, 0] == pytest.approx([0.0, h], abs=1e-12)
    assert mid[0, 1] == pytest.approx(-2 * h * 2.1875 / leg)


@pytest.mark.parametrize(
    'name, overrides, named',
    [
        ('figure8', dict(size=0.2), 'size=0.2'),
        ('square', dict(side=0.32), 'side=0.32'),
        ('circle', dict(radius=0.16), 'radius=0.16'),
        ('stabilize', dict(target=(0.1, -0.2)), 'target=(0.1, -0.2)'),
    ],
)
def test_a_path_off_the_plate_names_its_parameter_and_the_bound(name, overrides, named):
    with pytest.raises(ValueError) as err:
        scenario_trajectory(get_scenario(name).with_overrides(**overrides))
    assert named in str(err.value) and 'beyond the plate half-width 0.15 m' in str(err.value)


def test_the_largest_figure8_and_square_still_fit():
    # x half-extent = size, half side = side / 2: both at the 0.15 m half-width
    for name, key, value in (('figure8', 'size', 0.15), ('square', 'side', 0.3)):
        scenario_trajectory(get_scenario(name).with_overrides(**{key: value}))


@pytest.mark.parametrize('name', sorted(SCENARIOS))
def test_every_option_of_a_scenario_shapes_its_path(name):
    """An option the trajectory ignored would be a command-line flag without effect."""
    scenario = get_scenario(name)
    assert set(scenario.options) <= set(TRAJECTORY_OPTIONS)
    base = scenario_trajectory(scenario)
    times = np.linspace(0.05, 3.0, 7)
    for key in scenario.options:
        value = scenario.trajectory_params[key]
        changed = tuple(0.5 * v for v in value) if key == 'target' else (0.5 * value if value else 1.0)
        scenario.check_options({key: changed})
        other = scenario_trajectory(scenario.with_overrides(**{key: changed}))
        assert any(not np.allclose(base.sample(t), other.sample(t)) for t in times), key


def _wander_extent(seed, amplitude=0.06, bandwidth=0.5, duration=60.0):
    traj = make_trajectory('wander', path_seed=seed, amplitude=amplitude, bandwidth=bandwidth)
    t = np.arange(0.0, duration, 0.01)
    return np.array([traj.sample(v)[:, 0] for v in t])


def test_wander_stays_within_its_amplitude_for_the_worst_of_51_seeds():
    peaks = np.array([np.max(np.abs(_wander_extent(seed, duration=40.0)), axis=0) for seed in range(51)])
    # the bound is the sum of the components' amplitudes: never beyond it, and not loose either
    # (measured: the worst of seeds 0..50, seed 12, reaches 0.0557 m of 0.06 over 40 s)
    assert peaks.max() <= 0.06
    assert peaks.max() > 0.045
    with pytest.raises(ValueError, match=r'wander trajectory with amplitude=0.2 .* beyond the plate half-width'):
        make_trajectory('wander', amplitude=0.2)


def test_wander_starts_at_rest_at_the_centre_and_a_seed_is_one_path():
    traj = make_trajectory('wander', path_seed=7)
    assert traj.sample(0.0) == pytest.approx(np.zeros((2, 5)), abs=1e-15)
    again = make_trajectory('wander', path_seed=7.0)  # a ROS double or argparse float: the same seed
    for t in (0.5, 3.0, 21.7):
        assert np.array_equal(traj.sample(t), again.sample(t))


def test_wander_seeds_of_the_tuning_and_the_test_set_are_distinct_paths():
    paths = {seed: _wander_extent(seed, duration=30.0) for seed in (0, 1, 2, 3, 4, 100, 101, 102, 103, 104)}
    seeds = list(paths)
    for i, a in enumerate(seeds):
        for b in seeds[i + 1 :]:
            # RMS distance between two paths over 30 s (measured: >= 0.021 m; a path's own RMS ~0.018 m)
            assert np.sqrt(np.mean((paths[a] - paths[b]) ** 2)) > 5e-3, (a, b)


def test_wander_bandwidth_bounds_its_frequencies():
    traj = make_trajectory('wander', path_seed=0, bandwidth=0.5)
    for comps in traj.components_xy:
        assert len(comps) == 6
        assert sum(a for a, _, _ in comps) == pytest.approx(0.06)
        assert all(0.0 < w <= 2 * math.pi * 0.5 for _, w, _ in comps)
    for bad, match in (
        (dict(path_seed=1.5), 'path_seed must be a whole number'),
        (dict(path_seed=-1), 'path_seed must be a whole number'),
        (dict(bandwidth=0.0), 'bandwidth must be > 0'),
    ):
        with pytest.raises(ValueError, match=match):
            make_trajectory('wander', **bad)


@pytest.mark.parametrize('kind,params,times', CASES)
def test_sample_many_is_sample_at_each_time(kind, params, times):
    traj = make_trajectory(kind, **params)
    t = np.concatenate((np.array(times), [-1.0, 0.0], np.linspace(-0.5, 12.0, 97)))
    many = traj.sample_many(t)
    assert many.shape == (t.size, 2, 5)
    # the same values (measured: equal to the last bit for every kind)
    assert np.max(np.abs(many - np.array([traj.sample(v) for v in t]))) <= 1e-12 * (np.max(np.abs(many)) + 1.0)
    with pytest.raises(ValueError, match='finite 1-d array'):
        traj.sample_many([0.0, math.nan])
