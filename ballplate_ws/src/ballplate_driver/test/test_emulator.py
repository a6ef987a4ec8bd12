"""The emulated XM430 bus through the real dynamixel_sdk on a pty, and DriverCore + DynamixelBus
on it (no ROS). Expected values come from the e-Manual's rules and hand computations."""

import math
import termios
import time

import dynamixel_sdk as sdk
import pytest

from ballplate_common.actuation import Actuation
from ballplate_driver import control_table as ct
from ballplate_driver.bus import DynamixelBus
from ballplate_driver.core import COMM_FAULT, HARDWARE_FAULT, RUNNING, STANDBY, DriverConfig, DriverCore
from ballplate_driver.emulator import EmulatedBus, EmulatedMotor


@pytest.fixture
def emu(tmp_path):
    bus = EmulatedBus((1, 2), link_path=str(tmp_path / 'ttyXM430')).start()
    yield bus
    bus.stop()


@pytest.fixture
def sdk_port(emu, monkeypatch):
    # The SDK waits 2 x 16 ms (LATENCY_TIMER, a USB adapter's) + 2 ms for a reply; the emulator's
    # thread on a loaded 2-core machine sometimes answers later, which read as a timeout and a 0
    # (seen in CI). 100 ms keeps a missing reply a timeout, only later.
    monkeypatch.setattr(sdk.port_handler, 'LATENCY_TIMER', 100)
    port = sdk.PortHandler(emu.port)
    assert port.openPort() and port.setBaudRate(1_000_000)
    yield port, sdk.PacketHandler(2.0)
    port.closePort()


def test_ping_reports_the_xm430_w210_model(sdk_port):
    port, ph = sdk_port
    assert ph.ping(port, 1) == (1030, sdk.COMM_SUCCESS, 0)
    assert ph.ping(port, 7)[1] == sdk.COMM_RX_TIMEOUT


def test_access_rules(sdk_port, emu):
    port, ph = sdk_port
    assert ph.write1ByteTxRx(port, 1, 146, 20) == (sdk.COMM_SUCCESS, 7)  # read-only temperature
    assert ph.write1ByteTxRx(port, 1, 64, 1) == (sdk.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, 11, 0) == (sdk.COMM_SUCCESS, 7)  # EEPROM locked, torque on
    assert ph.write2ByteTxRx(port, 1, 38, 500) == (sdk.COMM_SUCCESS, 7)
    assert ph.write1ByteTxRx(port, 1, 64, 0) == (sdk.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, 11, 0) == (sdk.COMM_SUCCESS, 0)
    # switching the mode resets Goal Current to Current Limit (1193 factory)
    assert ph.read2ByteTxRx(port, 1, 102)[0] == 1193
    assert ph.write2ByteTxRx(port, 1, 38, 300) == (sdk.COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 1, 102, 301)[1] == 6  # beyond Current Limit
    assert ph.write1ByteTxRx(port, 1, 98, 200)[1] == 4  # watchdog range 0..127
    assert ph.write1ByteTxRx(port, 1, 102, 0)[1] == 5  # half of a 2-byte entry
    assert ph.read2ByteTxRx(port, 1, 38)[0] == 300


def test_watchdog_expiry_stops_the_motor_and_locks_goal_values(sdk_port, emu):
    port, ph = sdk_port
    for addr, size, value in ((11, 1, 0), (102, 2, 50), (64, 1, 1), (98, 1, 2)):  # 2 x 20 ms
        assert (ph.write1ByteTxRx if size == 1 else ph.write2ByteTxRx)(port, 1, addr, value)[1] == 0
    assert emu.motor(1).goal_current_a() == pytest.approx(50 * 2.69e-3)
    time.sleep(0.15)
    assert ph.read1ByteTxRx(port, 1, 98)[0] == 0xFF  # -1
    assert emu.motor(1).goal_current_a() == 0.0
    assert ph.read2ByteTxRx(port, 1, 126)[0] == 0  # present current
    assert ph.write2ByteTxRx(port, 1, 102, 10)[1] == 4  # data range error
    assert ph.write1ByteTxRx(port, 1, 98, 0)[1] == 0  # clears
    assert ph.write2ByteTxRx(port, 1, 102, 10)[1] == 0


