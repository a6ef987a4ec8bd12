"""Faults of the motor driver, with real processes: the XM430 emulator (its own process, faults
injected and registers read through its --control socket), the real driver node, a rogue
publisher, the torque_off tool. What the motors hold is always read from the EMULATOR's
registers, never taken from the driver's log (issue 11, items 1 and 3; docs/hardware.md).
"""

from __future__ import annotations

import json
import select
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from ballplate_common.testing import graph_env, wait_for

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from ballplate_driver.emulator import control  # noqa: E402

pytestmark = pytest.mark.integration

DRIVER_YAML = (
    Path(__file__).resolve().parents[2] / 'ballplate_ws/src/ballplate_driver/ballplate_driver/config/driver.yaml'
)
#: 0.1 N m on plate_y at the level plate: 0.04 N m at the motor -> (0.04 + 0.32)/1.3 A -> 103 units
#: (test_core.test_hand_computed_goal_current); the rogue's 0.5 N m would be 149 units.
GOOD_EFFORT, GOOD_UNITS, ROGUE_UNITS = 0.1, 103, 149
assert round((0.4 * GOOD_EFFORT + 0.32) / 1.3 / 2.69e-3) == GOOD_UNITS
assert round((0.4 * 0.5 + 0.32) / 1.3 / 2.69e-3) == ROGUE_UNITS


def goal_writes(log: list) -> list[int]:
    """Goal Current values written, from an emulated motor's write log; the 0 written while
    re-arming a tripped Bus Watchdog (bus_watchdog 0, goal_current 0, bus_watchdog N: the driver's
    answer to its own stall on this loaded machine, not to a command) is left out."""
    out = []
    for k, (name, value) in enumerate(log):
        if name == 'goal_current' and not (k and log[k - 1] == ['bus_watchdog', 0]):
            out.append(value)
    return out


def contract_lines(text: str) -> list[str]:
    """The output contract: stderr lines that begin with 'torque off '."""
    return [line for line in text.splitlines() if line.startswith('torque off ')]


class Rig:
    """Emulator process + driver process + this process's rclpy node (commands, diagnostics)."""

    def __init__(self, tmp_path: Path, **driver_params) -> None:
        self.dir = tmp_path
        self.env = graph_env(PYTHONUNBUFFERED='1')
        self.ctl = str(tmp_path / 'ctl')
        assert len(self.ctl) < 100, 'the Unix socket path would be too long'
        link = tmp_path / 'ttyXM430'
        self.emu_log = open(tmp_path / 'emulator.log', 'w')
        self.emu = subprocess.Popen(
            [sys.executable, '-m', 'ballplate_driver.emulator', '--link', str(link), '--control', self.ctl, '--hold'],
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=self.emu_log,
            text=True,
        )
        assert self.emu.stdout.readline().strip() == str(link)
        wait_for(lambda: Path(self.ctl).exists(), 10, 'emulator control socket')
        # the driver's parameter files, as hw.sh passes them: the installed one, then the port
        self.port_yaml = tmp_path / 'driver_port.yaml'
        # a loaded machine can starve the emulator process for tens of ms (a real motor answers in
        # microseconds): the longest reply allowance and 10 failed cycles before a comm fault, so
        # that only the injected faults make one (an unplug fails every cycle at once)
        params = {
            'port': str(link),
            'usb_latency_ms': 32.0,
            'max_consecutive_errors': 10,
            'reconnect_period': 0.2,
            'diagnostics_period': 0.2,
            **driver_params,
        }
        self.port_yaml.write_text(
            'ballplate_driver:\n  ros__parameters:\n'
            + ''.join(f'    {k}: {json.dumps(v)}\n' for k, v in params.items())
        )
        self.params_files = [str(DRIVER_YAML), str(self.port_yaml)]
        self.driver_err_path = tmp_path / 'driver.err'
        self.driver = None
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(self.env['ROS_DOMAIN_ID']))
        self.node = rclpy.create_node('driver_fault_test', context=self.ctx)
        self.joints, self.diags = [], []
        self.answer = None  # effort answered to the newest joint state (a well-behaved controller)
        self._answered = None
        self.pub = self.node.create_publisher(JointState, 'plate/effort_command', 10)
        self.node.create_subscription(JointState, 'plate/joint_states', self._on_joints, qos_profile_sensor_data)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.diags.append, 10)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    # ------------------------------------------------------------------ processes
    def start_driver(self) -> None:
        args = [sys.executable, '-m', 'ballplate_driver.driver_node', '--ros-args']
        for f in self.params_files:
            args += ['--params-file', f]
        self.driver_err = open(self.driver_err_path, 'w')
        self.driver = subprocess.Popen(args, env=self.env, stdout=subprocess.DEVNULL, stderr=self.driver_err)
        wait_for(
            lambda: self.registers('torque_enable') == [1, 1] and self.registers('bus_watchdog') == [5, 5],
            20,
            'driver start-up (torque on, watchdog armed, read from the emulator)',
        )

    def stop_driver(self, sig=signal.SIGTERM) -> tuple[int, str]:
        self.driver.send_signal(sig)
        rc = self.driver.wait(15)
        self.driver_err.close()
        return rc, self.driver_err_path.read_text()

    def torque_off_tool(self) -> tuple[int, str]:
        args = [sys.executable, '-m', 'ballplate_driver.torque_off']
        for f in self.params_files:
            args += ['--params-file', f]
        done = subprocess.run(args, env=self.env, capture_output=True, text=True, timeout=30)
        return done.returncode, done.stderr

    def close(self) -> None:
        for proc in (self.driver, self.emu):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        self.emu_log.close()
        self.node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.ctx)

    # ------------------------------------------------------------------ emulator and graph
    def registers(self, name: str) -> list[int]:
        dump = control(self.ctl, 'dump')
        return [dump['motors'][str(i)][name] for i in (1, 2)]

    def spin(self) -> None:
        """Take every callback that is ready, then answer the newest joint state only, as a
        controller on the 'latest' input policy does: answering a backlog one sample per call (a
        slow test process) would answer only samples older than the driver's window."""
        self.executor.spin_once(timeout_sec=0.01)
        for _ in range(200):
            before = len(self.joints) + len(self.diags)
            self.executor.spin_once(timeout_sec=0)
            if len(self.joints) + len(self.diags) == before:
                break
        newest = self.joints[-1] if self.joints else None
        if self.answer is not None and newest is not None and newest is not self._answered:
            cmd = JointState()
            cmd.header.stamp = newest.header.stamp  # the stamp of the sample it answers
            cmd.name, cmd.effort = ['plate_y'], [self.answer]
            self.pub.publish(cmd)
            self._answered = newest

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin()

    def _on_joints(self, msg: JointState) -> None:
        self.joints.append(msg)

    def bus_status(self) -> dict:
        for array in reversed(self.diags):
            for status in array.status:
                if status.name == 'ballplate_driver: bus':
                    return {kv.key: kv.value for kv in status.values}
        return {}


