"""The motor bus through dynamixel_sdk: start-up sequence, sync read of feedback, sync write of
goal currents, torque off, reboot. No rclpy; errors come out as exceptions with a clear text.

The SDK is used as shipped (PortHandler, PacketHandler, GroupSyncRead, GroupSyncWrite) with two
adaptations, both subclasses:

* ``_PortHandler``: the SDK's packet timeout adds 2 x 16 ms for the USB latency timer of an FTDI
  adapter left at its default; the driver's ``usb_latency_ms`` replaces the 16 so that a lost
  reply costs a few ms, not 34 (set the adapter's latency_timer to 1 ms, see docs/hardware.md).
  Its ``readPort`` waits for bytes in ``select`` (at most 0.5 ms per poll) where the SDK spins.
  Opening also asks pyserial for ASYNC_LOW_LATENCY; a pty (the emulator) refuses that ioctl and
  the refusal is reported, not fatal.
* ``_SyncRead``: GroupSyncRead drops each status packet's error byte; the subclass keeps it so
  the hardware alert bit (0x80) is seen on every cycle without an extra read.
"""

from __future__ import annotations

import select
import time
from dataclasses import dataclass

import dynamixel_sdk as sdk

from . import control_table as ct

#: Longest wait of one poll for reply bytes, s (the SDK checks its timeout between polls).
POLL_S = 0.0005
#: A result code of ours (the SDK's are 0 and negative ones down to -9000): a status packet of
#: the wrong length for the read that was sent.
_WRONG_LENGTH = -90001


class BusError(RuntimeError):
    """A transaction failed (no reply, corrupt reply, port gone) or was refused by a motor."""


class MotorRefused(BusError):
    """A motor answered with an error in its status packet (access, range, ...)."""


@dataclass(frozen=True)
class Feedback:
    """One motor's sync-read block, decoded to register values (no unit conversion)."""

    dxl_id: int
    status_error: int  #: the status packet's error byte (bit 7 = hardware alert)
    current: int  #: Present Current, 2.69 mA units
    velocity: int  #: Present Velocity, 0.229 rpm units
    position: int  #: Present Position, pulses
    voltage: int  #: Present Input Voltage, 0.1 V
    temperature: int  #: Present Temperature, degC

    @property
    def alert(self) -> bool:
        return bool(self.status_error & ct.STATUS_ALERT_BIT)

    @classmethod
    def decode(cls, dxl_id: int, error: int, block: bytes) -> Feedback:
        return cls(
            dxl_id,
            error,
            ct.field(block, 'present_current'),
            ct.field(block, 'present_velocity'),
            ct.field(block, 'present_position'),
            ct.field(block, 'present_input_voltage'),
            ct.field(block, 'present_temperature'),
        )


class _PortHandler(sdk.PortHandler):
    def __init__(self, port_name: str, latency_ms: float) -> None:
        super().__init__(port_name)
        self.latency_ms = latency_ms

    def setPacketTimeout(self, packet_length):  # noqa: N802 (SDK name)
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * self.latency_ms + 2.0

    def readPort(self, length):  # noqa: N802 (SDK name)
        # The SDK polls its non-blocking port in a tight loop until the reply is in: wait in
        # select instead (it returns as soon as a byte arrives), so a waiting driver does not
        # take a whole core from the rest of the control loop.
        if length > 0:
            select.select([self.ser.fileno()], [], [], POLL_S)
        return self.ser.read(length)


class _SyncRead(sdk.GroupSyncRead):
    def rxPacket(self):  # noqa: N802 (SDK name)
        self.last_result = False
        self.errors = {}
        result = sdk.COMM_RX_FAIL
        for dxl_id in self.data_dict:
            self.data_dict[dxl_id], result, error = self.ph.readRx(self.port, dxl_id, self.data_length)
            self.errors[dxl_id] = error
            if result != sdk.COMM_SUCCESS:
                return result
        self.last_result = True
        return result