def test_hardware_error_sets_alert_and_only_reboot_clears_it(sdk_port, emu):
    port, ph = sdk_port
    ph.write1ByteTxRx(port, 2, 64, 1)
    emu.motor(2).inject_hardware_error(0x20)
    value, result, error = ph.read1ByteTxRx(port, 2, 70)
    assert (value, result, error) == (0x20, sdk.COMM_SUCCESS, 0x80)
    assert ph.read1ByteTxRx(port, 2, 64)[0] == 0  # shutdown: torque off
    assert ph.write1ByteTxRx(port, 2, 64, 1)[1] & 0x7F != 0  # refused
    assert ph.reboot(port, 2)[0] == sdk.COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 2, 70)[:3:2] == (0, 0)


def test_overheating_trips_above_the_temperature_limit(sdk_port, emu):
    port, ph = sdk_port
    emu.motor(1).set_temperature(85)  # Temperature Limit(31) 80 degC, Shutdown bit 2 set
    assert ph.read1ByteTxRx(port, 1, 70)[0] == 0x04


def test_reply_faults_reach_the_sdk(sdk_port, emu):
    port, ph = sdk_port
    emu.motor(1).corrupt_replies(1)
    assert ph.ping(port, 1)[1] == sdk.COMM_RX_CORRUPT
    emu.motor(1).drop_replies(1)
    assert ph.ping(port, 1)[1] == sdk.COMM_RX_TIMEOUT
    assert ph.ping(port, 1)[1] == sdk.COMM_SUCCESS


def test_sync_read_and_write(sdk_port, emu):
    port, ph = sdk_port
    emu.motor(2).couple()
    emu.motor(2).set_position_ticks(2079)
    read = sdk.GroupSyncRead(port, ph, 132, 4)
    read.addParam(1), read.addParam(2)
    assert read.txRxPacket() == sdk.COMM_SUCCESS
    assert read.getData(2, 132, 4) == 2079
    write = sdk.GroupSyncWrite(port, ph, 65, 1)
    write.addParam(1, [1]), write.addParam(2, [1])
    assert write.txPacket() == sdk.COMM_SUCCESS
    time.sleep(0.02)
    assert emu.motor(1).get('led') == 1 and emu.motor(2).get('led') == 1


def test_motor_model_against_fine_euler():
    t = [0.0]
    act = Actuation()
    motor = EmulatedMotor(1, clock=lambda: t[0], actuation=act)
    motor.write(11, bytes([0]))
    motor.write(102, (200).to_bytes(2, 'little'))
    motor.write(64, bytes([1]))
    tau = act.torque_for_current(200 * 2.69e-3)
    pos, vel, dt = motor.position, 0.0, 1e-5
    for _ in range(int(0.05 / dt)):
        vel += dt * (tau - motor.damping * vel) / motor.inertia
        pos += dt * vel
    t[0] = 0.05
    motor.advance()
    assert motor.velocity == pytest.approx(vel, rel=1e-3)
    assert motor.position == pytest.approx(pos, rel=1e-4)
    assert motor.position > 2048 * ct.RAD_PER_TICK  # positive current turns positive


def test_port_disappears_and_comes_back(emu):
    port = sdk.PortHandler(emu.port)
    assert port.openPort()
    emu.disconnect()
    with pytest.raises((termios.error, OSError)):  # the pty is gone: EIO from termios or the read
        sdk.PacketHandler(2.0).ping(port, 1)
    emu.reconnect()
    port2 = sdk.PortHandler(emu.port)
    assert port2.openPort() and sdk.PacketHandler(2.0).ping(port2, 1)[1] == sdk.COMM_SUCCESS
    port2.closePort()


# ------------------------------------------------------------------ DynamixelBus + DriverCore
def make_core(emu, **kwargs):
    # the SDK's own 16 ms latency allowance: in one process the emulator thread shares the GIL
    # with the SDK's busy-waiting receive loop, so replies can take a few ms here
    config = DriverConfig(port=emu.port, usb_latency_ms=16.0, **kwargs)
    bus = DynamixelBus(config.port, config.baud_rate, config.motor_ids, config.usb_latency_ms)
    return DriverCore(config, bus), bus


def test_start_up_sequence_and_register_values(emu):
    core, bus = make_core(emu)
    assert core.connect(time.monotonic()) and core.state == RUNNING
    for dxl_id in (1, 2):
        m = emu.motor(dxl_id)
        assert {
            n: m.get(n)
            for n in (
                'torque_enable',
                'operating_mode',
                'current_limit',
                'goal_current',
                'bus_watchdog',
                'return_delay_time',
            )
        } == dict(
            torque_enable=1, operating_mode=0, current_limit=371, goal_current=0, bus_watchdog=5, return_delay_time=0
        )
        names = [n for n, _ in m.write_log]
        # torque off first; mode before limit; Goal Current 0 after the mode reset, before torque on
        assert m.write_log[0] == ('torque_enable', 0)
        assert names.index('operating_mode') < names.index('current_limit') < names.index('goal_current')
        assert names.index('goal_current') < len(names) - 1 - names[::-1].index('torque_enable')
        assert m.write_log[-1] == ('bus_watchdog', 5)
    bus.close()


