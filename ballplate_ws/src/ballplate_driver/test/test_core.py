"""DriverCore without ROS or a serial port: conversions against hand computations, safety
decisions and the state machine against a scripted fake bus."""
import math

import pytest

from ballplate_common.actuation import Actuation
from ballplate_driver import control_table as ct
from ballplate_driver.bus import BusError, Feedback, HardwareFault
from ballplate_driver.core import (COMM_FAULT, DISCONNECTED, HARDWARE_FAULT, RUNNING, STOPPED, Conversions,
                                   DriverConfig, DriverCore)


class FakeBus:
    motor_ids = (1, 2)

    def __init__(self):
        self.is_open = False
        self.positions = {1: 2048, 2: 2048}
        self.currents = {1: 0, 2: 0}
        self.errors = {1: 0, 2: 0}
        self.fail_reads = 0
        self.fail_open = False
        self.watchdog = {1: 5, 2: 5}
        self.hw_status = {1: 0, 2: 0}
        self.calls = []
        self.written = []

    def open(self):
        if self.fail_open:
            raise BusError('no such port')
        self.is_open = True
        self.calls.append('open')

    def close(self):
        self.is_open = False
        self.calls.append('close')

    def start_up(self, limit, wd, delay, model=None):
        self.calls.append(('start_up', limit, wd, delay))
        bad = {i: e for i, e in self.hw_status.items() if e}
        if bad:
            raise HardwareFault(bad)
        return {1: 0, 2: 0}

    def read_feedback(self):
        if self.fail_reads:
            self.fail_reads -= 1
            raise BusError('timeout')
        return {i: Feedback(i, self.errors[i], self.currents[i], 0, self.positions[i], 120, 35) for i in (1, 2)}

    def write_goal_currents(self, units):
        self.written.append(dict(units))

    def read(self, dxl_id, name):
        return {'bus_watchdog': self.watchdog, 'hardware_error_status': self.hw_status}[name][dxl_id]

    def reboot(self, dxl_id):
        self.calls.append(('reboot', dxl_id))
        self.hw_status[dxl_id] = 0
        self.errors[dxl_id] = 0

    def rearm_watchdog(self, units):
        self.calls.append(('rearm', units))
        self.watchdog = {1: units, 2: units}

    def torque_off(self, attempts=2):
        self.calls.append('torque_off')
        return []


def running_core(**kwargs):
    bus = FakeBus()
    core = DriverCore(DriverConfig(**kwargs), bus)
    core.cycle(0.0)
    assert core.state == RUNNING
    return core, bus


# ------------------------------------------------------------------ conversions
def test_hand_computed_goal_current():
    # 0.1 N m plate torque at zero angles -> motor torque (d/l) 0.1 = 0.04 N m
    # -> eq. 53 inverted: (0.04 + 0.32)/1.3 = 0.27692 A -> /2.69 mA = 102.9 -> 103 units
    conv = Conversions(DriverConfig())
    assert conv.goal_units(0.1, 1, (0.0, 0.0)) == 103
    assert conv.goal_units(-0.1, 1, (0.0, 0.0)) == -103
    assert conv.goal_units(0.0, 0, (0.0, 0.0)) == 0
    flipped = Conversions(DriverConfig(mounting_signs=(1, -1)))
    assert flipped.goal_units(0.1, 1, (0.0, 0.0)) == -103


def test_goal_current_uses_both_cosines_and_the_clamp():
    conv = Conversions(DriverConfig())
    # motor of plate_y at theta_m = 0.5 rad, plate_x motor at 0.25 rad -> cross plate angle 0.1 rad
    tau_m = 0.4 * 0.2 / (math.cos(0.5) * math.cos(0.1))
    expected = round((tau_m + 0.32) / 1.3 / 2.69e-3)
    assert conv.goal_units(0.2, 1, (0.25, 0.5)) == expected
    # current limit 1.0 A -> 371 units
    assert conv.goal_units(50.0, 0, (0.0, 0.0)) == 371
    assert conv.goal_units(-50.0, 0, (0.0, 0.0)) == -371


def test_joint_sample_through_the_linkage():
    conv = Conversions(DriverConfig(mounting_signs=(1, -1), zero_offsets=(2048, 2000)))
    fb = [Feedback(1, 0, 0, 10, 2048 + 512, 120, 35), Feedback(2, 0, 200, -10, 2000 - 256, 120, 35)]
    s = conv.joint_sample(fb)
    # 512 ticks = pi/4 motor -> 0.4 pi/4 plate; motor 2: sign -1, -256 ticks = +pi/8 motor
    assert s.names == ('plate_x', 'plate_y')
    assert s.position[0] == pytest.approx(0.4 * math.pi / 4)
    assert s.position[1] == pytest.approx(0.4 * math.pi / 8)
    v_unit = 0.229 * 2 * math.pi / 60
    assert s.velocity == pytest.approx((0.4 * 10 * v_unit, 0.4 * 10 * v_unit))
    assert s.effort[0] == 0.0
    # 200 units = 0.538 A with sign -1 -> -0.538 A -> tau_m = -(1.3*0.538 - 0.32)
    tau_m = -(1.3 * 0.538 - 0.32)
    assert s.effort[1] == pytest.approx(tau_m * math.cos(math.pi / 8) * math.cos(0.4 * math.pi / 4) / 0.4)


def test_unit_helpers():
    assert ct.ticks_to_rad(3072) == pytest.approx(math.pi / 2)
    assert ct.rad_to_ticks(-math.pi / 2) == 1024
    assert ct.watchdog_units(0.1) == 5 and ct.watchdog_units(0.001) == 1
    with pytest.raises(ValueError):
        ct.watchdog_units(3.0)
    assert ct.FEEDBACK_START == 126 and ct.FEEDBACK_LENGTH == 21
    assert ct.describe_hardware_error(0x24) == 'overheating error, overload error'


