"""Mode adaptive in the node graph (issue 14): in lockstep, scripts/sim.sh --controller adaptive
equals the headless runner bit for bit, its fits included, on a plant the design model gets wrong."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess

import numpy as np
import pytest


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_graph = _load('_test_graph_helpers', __file__.rsplit('/', 1)[0] + '/test_graph.py')
SIM_SH, graph_env, read_bag, first_commands = _graph.SIM_SH, _graph.graph_env, _graph.read_bag, _graph.first_commands

#: the simulator's plant: a ball 20 % heavier than the controllers' design model (its inertia too,
#: a solid ball stays solid), as scaled_plant({'m_b': 1.2}) draws it
M_B, I_B = 0.067 * 1.2, 4.077e-6 * 1.2


@pytest.mark.integration
def test_the_adaptive_graph_equals_the_headless_runner_bit_for_bit(tmp_path):
    from ballplate_bringup.experiment import run
    from ballplate_bringup.sweep import scaled_plant
    from ballplate_common.params import PlantParams
    from ballplate_common.scenarios import get_scenario

    params = tmp_path / 'heavier_ball.yaml'
    params.write_text(f'sim:\n  ros__parameters:\n    plant.m_b: {M_B!r}\n    plant.I_b: {I_B!r}\n')
    proc = subprocess.run(
        [
            str(SIM_SH),
            '--scenario',
            'circle',
            '--controller',
            'adaptive',
            '--duration',
            '4',
            '--seed',
            '0',
            '--params',
            str(params),
            '--out',
            str(tmp_path),
        ],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    plant = scaled_plant(PlantParams.paper(), {}, {'m_b': 1.2})
    assert (plant.m_b, plant.I_b) == (M_B, I_B)
    headless = run(get_scenario('circle').with_overrides(duration_s=4.0), 'adaptive', plant=plant)
    bag = read_bag(tmp_path / 'run.mcap')
    for i, joint in enumerate(('plate_x', 'plate_y')):
        first = first_commands(bag, joint)
        graph_tau = np.array([first[10 * k] for k in range(headless.series['tau'].shape[0])])
        assert np.array_equal(graph_tau, headless.series['tau'][:, i]), np.abs(
            graph_tau - headless.series['tau'][:, i]
        ).max()
    # both controllers fitted the heavier ball at t = 1 s and swapped the table, as the runner did
    first_fit = headless.metrics['adaptive']['fits'][0]
    assert first_fit['outcome'] == 'swapped' and first_fit['factors']['m_b'] == pytest.approx(1.2, rel=1e-6)
    for axis in ('x', 'y'):
        log = (tmp_path / 'logs' / f'controller_{axis}.log').read_text()
        assert re.search(r'adaptive: fit at t=1\.00s swapped .*m_b 1\.2\b', log), log
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    # the analysis of the bag and the runner's agree (the window 2-4 s still holds the swap's transient:
    # 0.12 mm, AFL ~12 mm on this plant)
    assert metrics['rms_tracking_m'] == pytest.approx(headless.metrics['rms_tracking_m'], rel=1e-9)


@pytest.mark.integration
@pytest.mark.parametrize('option', ['--realtime'])
def test_adaptive_is_refused_where_it_is_not_built(option, tmp_path):
    proc = subprocess.run(
        [str(SIM_SH), '--controller', 'adaptive', option, '--duration', '1', '--out', str(tmp_path), '--dry-run'],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and 'lockstep only' in proc.stderr, proc.stdout + proc.stderr
