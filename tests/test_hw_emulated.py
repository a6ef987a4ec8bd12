"""The hardware run end to end without hardware: scripts/hw.sh --emulated.

The real driver speaks Protocol 2.0 over a pty to the XM430 emulator, which is coupled to the
simulated plate (ballplate_bringup.emulated_plant); the controllers close the loop in real time
over DDS on loopback. Scenario circle-slow, the paper's hardware circle (Fig. 11: R = 0.08 m,
2 rad/s): the fast circle (6 rad/s) needs ~0.31 rad of tilt, beyond the driver's 0.25 rad limit.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from ballplate_common.testing import graph_env, kill_leftovers, processes_mentioning

REPO = Path(__file__).resolve().parents[1]
HW_SH = REPO / 'scripts' / 'hw.sh'
pytestmark = pytest.mark.integration


def topic_counts(path: Path) -> dict:
    from mcap.reader import make_reader

    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    return {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}


def driver_bus_status(path: Path) -> dict:
    """The last 'ballplate_driver: bus' diagnostic in the bag, as a dict."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    last = {}
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=['/diagnostics']):
            for status in msg.status:
                if status.name == 'ballplate_driver: bus':
                    last = {kv.key: kv.value for kv in status.values}
    return last


@pytest.fixture(scope='module')
def emulated_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('hw_emulated')
    proc = subprocess.run(
        [
            str(HW_SH),
            '--emulated',
            '--scenario',
            'circle-slow',
            '--controller',
            'aflnn',
            '--duration',
            '10',
            '--seed',
            '1',
            '--out',
            str(out),
        ],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=150,
    )
    return proc, out


def test_the_aflnn_loop_runs_through_the_serial_protocol(emulated_run):
    proc, out = emulated_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    counts = topic_counts(out / 'run.mcap')
    # 10 s at the driver's 100 Hz; a loaded machine may lose some cycles, not most
    assert counts['/plate/joint_states'] >= 800, counts
    assert counts['/ball/state'] >= 800, counts
    assert counts['/plate/effort_command'] >= 2 * 800, counts
    for axis in ('x', 'y'):
        assert counts[f'/reference/{axis}'] >= 800
        assert counts[f'/controller/{axis}/internals'] >= 800
    # the joint states came from the driver's bus cycles (not a simulator): its diagnostics say so
    bus = driver_bus_status(out / 'run.mcap')
    assert bus['state'] == 'running' and bus['port'] == str(out / 'ttyXM430'), bus
    assert int(bus['cycles']) >= 800 and int(bus['hardware_faults']) == 0
    assert (
        int(bus['rejected_nonfinite']) == 0
        and int(bus['rejected_future_stamps']) == 0
        and int(bus['unknown_joints']) == 0
    ), bus
    # answers more than two periods late (a loaded VM) are rejected as stale: a few, not a habit
    assert int(bus['rejected_stale_stamps']) <= 0.05 * int(bus['cycles']), bus
    assert 'sim' not in ''.join(p.name for p in (out / 'logs').iterdir())


def test_the_ball_stays_on_the_plate_and_tracks_the_circle(emulated_run):
    proc, out = emulated_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    from ballplate_record.bag import load_run

    ball = load_run(out / 'run.mcap').get('ball/state')
    assert np.max(np.abs(ball['p'])) < 0.15  # the 0.3 m plate
    m = json.loads((out / 'metrics.json').read_text())
    assert m['diverged'] is False
    # R = 0.08 m: a ball that did not follow would be ~0.08 m off; headless, ideal plant: 0.2 mm,
    # hardware profile 5 mm; here real time, one bus cycle of command delay, 2.69 mA current steps
    assert m['rms_tracking_m'] < 0.02, m
    assert m['rms_radial_m'] < 0.02, m


def test_the_emulated_motors_end_torque_off(emulated_run):
    proc, out = emulated_run
    registers = json.loads((out / 'emulator_registers.json').read_text())
    for dxl_id in ('1', '2'):
        motor = registers['motors'][dxl_id]
        assert motor['torque_enable'] == 0 and motor['goal_current'] == 0, motor
        assert motor['operating_mode'] == 0 and motor['current_limit'] == 371  # the driver's start-up
        assert motor['hardware_error_status'] == 0
        assert motor['packets_seen'] > 1000
    assert registers['torque_off'] is True and registers['ball_on_plate'] is True
    assert 'torque off' in (out / 'logs' / 'driver.log').read_text()
    assert 'emulated motors at exit: ID 1 torque_enable=0 goal_current=0, ID 2 torque_enable=0' in proc.stdout
    time.sleep(0.5)
    assert processes_mentioning(str(out)) == []