@pytest.mark.parametrize('kwargs', [
    dict(motor_ids=(1, 1)), dict(mounting_signs=(1, 0)), dict(zero_offsets=(4096, 0)),
    dict(angle_limits=(0.7, 0.2)),    # 0.7/0.4 rad > pi/2 at the motor
    dict(command_timeout=float('nan')), dict(bus_watchdog=0.005), dict(rate=0.0),
    dict(actuation=Actuation(current_limit=4.0)),
])
def test_bad_config_is_refused(kwargs):
    with pytest.raises(ValueError):
        DriverConfig(**kwargs)


# ------------------------------------------------------------------ safety
def test_fresh_command_is_applied_stale_one_zeroed():
    core, bus = running_core()
    core.set_command('plate_y', 0.1, 0.0)
    core.cycle(0.01)
    assert bus.written[-1] == {1: 0, 2: 103}
    core.cycle(0.2)   # 0.2 s old > command_timeout 0.1 s
    assert bus.written[-1] == {1: 0, 2: 0}
    assert 'stale' in core.joint_flags['plate_y']


def test_nonfinite_and_unknown_commands_are_refused_and_void_the_last():
    core, bus = running_core()
    core.set_command('plate_x', 0.1, 0.0)
    with pytest.raises(ValueError):
        core.set_command('plate_x', float('nan'), 0.0)
    with pytest.raises(ValueError):
        core.set_command('plate_x', float('inf'), 0.0)
    with pytest.raises(ValueError):
        core.set_command('plate_z', 0.1, 0.0)
    core.cycle(0.01)
    assert bus.written[-1] == {1: 0, 2: 0}
    assert core.counts['rejected_commands'] == 2 and core.counts['unknown_joints'] == 1


def test_angle_beyond_limit_zeroes_that_joint_only():
    core, bus = running_core()
    # plate_x motor at +0.7 rad -> plate 0.28 rad > 0.25
    bus.positions[1] = ct.rad_to_ticks(0.7)
    core.set_command('plate_x', 0.1, 0.0)
    core.set_command('plate_y', 0.1, 0.0)
    core.cycle(0.01)
    core.cycle(0.02)
    assert bus.written[-1][1] == 0 and bus.written[-1][2] != 0
    assert 'beyond limit' in core.joint_flags['plate_x']


# ------------------------------------------------------------------ state machine
def test_bounded_retries_then_comm_fault_then_reconnect():
    core, bus = running_core(max_consecutive_errors=3, reconnect_period=1.0)
    bus.fail_reads = 2
    core.cycle(0.01)
    core.cycle(0.02)
    assert core.state == RUNNING
    core.cycle(0.03)          # a success resets the count
    bus.fail_reads = 3
    for k in range(3):
        core.cycle(0.04 + 0.01 * k)
    assert core.state == COMM_FAULT
    assert 'torque_off' in bus.calls and not bus.is_open
    bus.fail_open = True
    core.cycle(0.5)           # too early to retry
    core.cycle(1.2)           # retry fails: port still missing
    assert core.state == COMM_FAULT
    bus.fail_open = False
    core.cycle(1.5)           # too early after the failed attempt at 1.2
    assert core.state == COMM_FAULT
    core.cycle(2.3)
    assert core.state == RUNNING and core.counts['reconnects'] == 1


def test_hardware_alert_latches_until_reset():
    core, bus = running_core()
    bus.errors[2] = 0x80
    bus.hw_status[2] = 0x20
    core.set_command('plate_y', 0.1, 0.0)
    core.cycle(0.01)
    assert core.state == HARDWARE_FAULT and core.hardware_errors == {2: 0x20}
    assert 'torque_off' in bus.calls
    n_written = len(bus.written)
    sample = core.cycle(0.02)
    assert sample is not None and len(bus.written) == n_written   # still reading, never writing
    diag = {d.name: d for d in core.diagnostics(0.02)}
    assert diag['ballplate_driver: motor 2 (plate_y)'].level == 2
    assert 'overload' in diag['ballplate_driver: motor 2 (plate_y)'].message
    ok, _ = core.reset(0.03)
    assert ok and core.state == RUNNING and ('reboot', 2) in bus.calls
    core.cycle(0.04)
    assert bus.written[-1] == {1: 0, 2: 0}    # the pre-fault command did not survive the reset


def test_fault_at_start_up_refuses_torque_on():
    bus = FakeBus()
    bus.hw_status[1] = 0x04
    core = DriverCore(DriverConfig(), bus)
    core.cycle(0.0)
    assert core.state == HARDWARE_FAULT and 'overheating' in core.state_reason


def test_watchdog_expiry_after_a_stall_is_cleared_and_rearmed():
    core, bus = running_core(bus_watchdog=0.1)
    core.cycle(0.01)
    bus.watchdog = {1: -1, 2: -1}
    core.cycle(0.5)           # gap 0.49 s > 0.1 s: check at once
    assert ('rearm', 5) in bus.calls and core.counts['watchdog_trips'] == 1
    assert any('watchdog expired' in text for _, text in core.drain_log())


def test_shutdown_zeroes_and_turns_torque_off():
    core, bus = running_core()
    core.shutdown()
    assert bus.written[-1] == {1: 0, 2: 0} and 'torque_off' in bus.calls and core.state == STOPPED
    assert core.cycle(1.0) is None


def test_first_start_up_failure_stays_disconnected():
    bus = FakeBus()
    bus.fail_open = True
    core = DriverCore(DriverConfig(), bus)
    core.cycle(0.0)
    assert core.state == DISCONNECTED and 'no such port' in core.state_reason
