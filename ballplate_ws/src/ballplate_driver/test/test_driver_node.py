"""The real driver node as a process, on the emulated bus, with the real dynamixel_sdk.

DDS stays on loopback in a random domain of the test's own (set for the child and for the
in-process rclpy context that publishes commands and listens)."""

import math
import os
import random
import signal
import subprocess
import sys
import time

import pytest

# the imports below come after importorskip on purpose (E402): without rclpy the module is skipped
rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from ballplate_common.testing import loopback_env  # noqa: E402
from ballplate_common.testing import wait_for as _wait_for  # noqa: E402
from ballplate_driver.emulator import EmulatedBus  # noqa: E402

pytestmark = pytest.mark.integration
TICK = 2 * math.pi / 4096


def wait_for(predicate, timeout=5.0, spin=None):
    return _wait_for(predicate, timeout, 'condition', spin)


class Harness:
    def __init__(self, tmp_path, **params):
        self.domain = random.randint(120, 230)
        self.emu = EmulatedBus((1, 2), link_path=str(tmp_path / 'ttyXM430')).start()
        for motor in self.emu.motors.values():
            motor.couple()  # positions set by the test
            motor.set_position_ticks(2048)
        env = loopback_env(ROS_DOMAIN_ID=str(self.domain), PYTHONUNBUFFERED='1')
        args = [
            sys.executable,
            '-m',
            'ballplate_driver.driver_node',
            '--ros-args',
            '-p',
            f'port:={self.emu.port}',
            '-p',
            'diagnostics_period:=0.2',
            '-p',
            'reconnect_period:=0.2',
            # the SDK's own 16 ms allowance: the emulator thread shares this process's GIL
            '-p',
            'usb_latency_ms:=16.0',
        ]
        for key, value in params.items():
            args += ['-p', f'{key}:={value}']
        self.proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=self.domain)
        self.node = rclpy.create_node('driver_test', context=self.ctx)
        self.pub = self.node.create_publisher(JointState, 'plate/effort_command', 10)
        self.joints, self.diags = [], []
        self.answer = None  # (joint, effort) answered to every joint state, as a controller does
        self.node.create_subscription(JointState, 'plate/joint_states', self._on_joints, qos_profile_sensor_data)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.diags.append, 10)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        # start-up ends with torque on, then the watchdog armed: wait for both (no race)
        wait_for(
            lambda: all(m.get('torque_enable') == 1 and m.get('bus_watchdog') != 0 for m in self.emu.motors.values()),
            10.0,
        )
        wait_for(lambda: self.pub.get_subscription_count() > 0, 10.0)  # discovery done
        # ... and the driver itself says so: the registers are set before the last write's reply
        # is back, and a test that unplugged the port in between (seen in CI) failed the first
        # start-up, which the driver retries as a first start-up, not a fault of a running rig
        wait_for(lambda: self.bus_status().get('state') == 'running', 10.0, spin=self.spin)

    def spin(self):
        self.executor.spin_once(timeout_sec=0.01)

    def bus_status(self):
        """The driver's last 'bus' diagnostic, as a dict of its values."""
        for array in reversed(self.diags):
            for s in array.status:
                if s.name == 'ballplate_driver: bus':
                    return {kv.key: kv.value for kv in s.values}
        return {}

    def _on_joints(self, msg):
        """As a controller does: answer each joint state at once, with its stamp."""
        self.joints.append(msg)
        if self.answer is not None:
            cmd = JointState()
            cmd.header.stamp = msg.header.stamp
            cmd.name, cmd.effort = [self.answer[0]], [self.answer[1]]
            self.pub.publish(cmd)

    def hold_until(self, joint, effort, predicate, timeout=3.0):
        """Answer every joint state with this command until ``predicate()`` holds, then 0.1 s more."""
        end = time.monotonic() + timeout
        self.answer = (joint, effort)
        while not predicate():
            if time.monotonic() > end:
                self.answer = None
                raise AssertionError(f'commanding {joint}={effort}: condition not met in {timeout} s')
            self.spin()
        self.hold(joint, effort, 0.1)

    def hold(self, joint, effort, seconds):
        """Answer every joint state with this command for ``seconds``, then stop commanding."""
        end = time.monotonic() + seconds
        self.answer = (joint, effort)
        while time.monotonic() < end:
            self.spin()
        self.answer = None

    def stop(self, sig=signal.SIGTERM):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def close(self):
        self.stop(signal.SIGKILL)
        print('--- driver output ---\n' + (self.proc.stdout.read() if self.proc.stdout else ''))
        self.node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.ctx)
        self.emu.stop()

    def torque(self):
        return [self.emu.motor(i).get('torque_enable') for i in (1, 2)]


@pytest.fixture
def harness(tmp_path):
    h = Harness(tmp_path)
    yield h
    h.close()