def test_cycle_writes_the_hand_computed_current_and_reads_the_linkage(emu):
    core, bus = make_core(emu)
    for motor in emu.motors.values():
        motor.couple()
    emu.motor(1).set_position_ticks(2048 + 100)  # plate_x
    emu.motor(2).set_position_ticks(2048)
    now = time.monotonic()
    core.note_published(1_000_000_000)
    core.set_command('plate_y', 0.1, now, 1_000_000_000)
    sample = core.cycle(now)
    assert sample.position[0] == pytest.approx(0.4 * 100 * 2 * math.pi / 4096)
    time.sleep(0.01)
    # plate_y at theta_m = 0, cross plate angle 0.0614 rad: 0.04/cos(0.0614) N m at the motor
    tau_m = 0.04 / math.cos(sample.position[0])
    assert emu.motor(2).get('goal_current') == round((tau_m + 0.32) / 1.3 / 2.69e-3) == 103
    assert emu.motor(1).get('goal_current') == 0
    bus.close()


def test_lost_port_leads_to_comm_fault_and_reconnects(emu):
    core, bus = make_core(emu, reconnect_period=0.05, max_consecutive_errors=2)
    now = time.monotonic()
    core.cycle(now)
    assert core.state == RUNNING
    emu.disconnect()
    core.cycle(now + 0.01)
    core.cycle(now + 0.02)
    assert core.state == COMM_FAULT and not core.last_torque_off.confirmed
    assert emu.motor(1).get('torque_enable') == 1  # unplugged: nothing reached the motors
    emu.reconnect()
    core.cycle(now + 0.1)
    # back on the bus with torque off (read back), joint states again; torque only on ~/reset
    assert core.state == STANDBY and core.counts['reconnects'] == 1
    assert emu.motor(1).get('torque_enable') == 0 and emu.motor(2).get('torque_enable') == 0
    assert core.cycle(now + 0.11) is not None
    ok, message = core.reset(now + 0.12)
    assert ok, message
    assert emu.motor(1).get('torque_enable') == 1 and emu.motor(2).get('torque_enable') == 1
    bus.close()


def test_alert_in_sync_read_turns_torque_off(emu):
    core, bus = make_core(emu)
    now = time.monotonic()
    core.cycle(now)
    emu.motor(1).inject_hardware_error(0x20)
    core.cycle(now + 0.01)
    assert core.state == HARDWARE_FAULT and core.hardware_errors == {1: 0x20}
    assert emu.motor(1).get('torque_enable') == 0 and emu.motor(2).get('torque_enable') == 0
    ok, message = core.reset(now + 0.02)
    assert ok, message
    assert emu.motor(1).reboots == 1 and emu.motor(1).get('torque_enable') == 1
    assert core.shutdown().read_back == {1: 0, 2: 0}
    assert emu.motor(1).get('torque_enable') == 0 and emu.motor(2).get('torque_enable') == 0


def test_torque_off_works_after_an_abandoned_transaction(emu):
    # a signal interrupting the SDK mid-transaction leaves the port "in use"
    core, bus = make_core(emu)
    core.cycle(time.monotonic())
    bus.port.is_using = True
    assert core.shutdown().confirmed
    assert emu.motor(1).get('torque_enable') == 0 and emu.motor(2).get('torque_enable') == 0


def test_a_late_reply_of_another_length_is_not_read_as_the_register(emu):
    # a Sync Read's reply arriving after its timeout, during the next read: the SDK takes the
    # first byte of any status packet from that ID (Torque Enable "155" seen on a loaded machine)
    bus = DynamixelBus(emu.port, 1_000_000, (1, 2), 16.0)
    bus.open()
    real, calls = bus.packet.txRxPacket, []

    def late_reply_first(port, tx):
        calls.append(tx[sdk.PKT_INSTRUCTION])
        rx, result, error = real(port, tx)
        if len(calls) == 1:  # ID 1's 21 feedback bytes instead of the 1-byte reply
            rx = [0xFF, 0xFF, 0xFD, 0x00, 1, 25, 0, 0x55, 0] + [155] * 21 + [0, 0]
        return rx, result, error

    bus.packet.txRxPacket = late_reply_first
    try:
        assert bus.read(1, 'torque_enable') == 0 and len(calls) == 2
    finally:
        bus.close()