def test_ctrl_c_stops_the_driver_first_and_leaves_no_process(tmp_path):
    # Its own process group, signalled as a terminal's Ctrl-C is: to the whole foreground group.
    # (bash ignores a SIGINT sent to it alone while a child it waits for exits normally.)
    proc = subprocess.Popen(
        [str(HW_SH), '--emulated', '--scenario', 'stabilize', '--duration', '60', '--out', str(tmp_path)],
        env=graph_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        # a shell cannot trap a signal ignored when it started (as SIGINT is under
        # a background CI job): give the script a terminal's default disposition
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 60
        log = tmp_path / 'logs' / 'driver.log'
        while time.monotonic() < deadline and not (log.exists() and '-> running' in log.read_text()):
            time.sleep(0.2)
        assert log.exists() and '-> running' in log.read_text(), 'the driver did not come up'
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            kill_leftovers(str(tmp_path))
    assert proc.returncode == 130, stderr
    assert 'interrupted' in stderr
    registers = json.loads((tmp_path / 'emulator_registers.json').read_text())
    assert registers['torque_off'] is True, registers
    assert 'torque off' in log.read_text()
    time.sleep(0.5)
    assert processes_mentioning(str(tmp_path)) == []


@pytest.mark.parametrize(
    'args, message',
    [
        (['--port', '/nonexistent/ttyUSB9'], "serial port '/nonexistent/ttyUSB9' not found"),
        (
            ['--port', '/dev/null', '--camera-device', '/nonexistent/video9'],
            "camera device '/nonexistent/video9' not found",
        ),
        (['--port', '/dev/null', '--camera-device', '7'], "camera device '/dev/video7' not found"),
        (['--profile', 'hardware'], '--profile chooses the simulated plate of --emulated'),
        (['--emulated', '--scenario', 'spiral'], "unknown scenario 'spiral'"),
        (
            ['--emulated', '--scenario', 'figure8', '--size', '0.2'],
            'figure8 trajectory with size=0.2 reaches (|x|, |y|) = (0.2, 0.1) m, beyond the plate half-width 0.15 m',
        ),
    ],
)
def test_missing_devices_and_bad_options_are_clear_errors(tmp_path, args, message):
    proc = subprocess.run(
        [str(HW_SH), *args, '--out', str(tmp_path)], env=graph_env(), capture_output=True, text=True, timeout=30
    )
    assert proc.returncode == 2
    assert message in proc.stderr, proc.stderr
    assert not (tmp_path / 'logs').exists()  # nothing was started


def test_dry_run_prints_the_graph_description(tmp_path):
    from ballplate_bringup.graphs import hw_graph

    out = tmp_path / 'a run'
    proc = subprocess.run(
        [
            str(HW_SH),
            '--emulated',
            '--profile',
            'hardware',
            '--scenario',
            'stabilize',
            '--seed',
            '2',
            '--out',
            str(out),
            '--dry-run',
        ],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    driver_yaml = lines[-1].split('--params-file ')[1].strip()
    assert driver_yaml.endswith('/install/ballplate_driver/share/ballplate_driver/config/driver.yaml')
    graph = hw_graph(
        str(out), scenario='stabilize', seed=2, emulated=True, profile='hardware', driver_config=driver_yaml
    )
    assert len(lines) == len(graph.nodes)
    for line, node in zip(lines, graph.nodes, strict=True):
        head = line.split(' --ros-args ', 1)[0]
        assert head == f'ros2 run {node.package} {node.executable}' or head.endswith(
            f'/install/{node.package}/lib/{node.package}/{node.executable}'
        ), line
        assert line == ' '.join([head] + graph.argv(node)), node.name
    # as hw.sh typed them before the graph descriptions (a7c0d4e)
    assert lines[4].split(' --ros-args ')[1] == (
        f'-p use_sim_time:=false -p port_link:={out}/ttyXM430 -p register_report:='
        f'{out}/emulator_registers.json -p profile:=hardware -p seed:=2'
    )
    assert lines[5].split(' --ros-args ')[1] == (
        f'-p use_sim_time:=false --params-file {driver_yaml} --params-file {out}/driver_port.yaml'
    )
    assert (out / 'driver_port.yaml').read_text() == (
        f'ballplate_driver:\n  ros__parameters:\n    port: "{out}/ttyXM430"\n'
        '    usb_latency_ms: 16.0\n    max_consecutive_errors: 10\n'
    )
