"""The sweep spec: its grid counted by hand, its draws, and every kind of bad spec named before
anything runs (ballplate_bringup.sweep_spec). No Dask here."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from ballplate_bringup import sweep
from ballplate_bringup.sweep_spec import SpecError, applies, expand, parse_spec, row_configs
from ballplate_common.params import PlantParams

#: the spec of issue 13, as written
ISSUE_SPEC = """
scenarios:
  - {name: circle, radius: [0.04, 0.06], omega: 6.0}
  - {name: stabilize}
controllers: [afl, aflnn]
profiles: [ideal]
seeds: [0, 1]
set: {nn.eta: [0.1, 0.3]}      # applies to the controllers that have the key
plant: {draws: 4, seed: 7, factors: {m_b: {normal: [1.0, 0.1]}, I_px: {uniform: [0.8, 1.2]}}}
"""


def spec_of(text: str = ISSUE_SPEC, **changes):
    doc = yaml.safe_load(text)
    doc.update(changes)
    doc = {k: v for k, v in doc.items() if v is not None}
    return parse_spec(doc)


def test_the_issue_spec_expands_to_the_grid_counted_by_hand():
    rows = expand(spec_of())
    # 3 scenario cases (two circles, one stabilise) x (afl: 1 + aflnn: 2 eta values) x 2 seeds x 4 draws
    assert len(rows) == 3 * (1 + 2) * 2 * 4 == 72
    afl = [r for r in rows if r['controller'] == 'afl']
    assert len(afl) == 24 and all(r['set.nn.eta'] is None for r in afl)  # AFL has no nn section
    assert {r['set.nn.eta'] for r in rows if r['controller'] == 'aflnn'} == {0.1, 0.3}
    assert {r['scenario.radius'] for r in rows if r['scenario'] == 'circle'} == {0.04, 0.06}
    assert [r['row'] for r in rows] == list(range(72))
    assert len({r['run_id'] for r in rows}) == 72


def test_plant_draws_are_seeded_and_paired_across_the_other_axes():
    rows = expand(spec_of())
    rng = np.random.default_rng(7)  # the spec's plant.seed; factors drawn in the spec's order per draw
    expected = [(float(rng.normal(1.0, 0.1)), float(rng.uniform(0.8, 1.2))) for _ in range(4)]
    for row in rows:
        assert (row['factor.m_b'], row['factor.I_px']) == expected[row['plant_draw']]
    again = expand(spec_of())
    assert [r['run_id'] for r in again] == [r['run_id'] for r in rows]
    other_seed = expand(spec_of(plant={'draws': 4, 'seed': 8, 'factors': {'m_b': {'normal': [1.0, 0.1]}}}))
    assert other_seed[0]['factor.m_b'] != rows[0]['factor.m_b']


def test_bounds_resample_a_normal_draw():
    spec = spec_of(plant={'draws': 200, 'seed': 1, 'factors': {'r': {'normal': [1.0, 0.5], 'bounds': [0.9, 1.1]}}})
    values = [d['r'] for d in spec.draws_table()]
    assert min(values) >= 0.9 and max(values) <= 1.1 and len(set(values)) == 200


def test_a_set_key_applies_only_where_the_law_reads_it():
    assert applies('nn.eta', 'aflnn') and not applies('nn.eta', 'afl')
    assert applies('afl.poles', 'afl') and applies('limits.tau_max', 'afl')


def test_scaled_plant_multiplies_and_keeps_a_solid_ball():
    base = PlantParams.paper()
    plant = sweep.scaled_plant(base, {'measurement_delay': 0.01}, {'m_b': 1.2, 'r': 0.9})
    assert plant.m_b == pytest.approx(base.m_b * 1.2) and plant.r == pytest.approx(base.r * 0.9)
    assert plant.measurement_delay == 0.01
    # I_b / (m r^2) unchanged: I_b scales by 1.2 * 0.81
    assert plant.I_b == pytest.approx(base.I_b * 1.2 * 0.81)
    assert sweep.scaled_plant(base, {}, {'I_px': 0.8}).I_b == base.I_b


@pytest.mark.parametrize(
    'changes, named',
    [
        ({'scenarioz': []}, 'scenarioz: unknown key (did you mean scenarios?)'),
        ({'scenarios': [{'name': 'circel'}]}, "scenarios[0].name: unknown scenario 'circel' (did you mean circle?)"),
        ({'scenarios': [{'name': 'circle', 'radius': []}]}, 'scenarios[0].radius: an empty list'),
        ({'scenarios': [{'name': 'circle', 'radius': 0.2}]}, 'scenarios[0]'),  # off the plate
        (
            {'scenarios': [{'name': 'circle', 'radiuss': 0.05}]},
            "scenario circle has no parameter 'radiuss' (did you mean radius?)",
        ),
        (
            {'scenarios': [{'name': 'circle', 'size': 0.05}]},
            "scenarios[0].size: scenario circle has no parameter 'size'",
        ),
        ({'scenarios': [{'name': 'circle', 'omega': 60.0}]}, '--omega 60 is outside'),
        ({'scenarios': [{'name': 'square', 'side': 0.4}]}, 'beyond the plate half-width 0.15 m'),
        ({'controllers': ['afl', 'pid']}, "controllers: unknown 'pid'"),
        ({'controllers': []}, 'controllers: an empty list'),
        ({'profiles': ['real']}, "profiles: unknown 'real'"),
        ({'seeds': [0, -1]}, 'seeds: a seed must be >= 0'),
        ({'set': {'nn.etaa': [0.1]}}, 'set.nn.etaa: unknown controller parameter (did you mean nn.eta?)'),
        ({'set': {'nn.eta': []}}, 'set.nn.eta: an empty list'),
        ({'plant_set': {'mb': [1.0]}}, 'plant_set.mb: not a numeric plant parameter (did you mean m_b?)'),
        (
            {'plant': {'draws': 4, 'factors': {'m_b': {'normal': [1.0, -0.1]}}}},
            'plant.factors.m_b.normal: negative spread',
        ),
        (
            {'plant': {'draws': 4, 'factors': {'m_b': {'uniform': [1.2, 0.8]}}}},
            'plant.factors.m_b.uniform: negative spread',
        ),
        ({'plant': {'draws': 4, 'factors': {'m_b': {'gauss': [1.0, 0.1]}}}}, 'plant.factors.m_b: one distribution'),
        ({'plant': {'draws': 0, 'factors': {'m_b': {'normal': [1.0, 0.1]}}}}, 'plant.draws: must be >= 1'),
        ({'plant': {'draws': 2, 'factors': {'motor_chain': {'normal': [1.0, 0.1]}}}}, 'plant.factors.motor_chain'),
        ({'control_period': [0.0105]}, 'control_period: 0.0105 s is not a whole number'),
        ({'metrics': ['rms_trackin_m']}, "metrics: unknown 'rms_trackin_m'"),
        ({'seeds': [0, 1, 0]}, 'seeds: 0 given twice'),
        ({'set': {'nn.eta': [0.1, 0.1]}}, 'set.nn.eta: 0.1 given twice'),
    ],
)
def test_a_bad_spec_is_rejected_naming_the_key(changes, named):
    with pytest.raises(SpecError) as caught:
        spec_of(**changes)
    assert named in str(caught.value), str(caught.value)


def test_the_new_scenarios_take_their_own_parameters():
    rows = expand(
        spec_of(
            scenarios=[
                {'name': 'figure8', 'size': [0.05, 0.06], 'omega': 2.0},
                {'name': 'square', 'side': 0.1, 'period': 8.0},
            ],
            plant=None,
            set=None,
        )
    )
    assert len(rows) == 3 * 2 * 2  # (2 eights + 1 square) x 2 controllers x 2 seeds
    assert {(r['scenario'], r['scenario.size'], r['scenario.side']) for r in rows} == {
        ('figure8', 0.05, None),
        ('figure8', 0.06, None),
        ('square', None, 0.1),
    }


def test_a_scenario_without_a_list_is_one_case_and_targets_are_pairs():
    spec = spec_of(scenarios=[{'name': 'stabilize', 'target': [[0.05, 0.0], [0.0, -0.05]]}], plant=None)
    rows = expand(spec)
    assert sorted({tuple(r['scenario.target']) for r in rows}) == [(0.0, -0.05), (0.05, 0.0)]
    with pytest.raises(SpecError, match='not a pair'):
        spec_of(scenarios=[{'name': 'stabilize', 'target': [0.05, 0.0, 0.1]}])
    assert math.isclose(spec.control_periods[0], 0.01)
    one = expand(spec_of(scenarios=[{'name': 'stabilize', 'target': [0.05, 0.0]}], plant=None))
    assert {tuple(r['scenario.target']) for r in one} == {(0.05, 0.0)}


def test_the_summary_counts_and_compares_with_afl():
    from ballplate_bringup.sweep_report import summarise

    spec = spec_of(plant=None, set=None, seeds=[0, 1, 2])
    rows = []
    for row in expand(spec):
        # hand-made results: AFL 10 mm on circles (1e-9 m on stabilise), AFLNN half of that, one AFLNN run lost
        afl = 0.010 if row['scenario'] == 'circle' else 1e-9
        value = afl if row['controller'] == 'afl' else afl / 2
        lost = row['controller'] == 'aflnn' and row['seed'] == 2 and row['scenario.radius'] == 0.06
        rows.append(
            {
                **row,
                'status': 'diverged' if lost else 'ok',
                'rms_tracking_m': None if lost else value + (row['seed'] * 1e-4 if afl > 1e-6 else 0.0),
            }
        )
    entries = {(e['case'], e['variant']): e for e in summarise(spec, rows)}
    afl = entries[('circle omega=6 radius=0.06', 'afl')]['rms_tracking_m']
    assert (
        afl['median'] == pytest.approx(0.0101) and afl['worst'] == pytest.approx(0.0102) and afl['ratio_to_afl'] == 1.0
    )
    nn = entries[('circle omega=6 radius=0.06', 'aflnn')]
    assert nn['not_ok'] == 1 and nn['rms_tracking_m']['worst'] == math.inf  # a lost ball is the worst
    assert nn['rms_tracking_m']['median'] == pytest.approx(0.00505)  # seeds 0 and 1
    assert nn['rms_tracking_m']['ratio_to_afl'] == pytest.approx(0.00505 / 0.0101)
    # AFL at ~1e-9 m: no ratio (noise over noise)
    assert entries[('stabilize', 'aflnn')]['rms_tracking_m']['ratio_to_afl'] is None


def test_set_x_and_set_y_are_grid_axes_over_set():
    rows = expand(
        spec_of(
            scenarios=[{'name': 'circle'}],
            controllers=['afl', 'aflnn'],
            seeds=[0],
            plant=None,
            set={'nn.eta': [0.0]},
            set_x={'pretrain.gains': [[0, 1, 0.5], [0, 1, 0.8]]},
            set_y={'nn.eta': [0.1, 0.3], 'afl.poles': [[-8, -8, -8, -8]]},
        )
    )
    # afl: only afl.poles applies (1 row); aflnn: 2 x-gains x 2 y-etas x 1 y-poles = 4 rows
    assert len(rows) == 1 + 4
    afl, nn = rows[0], rows[1:]
    assert afl['set_x.pretrain.gains'] is None and afl['set_y.nn.eta'] is None
    assert afl['set_y.afl.poles'] == [-8, -8, -8, -8]
    assert {(tuple(r['set_x.pretrain.gains']), r['set_y.nn.eta']) for r in nn} == {
        (g, e) for g in ((0, 1, 0.5), (0, 1, 0.8)) for e in (0.1, 0.3)
    }
    configs = row_configs(nn[0])
    assert configs['x'].pretrain.gains == (0.0, 1.0, 0.5) and configs['x'].nn.eta == 0.0  # set under set_x
    assert configs['y'].pretrain.gains == (1.0, 1.0, 0.1) and configs['y'].nn.eta == 0.1  # set_y over set
    assert configs['y'].afl.poles == (-8.0,) * 4 and configs['x'].afl.poles == (-7.0,) * 4
    # the summary names a per-axis value with its axis, and keeps it out of the case
    from ballplate_bringup.sweep_report import case_of, variant_of

    assert variant_of(nn[0]) == 'aflnn nn.eta=0 x:pretrain.gains=[0, 1, 0.5] y:nn.eta=0.1 y:afl.poles=[-8, -8, -8, -8]'
    assert case_of(nn[0]) == case_of(afl)
    # a spec without them has no such columns (the results of earlier studies keep their columns)
    assert not any(k.startswith(('set_x.', 'set_y.')) for k in expand(spec_of())[0])


@pytest.mark.parametrize(
    'changes, named',
    [
        ({'set_x': {'nn.etaa': [0.1]}}, 'set_x.nn.etaa: unknown controller parameter (did you mean nn.eta?)'),
        ({'set_y': {'jacobian.delta_tau': ['afl']}}, 'set_y.jacobian.delta_tau'),
        ({'set_z': {'nn.eta': [0.1]}}, 'set_z: unknown key'),
    ],
)
def test_a_bad_per_axis_set_is_rejected_naming_it(changes, named):
    with pytest.raises(SpecError) as caught:
        spec_of(**changes)
    assert named in str(caught.value), str(caught.value)


def test_run_row_gives_each_axis_its_configuration():
    (row,) = expand(
        spec_of(
            scenarios=[{'name': 'circle'}],
            controllers=['aflnn'],
            seeds=[0],
            plant=None,
            set=None,
            duration=2.0,
            set_y={'nn.eta': [3.0]},
        )
    )
    from ballplate_bringup.experiment import run
    from ballplate_common.scenarios import get_scenario
    from ballplate_control.config import AxisConfig

    direct = run(
        get_scenario('circle').with_overrides(duration_s=2.0),
        'aflnn',
        config_y=AxisConfig().replace(**{'nn.eta': 3.0}),
    ).metrics
    default = run(get_scenario('circle').with_overrides(duration_s=2.0), 'aflnn').metrics
    assert direct['rms_tracking_m'] != default['rms_tracking_m']  # y's eta changes the run
    got = sweep.run_row(row)
    assert got['status'] == 'ok' and got['rms_tracking_m'] == direct['rms_tracking_m']
    assert got['max_error_m'] == direct['max_error_m']
