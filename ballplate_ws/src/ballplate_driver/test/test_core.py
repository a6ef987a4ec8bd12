"""DriverCore without ROS or a serial port: conversions against hand computations, safety
decisions and the state machine against a scripted fake bus."""

import math

import pytest

from ballplate_common.actuation import Actuation
from ballplate_driver import control_table as ct
from ballplate_driver.bus import BusError, Feedback, HardwareFault
from ballplate_driver.core import (
    COMM_FAULT,
    DISCONNECTED,
    HARDWARE_FAULT,
    RUNNING,
    STANDBY,
    STOPPED,
    CommandRejected,
    Conversions,
    DriverConfig,
    DriverCore,
    stamp_verdict,
)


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
        self.torque = {1: 0, 2: 0}  # Torque Enable(64) as the motors hold it
        self.unreachable = set()  # IDs that answer nothing (cable cut behind the adapter)
        self.stuck_on = set()  # IDs that ignore Torque Enable 0 (a fake, to see it read back)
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
        self.torque = {1: 1, 2: 1}
        return {1: 0, 2: 0}

    def read_feedback(self):
        if self.fail_reads:
            self.fail_reads -= 1
            raise BusError('timeout')
        return {i: Feedback(i, self.errors[i], self.currents[i], 0, self.positions[i], 120, 35) for i in (1, 2)}

    def write_goal_currents(self, units):
        if not self.is_open:
            raise BusError('port is not open')
        self.written.append(dict(units))

    def read(self, dxl_id, name):
        if not self.is_open:
            raise BusError('port is not open')
        if dxl_id in self.unreachable:
            raise BusError(f'read {name} from ID {dxl_id}: There is no status packet!')
        return {'bus_watchdog': self.watchdog, 'hardware_error_status': self.hw_status, 'torque_enable': self.torque}[
            name
        ][dxl_id]

    def reboot(self, dxl_id):
        self.calls.append(('reboot', dxl_id))
        self.hw_status[dxl_id] = 0
        self.errors[dxl_id] = 0

    def rearm_watchdog(self, units):
        self.calls.append(('rearm', units))
        self.watchdog = {1: units, 2: units}

    def torque_off(self, attempts=2):
        self.calls.append('torque_off')
        failures = []
        for i in self.motor_ids:
            if not self.is_open or i in self.unreachable:
                failures.append(f'ID {i}: no reply')
            elif i not in self.stuck_on:
                self.torque[i] = 0
        return failures


def running_core(**kwargs):
    bus = FakeBus()
    core = DriverCore(DriverConfig(**kwargs), bus)
    core.cycle(0.0)
    assert core.state == RUNNING
    core.note_published(0)
    return core, bus


def command(core, joint, effort, now):
    """A controller's command: it answers the latest joint state the driver published."""
    core.set_command(joint, effort, now, core._published[-1])


def publish(core, now):
    """The node publishes each cycle's sample stamped with its time (here the monotonic time)."""
    core.note_published(int(round(now * 1e9)))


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


@pytest.mark.parametrize(
    'kwargs',
    [
        dict(motor_ids=(1, 1)),
        dict(mounting_signs=(1, 0)),
        dict(zero_offsets=(4096, 0)),
        dict(angle_limits=(0.7, 0.2)),  # 0.7/0.4 rad > pi/2 at the motor
        dict(command_timeout=float('nan')),
        dict(bus_watchdog=0.005),
        dict(rate=0.0),
        dict(actuation=Actuation(current_limit=4.0)),
    ],
)
def test_bad_config_is_refused(kwargs):
    with pytest.raises(ValueError):
        DriverConfig(**kwargs)


# ------------------------------------------------------------------ safety
def test_fresh_command_is_applied_stale_one_zeroed():
    core, bus = running_core()
    command(core, 'plate_y', 0.1, 0.0)
    core.cycle(0.01)
    assert bus.written[-1] == {1: 0, 2: 103}
    core.cycle(0.2)  # 0.2 s old > command_timeout 0.1 s
    assert bus.written[-1] == {1: 0, 2: 0}
    assert 'stale' in core.joint_flags['plate_y']


def test_nonfinite_and_unknown_commands_are_refused_and_the_last_good_one_stays():
    core, bus = running_core()
    command(core, 'plate_y', 0.1, 0.0)
    for bad in (float('nan'), float('inf'), -float('inf')):
        with pytest.raises(CommandRejected) as info:
            command(core, 'plate_y', bad, 0.01)
        assert info.value.kind == 'nonfinite'
    with pytest.raises(CommandRejected):
        command(core, 'plate_z', 0.1, 0.0)
    core.cycle(0.05)
    assert bus.written[-1] == {1: 0, 2: 103}  # 0.1 N m, as the hand computation above
    assert core.counts['rejected_commands'] == 3 and core.counts['rejected_nonfinite'] == 3
    assert core.counts['unknown_joints'] == 1
    core.cycle(0.15)  # the good command was received at 0: 0.15 s > command_timeout, NaNs renew nothing
    assert bus.written[-1] == {1: 0, 2: 0} and 'stale' in core.joint_flags['plate_y']