class DynamixelBus:
    """The driver's view of the two motors on one port."""

    def __init__(self, port: str, baud_rate: int, motor_ids: tuple[int, ...], usb_latency_ms: float = 4.0) -> None:
        self.port_name = port
        self.baud_rate = baud_rate
        self.motor_ids = tuple(motor_ids)
        self.usb_latency_ms = usb_latency_ms
        self.packet = sdk.PacketHandler(2.0)
        self.port: _PortHandler | None = None
        self.low_latency_note = ''
        self._sync_read: _SyncRead | None = None
        self._sync_write: sdk.GroupSyncWrite | None = None

    # ------------------------------------------------------------------ port
    @property
    def is_open(self) -> bool:
        return self.port is not None and self.port.is_open

    def open(self) -> None:
        self.close()
        port = _PortHandler(self.port_name, self.usb_latency_ms)
        try:
            if port.getCFlagBaud(self.baud_rate) <= 0:
                raise BusError(f'baud rate {self.baud_rate} is not one dynamixel_sdk can set')
            port.baudrate = self.baud_rate
            if not port.openPort():
                raise BusError(f'cannot open {self.port_name} at {self.baud_rate} bit/s')
        except BusError:
            raise
        except Exception as exc:  # serial.SerialException, OSError: port absent, no permission
            raise BusError(f'cannot open {self.port_name}: {exc}') from exc
        try:
            port.ser.set_low_latency_mode(True)
            self.low_latency_note = 'ASYNC_LOW_LATENCY set'
        except (OSError, ValueError, AttributeError, NotImplementedError) as exc:
            self.low_latency_note = f'ASYNC_LOW_LATENCY not available ({exc}); fine on a pty'
        self.port = port
        self._sync_read = _SyncRead(port, self.packet, ct.FEEDBACK_START, ct.FEEDBACK_LENGTH)
        self._sync_write = sdk.GroupSyncWrite(
            port, self.packet, ct.REGISTERS['goal_current'].address, ct.REGISTERS['goal_current'].size
        )
        for dxl_id in self.motor_ids:
            self._sync_read.addParam(dxl_id)

    def close(self) -> None:
        if self.port is not None:
            try:
                self.port.closePort()
            except Exception:  # already dead
                pass
        self.port = None
        self._sync_read = None
        self._sync_write = None

    def _require_port(self) -> _PortHandler:
        if self.port is None:
            raise BusError('port is not open')
        return self.port

    def _call(self, what: str, fn, *args):
        """Run one SDK transaction; an exception from the serial layer becomes a BusError."""
        port = self._require_port()
        if port.is_using:
            # one thread owns this bus, so "in use" means a transaction was abandoned (a signal
            # or an exception interrupted it): without this, torque off at exit would be refused
            port.is_using = False
        try:
            return fn(*args)
        except Exception as exc:  # pyserial raises when the device disappears
            port.is_using = False  # the SDK would stay "busy" forever otherwise
            raise BusError(f'{what}: serial error: {exc}') from exc

    def _check(self, what: str, result: int, error: int) -> None:
        if result != sdk.COMM_SUCCESS:
            raise BusError(f'{what}: {self.packet.getTxRxResult(result)}')
        if error & 0x7F:
            raise MotorRefused(f'{what}: motor answered {ct.describe_status_error(error)}')

    # ------------------------------------------------------------------ single transactions
    def ping(self, dxl_id: int) -> int:
        model, result, error = self._call(f'ping ID {dxl_id}', self.packet.ping, self.port, dxl_id)
        self._check(f'ping ID {dxl_id}', result, error)
        return model

    def write(self, dxl_id: int, name: str, value: int) -> None:
        reg = ct.REGISTERS[name]
        raw = ct.to_unsigned(value, reg.size)
        fn = {1: self.packet.write1ByteTxRx, 2: self.packet.write2ByteTxRx, 4: self.packet.write4ByteTxRx}[reg.size]
        what = f'write {name}({reg.address}) = {value} to ID {dxl_id}'
        result, error = self._call(what, fn, self.port, dxl_id, reg.address, raw)
        self._check(what, result, error)

    def read(self, dxl_id: int, name: str) -> int:
        """One register, from a status packet of exactly that register's length.

        The SDK's readTxRx takes the first bytes of any status packet from the motor's ID: a reply
        to an earlier request that came after its timeout (a Sync Read's 21 bytes, say) would be
        read as this register (Torque Enable "155" was seen on a loaded machine). A reply of the
        wrong length is dropped, the input flushed and the read sent once more.
        """
        reg = ct.REGISTERS[name]
        what = f'read {name}({reg.address}) from ID {dxl_id}'
        for _attempt in range(2):
            data, result, error = self._call(what, self._read_exact, dxl_id, reg.address, reg.size)
            if result != _WRONG_LENGTH:
                break
            self._call(what, self._require_port().clearPort)
        if result == _WRONG_LENGTH:
            raise BusError(f'{what}: replies of the wrong length (late replies to earlier requests)')
        self._check(what, result, error)
        value = int.from_bytes(bytes(data), 'little')
        return ct.to_signed(value, reg.size) if reg.signed else value

    def _read_exact(self, dxl_id: int, address: int, length: int):
        """readTxRx of the SDK, with the status packet's length checked: (data, result, error)."""
        tx = [0] * 14
        tx[sdk.PKT_ID] = dxl_id
        tx[sdk.PKT_LENGTH_L], tx[sdk.PKT_LENGTH_H] = 7, 0
        tx[sdk.PKT_INSTRUCTION] = sdk.INST_READ
        tx[sdk.PKT_PARAMETER0 : sdk.PKT_PARAMETER0 + 4] = [address & 0xFF, address >> 8, length & 0xFF, length >> 8]
        rx, result, error = self.packet.txRxPacket(self.port, tx)
        if result != sdk.COMM_SUCCESS:
            return [], result, error
        # Protocol 2.0 status packet: LENGTH = instruction + error + parameters + CRC = length + 4
        if rx[sdk.PKT_LENGTH_L] | (rx[sdk.PKT_LENGTH_H] << 8) != length + 4:
            return [], _WRONG_LENGTH, 0
        return rx[sdk.PKT_PARAMETER0 + 1 : sdk.PKT_PARAMETER0 + 1 + length], result, rx[sdk.PKT_ERROR]

    def reboot(self, dxl_id: int) -> None:
        result, error = self._call(f'reboot ID {dxl_id}', self.packet.reboot, self.port, dxl_id)
        self._check(f'reboot ID {dxl_id}', result, error)

    # ------------------------------------------------------------------ cyclic
    def read_feedback(self) -> dict[int, Feedback]:
        """One Sync Read of Present Current .. Present Temperature from every motor."""
        sync = self._sync_read
        if sync is None:
            raise BusError('port is not open')
        result = self._call('sync read', sync.txRxPacket)
        if result != sdk.COMM_SUCCESS:
            raise BusError(f'sync read: {self.packet.getTxRxResult(result)}')
        out = {}
        for dxl_id in self.motor_ids:
            block = bytes(sync.data_dict[dxl_id])
            if len(block) != ct.FEEDBACK_LENGTH:
                raise BusError(f'sync read: ID {dxl_id} returned {len(block)} of {ct.FEEDBACK_LENGTH} bytes')
            out[dxl_id] = Feedback.decode(dxl_id, sync.errors.get(dxl_id, 0), block)
        return out

    def write_goal_currents(self, units: dict[int, int]) -> None:
        """One Sync Write of Goal Current (no status packets come back)."""
        sync = self._sync_write
        if sync is None:
            raise BusError('port is not open')
        sync.clearParam()
        for dxl_id in self.motor_ids:
            raw = ct.to_unsigned(int(units.get(dxl_id, 0)), 2)
            sync.addParam(dxl_id, bytes([raw & 0xFF, raw >> 8]))
        result = self._call('sync write', sync.txPacket)
        if result != sdk.COMM_SUCCESS:
            raise BusError(f'sync write: {self.packet.getTxRxResult(result)}')

    # ------------------------------------------------------------------ sequences
    def start_up(
        self,
        current_limit_units: int,
        watchdog_units: int,
        return_delay_units: int,
        expected_model: int | None = ct.XM430_W210_MODEL_NUMBER,
    ) -> dict[int, int]:
        """Ping, torque off, current mode, limits, Goal Current 0, torque on, arm the watchdog.

        Returns each motor's Hardware Error Status (all 0, else a HardwareFault is raised before
        torque is enabled). Changing Operating Mode resets Goal Current to Current Limit
        (e-Manual), so Goal Current 0 is written after it and before Torque Enable.
        """
        for dxl_id in self.motor_ids:
            model = self.ping(dxl_id)
            if expected_model is not None and model != expected_model:
                raise BusError(f'ID {dxl_id} is model {model}, expected {expected_model} (XM430-W210)')
        for dxl_id in self.motor_ids:
            self.write(dxl_id, 'torque_enable', 0)
            self.write(dxl_id, 'bus_watchdog', 0)  # also clears a watchdog error
        errors = {dxl_id: self.read(dxl_id, 'hardware_error_status') for dxl_id in self.motor_ids}
        bad = {i: e for i, e in errors.items() if e}
        if bad:
            raise HardwareFault(bad)
        for dxl_id in self.motor_ids:
            self.write(dxl_id, 'return_delay_time', return_delay_units)
            self.write(dxl_id, 'operating_mode', ct.OPERATING_MODE_CURRENT)
            self.write(dxl_id, 'current_limit', current_limit_units)
            self.write(dxl_id, 'goal_current', 0)
            mode = self.read(dxl_id, 'operating_mode')
            limit = self.read(dxl_id, 'current_limit')
            if mode != ct.OPERATING_MODE_CURRENT or limit != current_limit_units:
                raise BusError(f'ID {dxl_id}: read back operating mode {mode}, current limit {limit}')
        for dxl_id in self.motor_ids:
            self.write(dxl_id, 'torque_enable', 1)
        for dxl_id in self.motor_ids:
            self.write(dxl_id, 'bus_watchdog', watchdog_units)
        return errors

    def rearm_watchdog(self, watchdog_units: int) -> None:
        """After a watchdog stop: clear it (write 0), zero the goal, arm again."""
        for dxl_id in self.motor_ids:
            self.write(dxl_id, 'bus_watchdog', 0)
            self.write(dxl_id, 'goal_current', 0)
            self.write(dxl_id, 'bus_watchdog', watchdog_units)

    def torque_off(self, attempts: int = 2) -> list[str]:
        """Best effort: Goal Current 0 and Torque Enable 0 on every motor; returns the failures."""
        failures = []
        for dxl_id in self.motor_ids:
            for attempt in range(attempts):
                try:
                    self.write(dxl_id, 'torque_enable', 0)
                    break
                except MotorRefused:
                    break  # the motor answered: it is not in a state to refuse torque off
                except BusError as exc:
                    if attempt == attempts - 1:
                        failures.append(str(exc))
                    time.sleep(0.002)
        return failures


class HardwareFault(BusError):
    """A motor reports Hardware Error Status bits; only a reboot clears them."""

    def __init__(self, errors: dict[int, int]) -> None:
        self.errors = dict(errors)
        text = '; '.join(f'ID {i}: {ct.describe_hardware_error(e)} (0x{e:02x})' for i, e in errors.items())
        super().__init__(f'hardware error: {text}')
