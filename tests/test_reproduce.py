"""bench/reproduce.py on the sweep engine.

Its --quick study on a local cluster of 2 workers prints the paper table that the headless runner
gives when called here run by run, and rows that docs/reproduction.md quotes; its task (run_task,
which keeps the gains a sweep result row lacks) gives sweep.run_row's metrics for the same row.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ballplate_bringup.experiment import run
from ballplate_bringup.sweep import run_row
from ballplate_bringup.sweep_spec import expand, load_spec, parse_spec
from ballplate_common.params import PlantParams
from ballplate_common.scenarios import get_scenario
from ballplate_control.config import AxisConfig

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / 'bench' / 'reproduce.py'
DOC = REPO / 'docs' / 'reproduction.md'
BEST_YAML = REPO / 'ballplate_ws/src/ballplate_control/ballplate_control/config/controller_best.yaml'


def load_reproduce():
    spec = importlib.util.spec_from_file_location('reproduce', SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def tables(text: str) -> dict[str, list[list[str]]]:
    """The markdown tables of the output by the heading above them (several: in order, joined)."""
    out: dict[str, list[list[str]]] = {}
    heading = ''
    for line in text.splitlines():
        if line.startswith('#'):
            heading = line.lstrip('# ')
        elif line.startswith('| ') and not line.startswith('|---'):
            out.setdefault(heading, []).append([c.strip() for c in line.strip('|').split('|')])
    return out


def mm(value: float) -> str:
    return f'{1e3 * value:.2f}'  # the tables' format: mm to two decimals


@pytest.mark.slow
def test_quick_study_on_two_workers_gives_the_serial_runs_and_the_doc_rows():
    done = subprocess.run(
        [sys.executable, str(SCRIPT), '--quick', '--section', 'paper', 'sensitivity', '--workers', '2', '--quiet'],
        cwd=REPO,
        env=dict(os.environ),
        capture_output=True,
        text=True,
        timeout=600,
        stdin=subprocess.DEVNULL,
    )
    assert done.returncode == 0, done.stderr
    assert re.search(r'named, on local cluster on 127\.0\.0\.1, 2 workers', done.stdout), done.stdout
    found = tables(done.stdout)
    paper = found['Paper vs this project (seed 0)']
    ideal = {row[0]: row[1:] for row in paper[1:4]}

    # the same runs, one after another in this process, straight from the runner
    best = AxisConfig.from_yaml(BEST_YAML)
    for name, controller, config in (
        ('AFL', 'afl', None),
        ('AFLNN (defaults)', 'aflnn', None),
        ('AFLNN (controller_best.yaml)', 'aflnn', best),
    ):
        s = run(get_scenario('stabilize'), controller, config=config).metrics
        c = run(get_scenario('circle'), controller, config=config).metrics
        expected = [mm(s['steady_state_error_m']), mm(s['overshoot_m']), mm(c['rms_radial_m']), mm(c['rms_tracking_m'])]
        assert ideal[name] == expected, name

    # every row printed (paper tables, quick sensitivity rows) is a row of the doc's full output
    doc_lines = set(DOC.read_text().splitlines())
    printed = [line for line in done.stdout.splitlines() if line.startswith('| ') and not line.startswith('|---')]
    assert len(printed) == (1 + 3) + (1 + 3) + (1 + 5)  # header + 3 controllers, twice; header + 5 variants
    missing = [line for line in printed if line not in doc_lines]
    assert not missing, f'rows not in {DOC.name}: {missing}'


def test_run_task_gives_run_row_metrics_and_applies_the_motor_chain_switch():
    reproduce = load_reproduce()
    doc = reproduce.spec(
        ['stabilize'],
        ['aflnn'],
        'hardware',
        sets={'nn.eta': 3.0},
        plant_set={'rolling_resistance': 0.0},
        duration=2.0,
    )
    (row,) = expand(parse_spec(doc))
    mine, theirs = reproduce.run_task(row), run_row(row)
    assert theirs['status'] == 'ok' and mine['status'] == 'ok'
    for key in ('rms_tracking_m', 'steady_state_error_m', 'max_error_m', 'overshoot_m', 'n_samples'):
        assert mine[key] == theirs[key], key
    assert (theirs['final_x_m'], theirs['final_y_m']) == tuple(mine['final_position_m'])
    assert mine['nn_on'] in (True, False)
    # the gains per axis: each axis's own mean over the last second of the runner's series
    res = run(
        get_scenario('stabilize').with_overrides(duration_s=2.0),
        'aflnn',
        'hardware',
        plant=PlantParams.named('hardware').replace(rolling_resistance=0.0),
        config=AxisConfig().replace(**{'nn.eta': 3.0}),
    )
    last = res.series['t'] >= 1.0
    for axis in (0, 1):
        expected = [float(np.mean(res.series['gains'][last, axis, k])) for k in range(3)]
        assert mine['gains'][axis] == pytest.approx(expected, rel=1e-12)

    # run_task's own key: the runner on the hardware plant without its motor chain
    row[reproduce.MOTOR_CHAIN] = False
    plant = PlantParams.named('hardware').replace(rolling_resistance=0.0, motor_chain=False)
    sc = get_scenario('stabilize').with_overrides(duration_s=2.0)
    direct = run(sc, 'aflnn', 'hardware', plant=plant, config=AxisConfig().replace(**{'nn.eta': 3.0})).metrics
    switched = reproduce.run_task(row)
    assert switched['final_position_m'] == direct['final_position_m']
    assert switched['final_position_m'] != mine['final_position_m']  # the switch changed the run


def test_a_run_several_sections_name_runs_once():
    reproduce = load_reproduce()
    study = reproduce.Study()
    plain = study.runs(reproduce.spec(['circle'], ['aflnn']))
    default_eta = study.runs(reproduce.spec(['circle'], ['aflnn'], sets={'nn.eta': AxisConfig().nn.eta}))
    other_eta = study.runs(reproduce.spec(['circle'], ['aflnn'], sets={'nn.eta': 3.0}))
    afl_with_nn_key = study.runs(reproduce.spec(['circle'], ['afl'], sets={'nn.eta': 3.0}))  # AFL has no NN
    afl = study.runs(reproduce.spec(['circle'], ['afl']))
    assert plain.keys == default_eta.keys and afl.keys == afl_with_nn_key.keys
    assert other_eta.keys != plain.keys
    assert (study.requested, len(study.tasks)) == (5, 3)


def test_the_paper_spec_files_name_the_paper_sections_runs():
    reproduce = load_reproduce()
    study = reproduce.Study()
    reproduce.section_paper(False, study)
    files = sorted((REPO / 'studies').glob('reproduce_paper_*.yaml'))
    assert [f.name for f in files] == ['reproduce_paper_hardware.yaml', 'reproduce_paper_ideal.yaml']
    keys = [reproduce.run_key(row) for f in files for row in expand(load_spec(str(f)))]
    assert len(keys) == len(set(keys)) == 12  # 2 profiles x 2 scenarios x (AFL + 2 AFLNN variants)
    assert set(keys) == set(study.tasks)


def test_run_task_gives_each_axis_its_configuration():
    reproduce = load_reproduce()
    doc = reproduce.spec(['stabilize'], ['aflnn'], sets={'nn.eta': 0.0}, set_x={'pretrain.gains': [0.0, 1.0, 0.5]})
    (row,) = expand(parse_spec({**doc, 'duration': 2.0}))
    got = reproduce.run_task(row)
    # pre-training fits each axis to its start gains within 1e-3; eta 0 keeps them there
    assert np.abs(np.subtract(got['gains'][0], [0.0, 1.0, 0.5])).max() < 2e-3
    assert np.abs(np.subtract(got['gains'][1], [1.0, 1.0, 0.1])).max() < 2e-3
    assert reproduce.gains_cell(got['gains']).startswith('x (') and '; y (' in reproduce.gains_cell(got['gains'])


def test_run_task_passes_the_bounds_hold_reading():
    reproduce = load_reproduce()
    (row,) = expand(parse_spec({**reproduce.spec(['circle'], ['bound']), 'duration': 2.0}))
    mean = reproduce.run_task(row)
    sampled = reproduce.run_task({**row, reproduce.FEEDFORWARD_HOLD: 'sample'})
    scenario = get_scenario('circle').with_overrides(duration_s=2.0)
    assert mean['rms_tracking_m'] == run(scenario, 'bound').metrics['rms_tracking_m']
    assert sampled['rms_tracking_m'] == run(scenario, 'bound', feedforward_hold='sample').metrics['rms_tracking_m']
    assert sampled['rms_tracking_m'] != mean['rms_tracking_m']