def test_stamp_window_by_hand():
    # samples published at 1.000 s and 1.010 s, 100 Hz: [1.000, 1.020) s is accepted
    published, period = [1_000_000_000, 1_010_000_000], 10_000_000
    assert stamp_verdict(1_000_000_000, published, period) is None  # the one before
    assert stamp_verdict(1_010_000_000, published, period) is None  # the current sample
    assert stamp_verdict(1_019_999_999, published, period) is None  # within the current period
    assert stamp_verdict(999_999_999, published, period) == 'stale_stamp'
    assert stamp_verdict(1, published, period) == 'stale_stamp'  # 1970
    assert stamp_verdict(1_020_000_000, published, period) == 'future_stamp'
    assert stamp_verdict(1_000_000_000, [], period) == 'no_sample'


def test_commands_outside_the_window_are_rejected_counted_and_change_nothing():
    core, bus = running_core()
    for k in (1, 2):
        core.cycle(0.01 * k)
        publish(core, 0.01 * k)  # samples at 0.01 s and 0.02 s; window [0.01, 0.03) s
    command(core, 'plate_y', 0.1, 0.02)
    with pytest.raises(CommandRejected, match=r'stamped 0\.000000001 s.*window \[0\.010000, 0\.030000\) s'):
        core.set_command('plate_y', 0.5, 0.02, 1)  # the 1970 stamp, 0.5 N m
    with pytest.raises(CommandRejected) as info:
        core.set_command('plate_y', 0.5, 0.02, 30_000_000)  # a sample not yet taken
    assert info.value.kind == 'future_stamp'
    with pytest.raises(CommandRejected):
        core.set_command('plate_y', 0.5, 0.02, 9_999_999)  # older than the one before
    core.set_command('plate_x', 0.1, 0.02, 10_000_000)  # one period late: accepted
    core.cycle(0.03)
    assert bus.written[-1] == {1: 103, 2: 103}
    assert core.counts['rejected_stale_stamps'] == 2 and core.counts['rejected_future_stamps'] == 1
    assert core.counts['rejected_commands'] == 3
    fresh = DriverCore(DriverConfig(), FakeBus())
    with pytest.raises(CommandRejected) as info:
        fresh.set_command('plate_x', 0.1, 0.0, 0)
    assert info.value.kind == 'no_sample'


def test_angle_beyond_limit_zeroes_that_joint_only():
    core, bus = running_core()
    # plate_x motor at +0.7 rad -> plate 0.28 rad > 0.25
    bus.positions[1] = ct.rad_to_ticks(0.7)
    command(core, 'plate_x', 0.1, 0.0)
    command(core, 'plate_y', 0.1, 0.0)
    core.cycle(0.01)
    core.cycle(0.02)
    assert bus.written[-1][1] == 0 and bus.written[-1][2] != 0
    assert 'beyond limit' in core.joint_flags['plate_x']


# ------------------------------------------------------------------ state machine
def start_ups(bus):
    return sum(1 for c in bus.calls if isinstance(c, tuple) and c[0] == 'start_up')


def test_bounded_retries_then_comm_fault_then_reconnect_with_torque_off():
    core, bus = running_core(max_consecutive_errors=3, reconnect_period=1.0)
    bus.fail_reads = 2
    core.cycle(0.01)
    core.cycle(0.02)
    assert core.state == RUNNING
    core.cycle(0.03)  # a success resets the count
    # the adapter is unplugged: nothing answers and the port cannot be reopened
    bus.fail_reads, bus.unreachable, bus.fail_open = 3, {1, 2}, True
    for k in range(3):
        core.cycle(0.04 + 0.01 * k)
    assert core.state == COMM_FAULT and not bus.is_open
    assert not core.last_torque_off.confirmed and 'torque off NOT confirmed' in core.state_reason
    assert bus.torque == {1: 1, 2: 1}  # what the motors really hold: nothing claims otherwise
    core.cycle(0.5)  # too early to retry
    core.cycle(1.2)  # retry fails: port still missing
    assert core.state == COMM_FAULT
    bus.fail_open, bus.unreachable = False, set()
    core.cycle(1.5)  # too early after the failed attempt at 1.2
    assert core.state == COMM_FAULT
    before = start_ups(bus)
    sample = core.cycle(2.3)  # the port is back: torque off, read back, joint states again
    assert core.state == STANDBY and core.counts['reconnects'] == 1 and sample is not None
    assert bus.torque == {1: 0, 2: 0} and core.last_torque_off.confirmed
    # torque does not come back by itself: no start-up, no goal current, however long
    n_written = len(bus.written)
    for k in range(1, 301):
        publish(core, 2.3 + 0.01 * (k - 1))
        command(core, 'plate_y', 0.1, 2.3 + 0.01 * k)
        assert core.cycle(2.3 + 0.01 * k) is not None
    assert core.state == STANDBY and start_ups(bus) == before and len(bus.written) == n_written
    assert bus.torque == {1: 0, 2: 0}
    ok, message = core.reset(5.4)
    assert ok and core.state == RUNNING and start_ups(bus) == before + 1 and bus.torque == {1: 1, 2: 1}


