"""Faults of the real-time simulated loop (issue 11 items 3 and 6), on the whole graph of
`scripts/sim.sh --realtime`, with the fault injected by a real process beside it.

* Rogue command publishers: NaN efforts at 200 Hz with a current stamp, and 0.5 N m stamped
  1 ns after the epoch (1970) at 200 Hz. On main each diverged the plant (0.72 s and 0.36 s): a
  NaN was stored as zero torque and replaced the last good command, any stamp was accepted. Now
  both are rejected and counted (command_gate) and the run is as a clean one.
* A stall of one controller: SIGSTOP of controller_x for 0.6 s. On main the simulator gave its
  joint zero torque after 0.1 s and the ball left the plate (a 0.35 s stall already did,
  bench/bench_stall.py); now the last command is held 0.3 s, then the plate is levelled (with
  the joint's mean command as feed-forward) and the ball stays.

Bounds: a clean real-time stabilise run settles within 0.4 mm of (0.1, -0.1) m
(bench/bench_stall.py, stall 0); the plate's half side is 0.15 m.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ballplate_common.testing import graph_env, kill_leftovers, node_process

pytestmark = [pytest.mark.integration, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
TARGET = np.array([0.1, -0.1])
PLATE_HALF = 0.15
SETTLED_MM = 2.0  # 5x a clean run's error, for the noise of a loaded machine

ROGUE = r"""
import math, time
import rclpy
from sensor_msgs.msg import JointState
from ballplate_common.rosutil import ns_to_stamp, stream_qos
rclpy.init()
node = rclpy.create_node('rogue')
pub = node.create_publisher(JointState, 'plate/effort_command', stream_qos())
nan, old = JointState(name=['plate_x', 'plate_y']), JointState(name=['plate_x', 'plate_y'])
nan.effort = [math.nan, math.nan]                               # a broken controller, stamped now
old.header.stamp, old.effort = ns_to_stamp(1), [0.5, 0.5]       # 1 ns after the epoch, 0.5 N m
print('rogue up', flush=True)
while rclpy.ok():                                               # each at 200 Hz
    nan.header.stamp = node.get_clock().now().to_msg()
    pub.publish(nan)
    pub.publish(old)
    time.sleep(0.005)
"""
#: The graph runs at a raised priority where allowed (as hw.sh runs the loop): these tests are
#: about what the simulator accepts, and the machine they run on may be loaded (load average 10+
#: on 2 cores starved the simulator for 1.35 s once, at normal priority, voiding the test).
NICE = (
    ['nice', '-n', '-10']
    if subprocess.run(['nice', '-n', '-10', 'true'], capture_output=True).returncode == 0 and os.geteuid() == 0
    else []
)


class RealtimeRun:
    """`scripts/sim.sh --realtime --scenario stabilize` in the background."""

    def __init__(self, out: Path, duration: float, env: dict) -> None:
        self.out, self.env = out, env
        self.log = open(out.parent / f'{out.name}-sim_sh.log', 'w')
        self.proc = subprocess.Popen(
            NICE
            + [
                str(REPO / 'scripts' / 'sim.sh'),
                '--realtime',
                '--scenario',
                'stabilize',
                '--duration',
                f'{duration:.1f}',
                '--out',
                str(out),
            ],
            env=env,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def wait_started(self, timeout: float = 120.0) -> None:
        log = self.out / 'logs' / 'sim.log'
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if log.exists() and 'graph ready: starting in real time' in log.read_text(errors='replace'):
                return
            assert self.proc.poll() is None, self.output()
            time.sleep(0.02)
        raise AssertionError(f'the real-time loop did not start in {timeout} s:\n{self.output()}')

    def wait(self, timeout: float = 120.0) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        finally:
            self.stop()

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
        self.log.close()
        kill_leftovers(str(self.out))

    def output(self) -> str:
        if not self.log.closed:
            self.log.flush()
        text = (self.out.parent / f'{self.out.name}-sim_sh.log').read_text(errors='replace')
        sim = self.out / 'logs' / 'sim.log'
        return text[-3000:] + ('\n--- sim.log\n' + sim.read_text(errors='replace')[-3000:] if sim.exists() else '')


def ball(out: Path):
    from ballplate_record.bag import load_run

    run = load_run(out / 'run.mcap')
    series = run.get('ball/state')
    return series.t + run.origin_ns * 1e-9, series['p']


def last_sim_diagnostics(out: Path) -> dict:
    """The simulator's last /diagnostics values in the bag (an independent reader of the counters)."""
    from mcap_ros2.decoder import DecoderFactory

    from ballplate_record.bag import read_records

    raw, messages = read_records(out / 'run.mcap', topics=['/diagnostics'])
    decode, values = DecoderFactory(), {}
    for channel, message in messages:
        msg = decode.decoder_for(channel.message_encoding, raw.schemas.get(channel.schema_id))(message.data)
        for status in msg.status:
            if status.name == 'ballplate/sim':
                values = {kv.key: kv.value for kv in status.values}
    return values


