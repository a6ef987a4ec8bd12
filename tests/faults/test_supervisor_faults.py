"""Faults of a whole run (issue 11, items 2, 4b, 4c, 6-hw.sh): real scripts, real processes.

Each test injects the fault into a running scripts/hw.sh --emulated or scripts/sim.sh (SIGKILL of a
node, Ctrl-C of the script, two runs at once) and asserts what the user gets: the exit code, the
node and cause named, and torque off read from the XM430 emulator's registers (its register report,
written by the emulated plant, never the driver's log).
"""

from __future__ import annotations

import gc
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ballplate_common.testing import graph_env, kill_leftovers, ports_in_use, try_claim

REPO = Path(__file__).resolve().parents[2]
HW_SH = REPO / 'scripts' / 'hw.sh'
SIM_SH = REPO / 'scripts' / 'sim.sh'

NODE_MARKERS = {
    'controller_x': b'__node:=controller_x',
    'driver': b'ballplate_driver/driver\0',
    'recorder': b'ballplate_record/recorder\0',
}


class Run:
    """A script started as a user's terminal would (own process group, default SIGINT), its
    output in files so that nothing blocks on a full pipe."""

    def __init__(self, script: Path, args: list, tmp: Path, env: dict, tag: str = 'run'):
        self.out, self.env = tmp / tag, env  # a graph_env's claim lasts while it is referenced
        self._stdout, self._stderr = open(tmp / f'{tag}.stdout', 'w+'), open(tmp / f'{tag}.stderr', 'w+')
        self.proc = subprocess.Popen(
            [str(script), *args, '--out', str(self.out)],
            env=env,
            stdout=self._stdout,
            stderr=self._stderr,
            text=True,
            start_new_session=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        self.killed_at = None

    def wait_for(self, rel: str, text: str, timeout: float = 90.0) -> None:
        """Until the file rel (or one of 'a|b') says text."""
        paths, deadline = [self.out / r for r in rel.split('|')], time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(p.exists() and text in p.read_text(errors='replace') for p in paths):
                return
            assert self.proc.poll() is None, (
                f'the script ended ({self.proc.returncode}) before {rel} said {text!r}:\n' + self.stderr
            )
            time.sleep(0.1)
        raise AssertionError(f'{rel} did not say {text!r} in {timeout} s')

    def pid(self, name: str) -> int:
        """The node's pid from the script's list; else (scripts without one, as main's were) the
        process of this run's domain whose command line names the node."""
        listed = self.out / 'logs' / 'pids'
        if listed.exists():
            return int(dict(line.split() for line in listed.read_text().splitlines())[name])
        domain = f'ROS_DOMAIN_ID={self.env["ROS_DOMAIN_ID"]}'.encode()
        for proc in Path('/proc').iterdir():
            try:
                if (
                    proc.name.isdigit()
                    and NODE_MARKERS[name] in (proc / 'cmdline').read_bytes()
                    and domain in (proc / 'environ').read_bytes().split(b'\0')
                ):
                    return int(proc.name)
            except OSError:
                continue
        raise AssertionError(f'no process of {name}')

    def kill(self, name: str) -> None:
        self.killed_at = time.time()
        os.kill(self.pid(name), signal.SIGKILL)

    def finish(self, timeout: float = 120.0) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            kill_leftovers(str(self.out))

    @property
    def stdout(self) -> str:
        self._stdout.seek(0)
        return self._stdout.read()

    @property
    def stderr(self) -> str:
        self._stderr.seek(0)
        return self._stderr.read()


def registers(run: Run) -> dict:
    return json.loads((run.out / 'emulator_registers.json').read_text())


def torque_enable(run: Run) -> dict:
    return {i: m['torque_enable'] for i, m in registers(run)['motors'].items()}


def last_joint_state_wall_s(bag: Path) -> float:
    """When the recorder received the driver's last joint state (wall clock)."""
    from mcap.reader import make_reader

    last = 0
    with open(bag, 'rb') as stream:
        for _, _channel, message in make_reader(stream).iter_messages(topics=['/plate/joint_states']):
            last = max(last, message.log_time)
    return last / 1e9


def hw_run(tmp_path: Path, **extra) -> Run:
    """hw.sh --emulated, running: the emulated hand has let the ball go (3 s after torque on)."""
    run = Run(HW_SH, ['--emulated', '--scenario', 'stabilize', '--duration', '30'], tmp_path, graph_env(**extra))
    run.wait_for('logs/emulated_plant.log|logs/plant.log', 'ball released')  # (plant.log: main's name)
    time.sleep(0.5)
    return run


@pytest.mark.integration
@pytest.mark.slow
def test_hw_a_controller_killed_stops_the_run_at_once_torque_off(tmp_path):
    run = hw_run(tmp_path)
    run.kill('controller_x')
    code = run.finish()
    assert code == 1, run.stderr
    assert re.search(
        r'^hw.sh: FAILED \(exit 1\): controller_x exited during the run '
        r'\(code 137, killed by SIGKILL\)',
        run.stderr,
        re.M,
    ), run.stderr
    assert 'Killed' not in run.stderr  # bash's job notice: the script names the node itself
    # stopped at once (the driver first), not at the end of --duration 30: the driver's samples end
    # within a few seconds of the kill, on a loaded machine
    assert last_joint_state_wall_s(run.out / 'run.mcap') - run.killed_at < 5.0
    assert torque_enable(run) == {'1': 0, '2': 0}


@pytest.mark.integration
@pytest.mark.slow
def test_hw_the_driver_killed_torque_off_by_the_tool_read_back(tmp_path):
    run = hw_run(tmp_path)
    run.kill('driver')
    code = run.finish()
    assert code == 1, run.stderr
    assert 'driver exited during the run (code 137, killed by SIGKILL)' in run.stderr
    assert 'torque off not confirmed by the driver' in run.stderr and 'running the torque_off tool' in run.stderr
    assert 'hw.sh: torque_off: torque off confirmed:' in run.stdout, run.stdout + run.stderr
    assert 'motors may still be energised' not in run.stderr
    # the emulated motors say so themselves (the watchdog alone would have left torque on)
    assert torque_enable(run) == {'1': 0, '2': 0}, registers(run)


@pytest.mark.integration
@pytest.mark.slow
def test_hw_ctrl_c_still_checks_the_registers_and_analyses_the_bag(tmp_path):
    run = hw_run(tmp_path)
    os.killpg(run.proc.pid, signal.SIGINT)
    code = run.finish()
    assert code == 130, run.stderr
    assert 'hw.sh: FAILED (exit 130): interrupted (SIGINT)' in run.stderr
    # the register check ran (torque_enable from the emulated motors)
    assert re.search(
        r'^emulated motors at exit: ID 1 torque_enable=0 goal_current=-?\d+, ID 2 torque_enable=0 ', run.stdout, re.M
    ), run.stdout
    assert torque_enable(run) == {'1': 0, '2': 0}
    metrics = json.loads((run.out / 'metrics.json').read_text())
    assert metrics['interrupted'] is True and metrics['run_exit_code'] == 130
    assert metrics['n_samples'] > 0 and 'metrics: RMS tracking error' in run.stdout


@pytest.mark.integration
@pytest.mark.slow
def test_sim_a_recorder_killed_mid_run_fails_and_says_truncated(tmp_path):
    run = Run(SIM_SH, ['--realtime', '--scenario', 'stabilize', '--duration', '20'], tmp_path, graph_env())
    # killed once the bag holds a second of samples (a fixed sleep after the start gate was not
    # enough on a loaded machine: the simulator may start seconds later, and the bag was empty)
    wait_for_bag_samples(run.out / 'run.mcap', '/ball/state', 100)
    run.kill('recorder')
    code = run.finish()
    assert code == 1, run.stdout + run.stderr
    assert 'recorder exited during the run (code 137, killed by SIGKILL)' in run.stderr
    summary = [line for line in run.stderr.splitlines() if line.startswith('sim.sh: FAILED')]
    assert len(summary) == 1 and 'the bag is truncated' in summary[0], run.stderr
    metrics = json.loads((run.out / 'metrics.json').read_text())
    assert metrics['truncated'] is True and metrics['run_exit_code'] == 1
    assert metrics['duration_s'] < 10  # what the bag holds, not the 20 s asked for
    assert 'metrics: RMS tracking error' in run.stdout


def wait_for_bag_samples(path: Path, topic: str, count: int, timeout: float = 90.0) -> None:
    """Until the (unfinished) bag at path holds count messages on topic, read as analysis would."""
    from ballplate_record.bag import BagError, read_records

    deadline, seen = time.monotonic() + timeout, 0
    while time.monotonic() < deadline:
        try:
            _, records = read_records(path, [topic])
            seen = sum(1 for _ in records)
        except (OSError, BagError):
            seen = 0
        if seen >= count:
            return
        time.sleep(0.2)
    raise AssertionError(f'{path} held {seen} of {count} messages on {topic} after {timeout} s')


def free_window() -> int:
    """k such that domains k and k+1 are free (neither held by a run) at this moment."""
    for k in range(10, 99):
        a, b = try_claim(k), try_claim(k + 1)
        free = a and b and not ports_in_use(k) and not ports_in_use(k + 1)
        for claim in (a, b):
            if claim:
                claim.release()
        if free:
            return k
    pytest.skip('no two adjacent free ROS domains')


@pytest.mark.integration
@pytest.mark.slow
def test_concurrent_runs_get_domains_of_their_own(tmp_path):
    k = free_window()
    env = {key: v for key, v in os.environ.items() if key not in ('ROS_DOMAIN_ID', 'BALLPLATE_DOMAIN_CLAIMED')}
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', BALLPLATE_DOMAIN_IDS=f'{k}-{k + 1}')
    # the first run holds its domain until the others are done (then it is stopped: SIGTERM);
    # lockstep, so that a loaded machine cannot make it lose the ball and end early
    first = Run(SIM_SH, ['--scenario', 'stabilize', '--duration', '600'], tmp_path, env, 'first')
    first.wait_for('logs/recorder.log', '')  # started: it holds its domain
    held = re.search(r'ROS_DOMAIN_ID=(\d+)', first.stdout).group(1)
    # forced onto the first one's domain: refused before anything starts
    third = subprocess.run(
        [str(SIM_SH), '--scenario', 'stabilize', '--duration', '1', '--out', str(tmp_path / 'third')],
        env=dict(env, ROS_DOMAIN_ID=held),
        capture_output=True,
        text=True,
        timeout=120,
    )
    # domain not forced: the other free one
    second = subprocess.run(
        [str(SIM_SH), '--scenario', 'stabilize', '--duration', '1', '--out', str(tmp_path / 'second')],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert first.proc.poll() is None, 'the first run ended before the others were checked: no overlap\n' + first.stderr
    os.killpg(first.proc.pid, signal.SIGTERM)
    first.finish()
    assert third.returncode == 2, third.stdout + third.stderr
    assert f'ROS_DOMAIN_ID={held} is in use by another ballplate run (sim.sh, pid' in third.stderr
    assert not (tmp_path / 'third' / 'logs').exists()
    assert second.returncode == 0, second.stdout + second.stderr
    domains = {held, re.search(r'ROS_DOMAIN_ID=(\d+)', second.stdout).group(1)}
    assert domains == {str(k), str(k + 1)}


CLAIMER = """
import sys
from ballplate_common.testing import graph_env
envs = [graph_env() for _ in range(20)]
print(' '.join(e['ROS_DOMAIN_ID'] for e in envs), flush=True)
sys.stdin.read()      # hold them until told
"""


def test_graph_env_in_two_processes_never_shares_a_domain_while_held():
    procs = [
        subprocess.Popen([sys.executable, '-c', CLAIMER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    try:
        held = [set(p.stdout.readline().split()) for p in procs]
    finally:
        for p in procs:
            p.communicate('', timeout=30)
    assert len(held[0]) == 20 and len(held[1]) == 20  # none twice within a process either
    assert not held[0] & held[1]
    # in one process: a claim lasts as long as its environment
    env = graph_env()
    domain = int(env['ROS_DOMAIN_ID'])
    assert env['BALLPLATE_DOMAIN_CLAIMED'] == env['ROS_DOMAIN_ID']
    assert try_claim(domain) is None
    del env
    gc.collect()
    again = try_claim(domain)
    assert again is not None
    again.release()


INTRUDER = """
import sys, rclpy
rclpy.init()
node = rclpy.create_node('intruder')
print('up', flush=True)
while sys.stdin.readline():      # until the test closes stdin
    pass
"""


@pytest.mark.integration
def test_a_domain_set_by_hand_with_nodes_on_it_is_refused(tmp_path):
    env = graph_env()  # claimed here, then handed over "by hand" (no marker)
    domain = env['ROS_DOMAIN_ID']
    intruder = subprocess.Popen(
        [sys.executable, '-c', INTRUDER], env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert intruder.stdout.readline().strip() == 'up'
        env.claim.release()
        by_hand = {k: v for k, v in env.items() if k != 'BALLPLATE_DOMAIN_CLAIMED'}
        proc = subprocess.run(
            [str(SIM_SH), '--scenario', 'stabilize', '--duration', '1', '--out', str(tmp_path / 'run')],
            env=by_hand,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        intruder.communicate('', timeout=30)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f'ROS_DOMAIN_ID={domain} (set by hand) is in use on this host: pid {intruder.pid}: ' in proc.stderr, (
        proc.stderr
    )
    assert not (tmp_path / 'run' / 'logs' / 'pids').exists()


def conclude(tmp_path: Path, metrics: dict, *args: str) -> subprocess.CompletedProcess:
    (tmp_path / 'metrics.json').write_text(json.dumps(metrics))
    return subprocess.run(
        [
            sys.executable,
            str(REPO / 'scripts' / 'lib' / 'runcheck.py'),
            'conclude',
            'sim.sh',
            str(tmp_path / 'metrics.json'),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )


def test_the_summary_fails_a_run_whose_bag_is_not_its_own_or_incomplete(tmp_path):
    clean = {
        'rms_tracking_m': 0.0087512,
        'rms_radial_m': 0.00078123,
        'final_position_m': [0.1, -0.1],
        'duration_s': 60.0,
        'truncated': False,
        'foreign_nodes': [],
        'diverged': False,
    }
    proc = conclude(tmp_path, clean)
    assert proc.returncode == 0, proc.stderr
    # for a person: mm, three significant digits, the report's names
    assert (
        'metrics: RMS tracking error 8.75 mm, RMS radial error 0.781 mm, final position (100, -100) mm' in proc.stdout
    )
    assert 'sim.sh: run complete' in proc.stdout
    proc = conclude(tmp_path, dict(clean, foreign_nodes=['/reference', '/sim']))
    assert proc.returncode == 1
    assert 'sim.sh: FAILED (exit 1): the graph held nodes not of this run: /reference, /sim' in proc.stderr
    assert json.loads((tmp_path / 'metrics.json').read_text())['run_exit_code'] == 1
    proc = conclude(tmp_path, dict(clean, truncated=True, duration_s=19.7), '--cause', 'recorder exited during the run')
    assert proc.returncode == 1
    assert 'FAILED (exit 1): recorder exited during the run; the bag is truncated' in proc.stderr
    assert '19.7 s analysed' in proc.stderr


def test_the_summary_names_a_controllers_zero_torque_answers(tmp_path):
    """A zero-torque answer (here the lockstep sync timeout that once made a run differ from its
    reproducible twin) is named, counted in metrics.json, and does not by itself fail the run
    (a lost ball's zero answers are the controllers' designed behaviour)."""
    logs = tmp_path / 'logs'
    logs.mkdir()
    (logs / 'controller_x.log').write_text(
        '[ERROR] [1.0] [controller_x]: zero torque at t=2.460s: waiting for the reference of this sample for 2.0 s\n'
        "controller_x: {'samples': 800, 'zero_torque': 1, 'rejected_inputs': 0, 'repeats': 0}\n"
    )
    (logs / 'controller_y.log').write_text("controller_y: {'samples': 801, 'zero_torque': 0, 'repeats': 0}\n")
    (logs / 'sim.log').write_text("controller_z: {'samples': 1, 'zero_torque': 5}\n")  # not a controller's log
    proc = conclude(tmp_path, {'rms_tracking_m': 0.01, 'duration_s': 8.0}, '--logs', str(logs))
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == [
        'sim.sh: note: controller_x answered 1 of 801 samples with zero torque (logs/controller_x.log says why; '
        'in lockstep the run is then not the reproducible one)'
    ]
    assert json.loads((tmp_path / 'metrics.json').read_text())['zero_torque_answers'] == {'controller_x': 1}