def test_bus_errors_with_the_motors_still_answering_go_to_standby_at_once():
    core, bus = running_core(max_consecutive_errors=2)
    bus.fail_reads = 2  # e.g. corrupted sync reads; single reads still work
    core.cycle(0.01)
    core.cycle(0.02)
    assert core.state == STANDBY and bus.torque == {1: 0, 2: 0}
    assert 'torque off confirmed: IDs 1, 2 read back Torque Enable 0' in core.state_reason


def test_hardware_alert_latches_until_reset():
    core, bus = running_core()
    bus.errors[2] = 0x80
    bus.hw_status[2] = 0x20
    command(core, 'plate_y', 0.1, 0.0)
    core.cycle(0.01)
    assert core.state == HARDWARE_FAULT and core.hardware_errors == {2: 0x20}
    assert 'torque_off' in bus.calls
    n_written = len(bus.written)
    sample = core.cycle(0.02)
    assert sample is not None and len(bus.written) == n_written  # still reading, never writing
    diag = {d.name: d for d in core.diagnostics(0.02)}
    assert diag['ballplate_driver: motor 2 (plate_y)'].level == 2
    assert 'overload' in diag['ballplate_driver: motor 2 (plate_y)'].message
    ok, _ = core.reset(0.03)
    assert ok and core.state == RUNNING and ('reboot', 2) in bus.calls
    core.cycle(0.04)
    assert bus.written[-1] == {1: 0, 2: 0}  # the pre-fault command did not survive the reset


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
    core.cycle(0.5)  # gap 0.49 s > 0.1 s: check at once
    assert ('rearm', 5) in bus.calls and core.counts['watchdog_trips'] == 1
    assert any('watchdog expired' in text for _, text in core.drain_log())


def test_shutdown_confirms_torque_off_by_read_back():
    core, bus = running_core()
    report = core.shutdown()
    assert bus.written[-1] == {1: 0, 2: 0} and 'torque_off' in bus.calls and core.state == STOPPED
    assert report.read_back == {1: 0, 2: 0} and report.confirmed
    assert core.shutdown_line() == 'torque off confirmed: IDs 1, 2 read back Torque Enable 0'
    assert core.exit_code() == 0 and core.exit_code(failed=True) == 1
    assert core.cycle(1.0) is None


def test_shutdown_after_an_unplug_is_not_confirmed():
    # the case: the port closed after a comm fault, the motors still torque-on
    core, bus = running_core(max_consecutive_errors=1)
    bus.fail_reads, bus.unreachable, bus.fail_open = 1, {1, 2}, True
    core.cycle(0.01)
    assert core.state == COMM_FAULT and not bus.is_open
    core.shutdown()
    line = core.shutdown_line()
    assert line.startswith('torque off NOT confirmed: ')
    assert 'IDs 1, 2 unknown: port /dev/ttyUSB0 cannot be opened (no such port)' in line
    assert 'Bus Watchdog (100 ms, armed at start-up)' in line and 'leaves Torque Enable 1' in line
    assert core.exit_code() == 3 and bus.torque == {1: 1, 2: 1}


def test_shutdown_reopens_the_port_and_names_a_motor_that_stays_on():
    core, bus = running_core(max_consecutive_errors=1)
    bus.fail_reads, bus.fail_open = 1, True
    bus.unreachable = {1, 2}
    core.cycle(0.01)
    assert core.state == COMM_FAULT and not bus.is_open
    bus.fail_open, bus.unreachable = False, set()  # the port came back before the stop
    bus.stuck_on = {2}
    core.shutdown()
    assert core.last_torque_off.read_back == {1: 0, 2: 1}
    assert core.shutdown_line().startswith(
        'torque off NOT confirmed: ID 1 read back Torque Enable 0; ID 2 read back Torque Enable 1 (torque still ON)'
    )
    assert core.exit_code() == 3


def test_confirmed_off_but_not_running_at_the_stop_exits_1():
    core, bus = running_core(max_consecutive_errors=1)
    bus.fail_reads = 1
    core.cycle(0.01)
    assert core.state == STANDBY
    core.shutdown()
    assert core.last_torque_off.confirmed and core.state_at_stop == STANDBY and core.exit_code() == 1


def test_never_connected_driver_cannot_confirm():
    bus = FakeBus()
    bus.fail_open = True
    core = DriverCore(DriverConfig(), bus)
    core.cycle(0.0)
    core.shutdown()
    assert core.exit_code() == 3
    assert 'no Bus Watchdog was armed by this driver' in core.shutdown_line()


def test_first_start_up_failure_stays_disconnected():
    bus = FakeBus()
    bus.fail_open = True
    core = DriverCore(DriverConfig(), bus)
    core.cycle(0.0)
    assert core.state == DISCONNECTED and 'no such port' in core.state_reason


def test_a_torque_enable_other_than_0_or_1_is_no_confirmation():
    core, bus = running_core()
    bus.stuck_on, bus.torque[1] = {1}, 155  # a reply that is not Torque Enable (a late packet)
    report = core.shutdown()
    assert report.read_back[1] == 'implausible reply: Torque Enable 155' and not report.confirmed
    assert core.exit_code() == 3
