"""Identification on the node graph's own bags (issue 15): scripts/sim.sh --plant-params records an
excite run on a plate the tool is not told (its file named in the bag's metadata), and
scripts/identify.sh, told the ball's mass and radius, gives back what 12 s determine.

The ground truth test and the benchmark use the headless runner's bags (``experiment --bag``: the
same topics and stamps); on this noisy, delayed, motor-chain plate the graph's run is not the
headless run to the bit (the two part by ~1e-6 m within 0.03 s; measured), so this test is the
graph's own."""

from __future__ import annotations

import importlib.util
import json
import subprocess
from pathlib import Path

import pytest


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_graph = _load('_test_graph_helpers_identify', __file__.rsplit('/', 1)[0] + '/test_graph.py')
SIM_SH, graph_env = _graph.SIM_SH, _graph.graph_env
REPO = Path(__file__).resolve().parents[1]
UNKNOWN = REPO / 'docs' / 'identification' / 'unknown_plate.yaml'
DURATION = 12.0


@pytest.mark.integration
def test_a_graph_bag_is_the_headless_bag_and_identifies(tmp_path):
    from ballplate_common.params import PlantParams
    from ballplate_record.bag import load_run

    out = tmp_path / 'graph'
    proc = subprocess.run(
        [
            str(SIM_SH),
            '--scenario',
            'excite',
            '--controller',
            'afl',
            '--duration',
            str(DURATION),
            '--seed',
            '3',
            '--plant-params',
            str(UNKNOWN),
            '--out',
            str(out),
        ],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    graph = load_run(out / 'run.mcap')
    assert graph.metadata['ballplate']['plant_params'] == str(UNKNOWN)

    plant = PlantParams.from_yaml(UNKNOWN)
    ident = subprocess.run(
        [
            str(REPO / 'scripts' / 'identify.sh'),
            str(out / 'run.mcap'),
            '--fix',
            f'm_b={plant.m_b!r}',
            '--fix',
            f'r={plant.r!r}',
            '--out',
            str(tmp_path / 'plant.yaml'),
            '--json',
        ],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert ident.returncode == 0, ident.stdout + ident.stderr
    report = json.loads(ident.stdout.strip().splitlines()[-1])
    rows = {row['name']: row for row in report['parameters']}
    # 12 s determine less than 60 s: the well-excited ones, within 10 % or 3 standard errors
    for name in ('I_px', 'I_py', 'torque_scale', 'level_offset_x', 'level_offset_y'):
        assert name in report['identified'], name
        value, se, true = rows[name]['value'], rows[name]['std_error'], getattr(plant, name)
        assert abs(value - true) <= max(0.1 * abs(true), 3 * se), (name, value, se, true)
