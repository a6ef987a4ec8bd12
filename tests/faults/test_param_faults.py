"""Fault: a parameter file with misspelt keys ran with the defaults, silently (issue 11 item 4a).

Now a node started with a key that no ballplate node declares exits 2 naming the key and the
nearest valid name (rosutil.run_node), and the pre-flight checker says the same of the file
(python -m ballplate_common.param_check). Real node processes, DDS on loopback.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from ballplate_common.testing import graph_env

pytestmark = pytest.mark.integration

SIM = [sys.executable, '-m', 'ballplate_sim.sim_node', '--ros-args']
CONTROLLER = [
    sys.executable,
    '-m',
    'ballplate_control.controller_node',
    '--ros-args',
    '-r',
    '__node:=controller_x',
    '-p',
    "axis:='x'",
]


@pytest.mark.parametrize(
    'command, text, message',
    [
        (
            SIM,
            'sim:\n  ros__parameters:\n    duraton: 3.0\n',
            "sim: error: unknown parameter 'duraton' for node sim (did you mean 'duration'?)",
        ),
        (
            CONTROLLER,
            '/**:\n  ros__parameters:\n    controller:\n      nn:\n        etaa: 0.5\n',
            "controller_x: error: unknown parameter 'controller.nn.etaa' for node controller_x "
            "(did you mean 'controller.nn.eta'?)",
        ),
    ],
    ids=['sim-duraton', 'controller-nn.etaa'],
)
def test_a_node_given_a_misspelt_key_exits_2_naming_it(tmp_path, command, text, message):
    params = tmp_path / 'params.yaml'
    params.write_text(text)
    # on main the node ran with the default (the sim waited for its graph, the controller for
    # samples): the timeout below is that failure
    proc = subprocess.run(
        command + ['--params-file', str(params)], env=graph_env(), capture_output=True, text=True, timeout=30
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert message in proc.stderr


def test_keys_of_other_ballplate_nodes_in_a_wildcard_section_are_not_errors(tmp_path):
    # /** reaches every node: the controller's and the plant's keys reach the simulator too
    params = tmp_path / 'params.yaml'
    params.write_text(
        '/**:\n  ros__parameters:\n    controller:\n      nn:\n        eta: 0.1\n'
        '    plant:\n      m_b: 0.067\nsim:\n  ros__parameters:\n    duration: 2.0\n'
    )
    proc = subprocess.Popen(
        SIM + ['--params-file', str(params)],
        env=graph_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 30
        lines = []
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if 'sim ready' in line or not line:
                break
        assert any('sim ready' in line for line in lines), ''.join(lines)
        proc.send_signal(signal.SIGTERM)
        out = proc.communicate(timeout=20)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert 'unknown parameter' not in ''.join(lines) + out


def test_param_check_names_every_misspelt_key_of_a_file(tmp_path):
    bad = tmp_path / 'run.yaml'
    bad.write_text(
        '/**:\n  ros__parameters:\n    nn:\n      etaa: 0.5\n'
        'sim:\n  ros__parameters:\n    duraton: 3.0\n    duration: 3.0\n'
    )
    good = tmp_path / 'good.yaml'
    good.write_text('controller_y:\n  ros__parameters:\n    controller:\n      nn:\n        eta: 0.5\n')
    proc = subprocess.run(
        [sys.executable, '-m', 'ballplate_common.param_check', str(good), str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"param_check: error: {bad}: unknown parameter 'nn.etaa' for any node (/** section) "
        "(did you mean 'controller.nn.eta'?)",
        f"param_check: error: {bad}: unknown parameter 'duraton' for node sim (did you mean 'duration'?)",
    ]
    clean = subprocess.run(
        [sys.executable, '-m', 'ballplate_common.param_check', str(good)], capture_output=True, text=True, timeout=60
    )
    assert (clean.returncode, clean.stdout, clean.stderr) == (0, '', '')


def test_sim_sh_refuses_a_params_file_with_a_misspelt_key(tmp_path):
    """The scripts check --params files before anything starts: exit 2, the key named, no node log."""
    from pathlib import Path

    params = tmp_path / 'typo.yaml'
    params.write_text(
        '/**:\n  ros__parameters:\n    controller:\n      nn:\n        etaa: 0.5\n'
        'sim:\n  ros__parameters:\n    duraton: 3.0\n'
    )
    out = tmp_path / 'run'
    sim_sh = Path(__file__).resolve().parents[2] / 'scripts' / 'sim.sh'
    proc = subprocess.run(
        [str(sim_sh), '--duration', '2', '--params', str(params), '--out', str(out)],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "unknown parameter 'duraton'" in proc.stderr and "'duration'" in proc.stderr, proc.stderr
    assert "'nn.etaa'" in proc.stderr or "'controller.nn.etaa'" in proc.stderr, proc.stderr
    assert not (out / 'logs' / 'sim.log').exists() and not (out / 'run.mcap').exists()
