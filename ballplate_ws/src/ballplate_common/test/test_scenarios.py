"""The scenarios' declared trajectory options: what a command line or a sweep may set."""

import pytest

from ballplate_common.scenarios import SCENARIOS, TRAJECTORY_OPTIONS, get_scenario

NO = '<scenario> has no trajectory parameter'


def test_the_new_scenarios_and_their_options():
    assert list(SCENARIOS) == ['stabilize', 'circle', 'circle-slow', 'figure8', 'square', 'wander', 'excite']
    assert get_scenario('figure8').options == ('size', 'omega')
    assert get_scenario('square').options == ('side', 'period')
    # a generic path: no radial metrics
    assert {get_scenario(n).metric_kind for n in ('figure8', 'square')} == {'trajectory'}
    for scenario in SCENARIOS.values():
        assert set(scenario.options) <= set(scenario.trajectory_params), scenario.name
        assert 0 < scenario.steady_state_from_s < scenario.duration_s


def test_the_square_window_holds_whole_rounds():
    sq = get_scenario('square')
    window = sq.duration_s - sq.steady_state_from_s
    assert window / sq.trajectory_params['period'] == 2.0


@pytest.mark.parametrize(
    'name, values, message',
    [
        (
            'figure8',
            {'radius': 0.05},
            'scenario figure8 has no trajectory parameter --radius; its parameters: --size, --omega',
        ),
        (
            'circle',
            {'period': 3.0},
            'scenario circle has no trajectory parameter --period; its parameters: --radius, --omega',
        ),
        (
            'square',
            {'speed': 3.0},
            'scenario square has no trajectory parameter speed; its parameters: --side, --period',
        ),
        ('circle', {'omega': 51.0}, '--omega 51 is outside [0, 50]'),
        ('square', {'period': -1.0}, '--period -1 is outside [0, 600]'),
        ('square', {'period': float('nan')}, '--period must be a finite number, got nan'),
        ('figure8', {'omega': True}, '--omega must be a finite number, got True'),
        ('stabilize', {'target': (0.1,)}, '--target takes 2 numbers, got (0.1,)'),
    ],
)
def test_check_options_names_the_offender(name, values, message):
    with pytest.raises(ValueError) as err:
        get_scenario(name).check_options(values)
    assert str(err.value) == message.replace(NO, f'scenario {name} has no trajectory parameter')


def test_extents_are_left_to_the_trajectorys_plate_check():
    # size 0.2 leaves the plate: make_trajectory says so, naming the bound (test_trajectories)
    get_scenario('figure8').check_options({'size': 0.2, 'omega': 2})
    assert {k for k, o in TRAJECTORY_OPTIONS.items() if o.extent} == {'target', 'radius', 'size', 'side', 'amplitude'}


def test_with_overrides_still_takes_any_trajectory_parameter():
    # the runner's and the sweep's path: check_options first, with_overrides does not police
    sc = get_scenario('circle').with_overrides(radius=0.04, duration_s=10.0)
    assert sc.trajectory_params == {'radius': 0.04, 'omega': 6.0}
    assert (sc.duration_s, sc.steady_state_from_s) == (10.0, 5.0)