@pytest.fixture
def rig(tmp_path, request):
    r = Rig(tmp_path, **getattr(request, 'param', {}))
    yield r
    r.close()
    for name in ('driver.err', 'emulator.log'):
        path = tmp_path / name
        if path.exists():
            print(f'--- {name} ---\n{path.read_text()[-4000:]}')


def test_unplug_then_sigterm_is_not_confirmed_and_the_tool_confirms_after_replug(rig):
    rig.start_driver()
    control(rig.ctl, 'disconnect')  # the USB cable is pulled
    wait_for(lambda: rig.bus_status().get('state') == 'comm_fault', 10, 'driver in comm_fault', rig.spin)
    rc, err = rig.stop_driver(signal.SIGTERM)
    lines = contract_lines(err)
    assert len(lines) == 1 and lines[0].startswith('torque off NOT confirmed: '), err[-2000:]
    assert (
        'IDs 1, 2 unknown: port ' in lines[0] and 'cannot be opened' in lines[0] and 'Bus Watchdog (100 ms' in lines[0]
    )
    assert rc == 3
    # the honest state: nothing reached the motors; their watchdog stopped them, torque still on
    assert rig.registers('torque_enable') == [1, 1]
    assert rig.registers('bus_watchdog') == [-1, -1]
    control(rig.ctl, 'reconnect')  # the cable is back
    rc, err = rig.torque_off_tool()
    assert contract_lines(err) == ['torque off confirmed: IDs 1, 2 read back Torque Enable 0'], err
    assert rc == 0
    assert rig.registers('torque_enable') == [0, 0]


def test_replug_while_running_keeps_torque_off_until_reset(rig):
    rig.start_driver()
    control(rig.ctl, 'disconnect')
    wait_for(lambda: rig.bus_status().get('state') == 'comm_fault', 10, 'driver in comm_fault', rig.spin)
    assert rig.registers('torque_enable') == [1, 1]  # unplugged: still on (watchdog-stopped)
    control(rig.ctl, 'reconnect')
    wait_for(lambda: rig.registers('torque_enable') == [0, 0], 10, 'torque off after the replug')
    n = len(rig.joints)
    wait_for(lambda: len(rig.joints) > n + 10, 10, 'joint states after the replug', rig.spin)
    end = time.monotonic() + 1.0  # 5 reconnect periods: torque stays off
    while time.monotonic() < end:
        assert rig.registers('torque_enable') == [0, 0]
        rig.spin_for(0.05)
    client = rig.node.create_client(Trigger, 'ballplate_driver/reset')
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(Trigger.Request())
    wait_for(future.done, 10, 'reset answered', rig.spin)
    assert future.result().success, future.result().message
    assert rig.registers('torque_enable') == [1, 1]
    rc, err = rig.stop_driver(signal.SIGTERM)
    assert contract_lines(err) == ['torque off confirmed: IDs 1, 2 read back Torque Enable 0'], err[-2000:]
    assert rc == 0 and rig.registers('torque_enable') == [0, 0]