def test_start_up_commands_joint_states_safety_and_sigterm(harness):
    h, emu = harness, harness.emu
    for dxl_id in (1, 2):
        m = emu.motor(dxl_id)
        assert (
            m.get('operating_mode'),
            m.get('current_limit'),
            m.get('bus_watchdog'),
            m.get('goal_current'),
            m.get('return_delay_time'),
        ) == (0, 371, 5, 0, 0)
    # joint states are the emulated positions through the linkage (d/l = 0.4)
    emu.motor(1).set_position_ticks(2048 + 100)
    emu.motor(2).set_position_ticks(2048 - 50)
    msg = wait_for(
        lambda: next((m for m in reversed(h.joints) if abs(m.position[0] - 0.4 * 100 * TICK) < 1e-9), None), spin=h.spin
    )
    assert list(msg.name) == ['plate_x', 'plate_y'] and msg.header.frame_id == 'plate'
    assert msg.position[1] == pytest.approx(-0.4 * 50 * TICK)
    # 0.1 N m on plate_y: 0.04/(cos(theta_m = -50 ticks) cos(plate_x)) N m -> 103 units
    tau_m = 0.04 / (math.cos(50 * TICK) * math.cos(0.4 * 100 * TICK))
    expected = round((tau_m + 0.32) / 1.3 / 2.69e-3)
    assert expected == 103
    h.hold_until('plate_y', 0.1, lambda: emu.motor(2).get('goal_current') != 0)
    assert emu.motor(2).get('goal_current') == expected and emu.motor(1).get('goal_current') == 0
    # stale: commands stop -> zero within command_timeout (0.1 s) + a cycle
    time.sleep(0.3)
    assert emu.motor(2).get('goal_current') == 0
    # NaN: refused and counted; the last good command stays only until command_timeout (NaNs renew nothing)
    h.hold_until('plate_y', 0.1, lambda: emu.motor(2).get('goal_current') == 103)
    h.hold('plate_y', float('nan'), 0.2)
    assert emu.motor(2).get('goal_current') == 0
    # beyond the angle limit (0.25 rad plate = 0.625 rad motor): zero current on that joint
    emu.motor(1).set_position_ticks(2048 + 0.7 / TICK)
    h.hold('plate_x', 0.1, 0.3)
    assert emu.motor(1).get('goal_current') == 0
    # diagnostics carry round trip, error counts, temperature
    wait_for(lambda: h.diags, spin=h.spin)
    status = {s.name: {kv.key: kv.value for kv in s.values} for s in h.diags[-1].status}
    assert float(status['ballplate_driver: bus']['round_trip_p50_ms']) > 0
    assert 'bus_errors' in status['ballplate_driver: bus']
    assert status['ballplate_driver: motor 1 (plate_x)']['temperature_c'] == '35'
    assert h.torque() == [1, 1]
    assert h.stop(signal.SIGTERM) == 0
    assert h.torque() == [0, 0]


def test_hardware_error_turns_torque_off_until_reset(harness):
    h, emu = harness, harness.emu
    emu.motor(2).inject_hardware_error(0x20)  # overload on the plate_y motor
    wait_for(lambda: emu.motor(1).get('torque_enable') == 0)  # the driver turns the healthy one off too
    time.sleep(0.3)
    assert h.torque() == [0, 0]  # no restart on its own
    client = h.node.create_client(Trigger, 'ballplate_driver/reset')
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    wait_for(future.done, spin=h.spin)
    assert future.result().success, future.result().message
    assert emu.motor(2).reboots == 1 and h.torque() == [1, 1]
    assert h.stop(signal.SIGINT) == 0
    assert h.torque() == [0, 0]


def test_watchdog_trips_when_the_driver_stalls(harness):
    h, emu = harness, harness.emu
    h.hold_until('plate_y', 0.1, lambda: emu.motor(2).get('goal_current') == 103)
    os.kill(h.proc.pid, signal.SIGSTOP)
    try:
        time.sleep(0.4)  # > 100 ms watchdog
        assert emu.motor(2).get('bus_watchdog') == -1
        assert emu.motor(2).goal_current_a() == 0.0  # the motor stopped itself
    finally:
        os.kill(h.proc.pid, signal.SIGCONT)
    wait_for(lambda: all(emu.motor(i).get('bus_watchdog') == 5 for i in (1, 2)))  # cleared, re-armed
    assert h.stop() == 0
    assert h.torque() == [0, 0]


def test_port_disappears_then_driver_reconnects_with_torque_off_until_reset(harness):
    h, emu = harness, harness.emu
    emu.disconnect()
    time.sleep(0.5)
    emu.reconnect()
    wait_for(
        lambda: h.bus_status().get('state') == 'standby' and h.bus_status().get('reconnects') == '1', 5.0, spin=h.spin
    )
    assert h.torque() == [0, 0]  # back on the bus, torque off read back, not on again
    n = len(h.joints)
    wait_for(lambda: len(h.joints) > n + 5, spin=h.spin)  # joint states flow in standby
    client = h.node.create_client(Trigger, 'ballplate_driver/reset')
    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    wait_for(future.done, spin=h.spin)
    assert future.result().success, future.result().message
    assert h.torque() == [1, 1]
    assert h.stop() == 0
    assert h.torque() == [0, 0]
