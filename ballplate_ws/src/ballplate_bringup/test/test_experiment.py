"""The headless runner: the paper's stabilisation figure, determinism, JSON contract, errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

from ballplate_bringup.experiment import main, run
from ballplate_common.scenarios import get_scenario

REQUIRED_KEYS = {
    'scenario',
    'controller',
    'profile',
    'rms_radial_m',
    'rms_tracking_m',
    'steady_state_error_m',
    'final_position_m',
    'steady_state_from_s',
    'diverged',
}


def test_stabilize_reaches_the_papers_accuracy():
    # Sect. 5.1: both controllers hold (0.1, -0.1) with 0.001 m error in simulation
    for controller in ('afl', 'aflnn'):
        m = run(get_scenario('stabilize').with_overrides(duration_s=6.0), controller).metrics
        assert m['steady_state_error_m'] < 1e-3, (controller, m)
        assert np.allclose(m['final_position_m'], [0.1, -0.1], atol=1e-3)
        assert m['diverged'] is False


def test_runs_are_deterministic_for_a_seed():
    scenario = get_scenario('circle').with_overrides(duration_s=3.0)
    a, b = run(scenario, 'aflnn', seed=4), run(scenario, 'aflnn', seed=4)
    assert a.metrics == b.metrics
    for key in a.series:
        np.testing.assert_array_equal(a.series[key], b.series[key])


def test_json_is_the_last_line_with_the_contract_keys(capsys):
    assert main(['circle', '--controller', 'afl', '--duration', '2', '--json', '--quiet']) == 0
    metrics = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert REQUIRED_KEYS <= set(metrics)
    assert metrics['scenario'] == 'circle' and metrics['controller'] == 'afl'
    assert metrics['rms_radial_m'] is not None


def test_a_ball_leaving_the_plate_is_reported_as_diverged(capsys):
    # no AFL-compatible PID: the ball leaves the plate before the steady-state window
    code = main(['circle', '--set', 'pretrain.gains=[0,0,2]', '--set', 'nn.eta=0', '--json', '--quiet'])
    metrics = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 1 and metrics['diverged'] is True


@pytest.mark.parametrize(
    'args, text',
    [
        (['--radius', '0.3'], 'beyond the plate'),
        (['--omega', '-1'], 'omega'),
        (['--set', 'nn.no_such_key=1'], 'unknown controller parameter'),
    ],
)
def test_bad_arguments_get_a_clear_error(args, text):
    proc = subprocess.run(
        [sys.executable, '-m', 'ballplate_bringup.experiment', 'circle', *args, '--quiet'],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert text in proc.stderr


@pytest.mark.parametrize(
    'args, option',
    [
        (['--duration', '-1'], '--duration'),
        (['--duration', 'nan'], '--duration'),
        (['--duration', '0'], '--duration'),
        (['--duration', 'inf'], '--duration'),
        (['--duration', '0.01'], '--duration'),
        (['--control-period', '0'], '--control-period'),
        (['--control-period', '-0.01'], '--control-period'),
        (['--control-period', 'nan'], '--control-period'),
        (['--control-period', '0.0015'], '--control-period'),
        (['--seed', '-1'], '--seed'),
        (['--steady-state-from', 'nan'], '--steady-state-from'),
    ],
)
def test_bad_numbers_are_argparse_errors_naming_the_option(args, option):
    # issue 11 item 6: each of these printed a traceback (ValueError/OverflowError from the run)
    proc = subprocess.run(
        [sys.executable, '-m', 'ballplate_bringup.experiment', 'stabilize', *args, '--quiet'],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert 'Traceback' not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith(f'experiment: error: argument {option}'), lines[-1]
    assert proc.stdout == ''