ROGUE = textwrap.dedent("""
    import math, sys, time
    import rclpy
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    kind = sys.argv[1]
    rclpy.init()
    node = rclpy.create_node('rogue_publisher')
    pub = node.create_publisher(JointState, 'plate/effort_command', 10)
    while pub.get_subscription_count() == 0:
        time.sleep(0.01)
    print('ready', flush=True)
    while True:                                   # 200 Hz until killed
        msg = JointState()
        msg.name = ['plate_y']
        if kind == 'nan':
            msg.header.stamp = node.get_clock().now().to_msg()
            msg.effort = [math.nan]
        else:                                      # a 1 ns (1970) stamp and 0.5 N m
            msg.header.stamp = Time(sec=0, nanosec=1)
            msg.effort = [0.5]
        pub.publish(msg)
        time.sleep(0.005)
""")


# the good publisher's stalls on this loaded machine must not time its command out: the rogue's
# effect (0 or 149 units) is what the test looks for, not the 0.1 s command_timeout
@pytest.mark.parametrize('rig', [{'command_timeout': 0.5}], indirect=True)
@pytest.mark.parametrize('kind, counter', [('nan', 'rejected_nonfinite'), ('1970', 'rejected_stale_stamps')])
def test_rogue_publisher_beside_a_good_one_changes_no_goal_current(rig, kind, counter):
    rig.start_driver()
    rig.answer = GOOD_EFFORT
    wait_for(lambda: rig.registers('goal_current') == [0, GOOD_UNITS], 10, 'the good command applied', rig.spin)
    rogue = subprocess.Popen(
        [sys.executable, '-c', ROGUE, kind], env=rig.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        # keep answering while the rogue starts (a pause would let the good command time out)
        wait_for(lambda: select.select([rogue.stdout], [], [], 0)[0], 20, 'rogue publisher start', rig.spin)
        assert rogue.stdout.readline().strip() == 'ready', 'rogue publisher did not start'
        rig.spin_for(0.2)
        control(rig.ctl, 'writes')  # forget the writes before the rogue
        rig.spin_for(1.5)
        assert rogue.poll() is None
        writes = control(rig.ctl, 'writes')
    finally:
        rogue.kill()
        rogue.wait()
    goals = {i: goal_writes(writes[str(i)]) for i in (1, 2)}
    assert len(goals[2]) > 50, goals  # ~150 cycles at 100 Hz on a quiet machine
    assert set(goals[2]) == {GOOD_UNITS} and set(goals[1]) == {0}, goals
    wait_for(lambda: int(rig.bus_status().get(counter, 0)) > 50, 5, f'{counter} in /diagnostics', rig.spin)
    status = rig.bus_status()
    assert int(status['rejected_commands']) >= int(status[counter])
    rc, err = rig.stop_driver(signal.SIGTERM)
    assert rc == 0 and rig.registers('torque_enable') == [0, 0], err[-2000:]


def test_sigkill_of_the_driver_then_the_tool_turns_torque_off(rig):
    rig.start_driver()
    rig.driver.kill()
    rig.driver.wait(10)
    time.sleep(0.2)  # > 100 ms: the watchdog has tripped
    assert rig.registers('torque_enable') == [1, 1] and rig.registers('bus_watchdog') == [-1, -1]
    rc, err = rig.torque_off_tool()
    assert contract_lines(err) == ['torque off confirmed: IDs 1, 2 read back Torque Enable 0'], err
    assert rc == 0
    assert rig.registers('torque_enable') == [0, 0]


@pytest.mark.parametrize(
    'override, expected', [('motor_ids:=[1, 1]', 'motor_ids must be two different IDs'), ('rate:=1000.0', 'rate')]
)
def test_bad_configuration_exits_2_with_the_contract_line(tmp_path, override, expected):
    # no emulator: the bus must not be touched, the port need not exist
    done = subprocess.run(
        [
            sys.executable,
            '-m',
            'ballplate_driver.driver_node',
            '--ros-args',
            '--params-file',
            str(DRIVER_YAML),
            '-p',
            f'port:={tmp_path / "none"}',
            '-p',
            override,
        ],
        env=graph_env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    lines = contract_lines(done.stderr)
    assert len(lines) == 1, done.stderr[-2000:]
    assert lines[0].startswith('torque off NOT confirmed: bad configuration, the bus was not touched: ')
    assert expected in lines[0] and done.returncode == 2