def assert_ball_held(out: Path, since: float) -> None:
    t, p = ball(out)
    assert np.all(np.abs(p) < PLATE_HALF), f'the ball left the plate: max |p| {np.abs(p).max():.3f} m'
    end = p[t >= t[-1] - 0.5]
    error_mm = np.linalg.norm(end - TARGET, axis=1).max() * 1e3
    assert error_mm < SETTLED_MM, f'the ball is {error_mm:.1f} mm from the target at the end'
    assert np.count_nonzero(t >= since) > 100


def test_rogue_nan_and_1970_publishers_are_rejected_and_the_ball_stays(tmp_path):
    env = graph_env()
    # the rogues publish before the graph starts (one started after the loop took seconds to be
    # matched on a loaded machine: none of its messages reached main's simulator in a 5 s run)
    rogues = [
        subprocess.Popen(
            [sys.executable, '-c', ROGUE], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
    ]
    run = None
    try:
        for rogue in rogues:
            assert rogue.stdout.readline().strip() == 'rogue up', rogue.communicate(timeout=10)[0]
        run = RealtimeRun(tmp_path / 'rogue', 6.0, env)
        run.wait_started()
        start = time.time()
        code = run.wait()
    finally:
        for rogue in rogues:
            rogue.kill()
            rogue.wait()
        if run is not None:
            run.stop()
    # the rogue is a node of another graph in this run's: the run says so and fails (the recorder's
    # census, docs/recording.md "Whose graph"), and the physics held all the same
    assert code == 1 and 'nodes not of this run: /rogue' in run.output(), run.output()
    assert_ball_held(run.out, start)
    diag = last_sim_diagnostics(run.out)
    # ~6 s of 200 Hz each (two joints per message); at least a second's worth of each kind reached it
    assert int(diag['rejected_non_finite']) > 400, diag
    assert int(diag['rejected_stamp']) > 400, diag
    assert int(diag['rejected_commands']) == int(diag['rejected_non_finite']) + int(diag['rejected_stamp']), diag
    log = (run.out / 'logs' / 'sim.log').read_text()
    assert 'stamped 0.000000001 s: stale' in log and 'effort not finite' in log


def test_a_stopped_controller_is_ridden_out_by_the_levelling_policy(tmp_path):
    run = RealtimeRun(tmp_path / 'stall', 6.5, graph_env())
    try:
        run.wait_started()
        time.sleep(3.0)  # the ball has settled at the target
        pid = node_process(run.proc.pid, 'controller_x')
        start = time.time()
        os.kill(pid, signal.SIGSTOP)
        time.sleep(0.6)
        os.kill(pid, signal.SIGCONT)
        code = run.wait()
    finally:
        run.stop()
    assert code == 0, run.output()
    assert_ball_held(run.out, start)
    diag = last_sim_diagnostics(run.out)
    # the stall was seen: a command held > 0.5 s, ~0.3 s of ticks under the stale policy
    assert int(diag['max_command_age_ms']) >= 500 and int(diag['stale_ticks']) >= 15, diag
