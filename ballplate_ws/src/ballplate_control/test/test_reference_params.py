"""The reference node's shape parameters: each trajectory kind built from them, the defaults a
scenario gives them (no DDS: the node module's pure helpers)."""

import math

import numpy as np
import pytest

pytest.importorskip('rclpy')  # the node module imports it
from ballplate_common.scenarios import SCENARIOS, TRAJECTORY_OPTIONS, get_scenario  # noqa: E402
from ballplate_control.reference_node import (  # noqa: E402
    KIND_PARAMS,
    SHAPE_PARAMS,
    TRAJECTORY_KINDS,
    default_values,
    trajectory_from_values,
)
from ballplate_control.trajectories import KINDS, scenario_trajectory  # noqa: E402


def test_every_kind_and_every_option_has_its_node_parameter():
    assert TRAJECTORY_KINDS == KINDS == tuple(KIND_PARAMS)
    node_names = {'target': ('target_x', 'target_y')}
    for key in TRAJECTORY_OPTIONS:
        assert set(node_names.get(key, (key,))) <= set(SHAPE_PARAMS), key
    # a scenario's options are the node's parameters of its kind: the scripts pass them as such
    for scenario in SCENARIOS.values():
        assert set(scenario.options) == set(KIND_PARAMS[scenario.trajectory]), scenario.name


def test_figure8_from_size_and_omega():
    values = dict(default_values(get_scenario('circle')), trajectory='figure8', size=0.1, omega=1.0, radius=0.12)
    ref = trajectory_from_values(values)
    # x = size sin wt, y = size/2 sin 2wt: at t = 1 s (radius is the circle's, not the eight's)
    assert ref.sample(1.0)[:, 0] == pytest.approx([0.1 * math.sin(1.0), 0.05 * math.sin(2.0)])


def test_square_from_side_and_period():
    values = dict(default_values(get_scenario('stabilize')), trajectory='square', side=0.1, period=4.0)
    ref = trajectory_from_values(values)
    # the (+,+) corner at t = 0, the (-,+) one a quarter period later
    assert ref.sample(0.0)[:, 0] == pytest.approx([0.05, 0.05])
    assert ref.sample(1.0)[:, 0] == pytest.approx([-0.05, 0.05])


def test_defaults_are_the_scenarios_and_the_others_from_the_scenario_that_has_them():
    eight = default_values(get_scenario('figure8'))
    assert (eight['trajectory'], eight['size'], eight['omega']) == ('figure8', 0.08, 2.0)
    # not figure8's: circle's radius, square's side and period, the centre as the target
    assert (eight['radius'], eight['side'], eight['period']) == (0.06, 0.12, 8.0)
    assert (eight['target_x'], eight['target_y'], eight['transition_s']) == (0.0, 0.0, 0.0)
    # as before this change: a circle's node has radius 0.06, omega 6, target (0, 0)
    circle = default_values(get_scenario('circle'))
    assert (circle['radius'], circle['omega'], circle['target_x'], circle['target_y']) == (0.06, 6.0, 0.0, 0.0)
    stab = default_values(get_scenario('stabilize'))
    assert (stab['trajectory'], stab['target_x'], stab['target_y']) == ('fixed', 0.1, -0.1)
    # every scenario's defaults build its path
    for scenario in SCENARIOS.values():
        values = default_values(scenario)
        assert trajectory_from_values(values).sample(0.7) == pytest.approx(scenario_trajectory(scenario).sample(0.7)), (
            scenario.name
        )


def test_bad_values_raise_value_error_naming_them():
    values = default_values(get_scenario('square'))
    with pytest.raises(ValueError, match='period must be > 0'):
        trajectory_from_values(dict(values, period=0.0))
    with pytest.raises(ValueError, match='unknown trajectory'):
        trajectory_from_values(dict(values, trajectory='spiral'))


def test_wander_from_its_seed_amplitude_and_bandwidth():
    values = dict(default_values(get_scenario('circle')), trajectory='wander', path_seed=101.0, amplitude=0.05)
    ref = trajectory_from_values(values)
    # a ROS double 101.0 is seed 101; the bandwidth is the wander scenario's default (0.5 Hz)
    assert (ref.path_seed, ref.amplitude, ref.bandwidth) == (101, 0.05, 0.5)
    same = scenario_trajectory(get_scenario('wander').with_overrides(path_seed=101, amplitude=0.05))
    assert np.array_equal(ref.sample(7.3), same.sample(7.3))


def test_one_update_switches_kind_and_options_together():
    """A client's list (trajectory=circle, radius, omega, blend_s) is one update: one set of
    values, the new path with every option of the list, and its blend time; names of no shape
    (rate) left alone."""
    from ballplate_control.reference import apply_update

    values = default_values(get_scenario('stabilize'))
    update = [('trajectory', 'circle'), ('radius', 0.05), ('omega', 2.0), ('blend_s', 2.5), ('rate', 7.0)]
    new, blend_s = apply_update(values, 1.0, update, SHAPE_PARAMS)
    assert blend_s == 2.5 and 'rate' not in new
    assert values['trajectory'] == 'fixed'  # the old values untouched
    assert dict(new, trajectory=values['trajectory'], radius=values['radius'], omega=values['omega']) == values
    ref = trajectory_from_values(new)
    # x = R sin wt, y = R cos wt with R = 0.05, w = 2 (eqs. 54-55) at t = 0.4 s
    assert ref.sample(0.4)[:, 0] == pytest.approx([0.05 * math.sin(0.8), 0.05 * math.cos(0.8)])
