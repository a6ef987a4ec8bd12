"""An emulated bus of XM430-W210-T motors on a pseudo-terminal, for tests without hardware.

The driver opens the pty's slave side (or a stable symlink to it) exactly as it would open a
U2D2's /dev/ttyUSB0; the emulator answers Protocol 2.0 packets on the master side: ping, read,
write, reg write/action, reboot, sync read/write, bulk read/write, with status packets carrying
the error field. What the e-Manual documents and the emulator reproduces:

* Access rules: read-only entries and EEPROM entries while Torque Enable(64) is 1 refuse writes
  with an Access Error; out-of-range values get a Data Range Error; a write must cover whole
  entries (Data Length Error otherwise). Goal Current beyond Current Limit(38) gets a Data Limit
  Error (the e-Manual only says it "can not exceed" the limit: the error code is a choice).
* Changing Operating Mode(11) resets Goal Current to Current Limit (the e-Manual's note), which is
  why the driver writes Goal Current 0 before it enables torque.
* Bus Watchdog(98), 20 ms units, watches the interval between instruction packets while torque
  is on; on expiry the motor stops, the register reads -1 and Goal values become read-only
  (writes get a Data Range Error) until 0 is written. Writing 1..127 while it reads -1 is also
  refused here (clear first: the e-Manual's example does so).
* Hardware Error Status(70) bits in Shutdown(63) clear Torque Enable, set the alert bit (0x80)
  of every status packet and only a Reboot clears them; Torque Enable 1 is refused until then.

Motor model (per shaft): J w' = tau(i) - b w + tau_ext, tau(i) from eq. 53 with its dead band
(ballplate_common Actuation.torque_for_current), integrated exactly for piecewise-constant
current; Present Current follows Goal Current (ideal current loop). ``EmulatedMotor.couple()``
switches the internal dynamics off so that a plate simulator can drive position/velocity with
``set_state`` and read ``delivered_torque``/``goal_current_a`` each step (a step hook runs on
the emulator thread before each service round).

Injectable faults: ``offline`` (a motor that answers nothing), ``drop_replies(n)``,
``corrupt_replies(n)`` (bad CRC), ``inject_hardware_error(bits)``, ``set_temperature`` (above
Temperature Limit(31) trips the overheating bit), and ``disconnect()``/``reconnect()`` of the
whole port (the symlink disappears and comes back on a new pty).

Run ``python -m ballplate_driver.emulator`` to get a bus in a terminal (it prints the path).
As a process of its own (the fault tests run it so), ``--control SOCKET`` opens a Unix socket
that takes one command per line and answers one JSON line (``control()`` is the client):
``dump`` (every motor's registers, as ``register_dump``), ``writes`` (the register writes since the
last ``writes``), ``disconnect``, ``reconnect``, ``offline ID 0|1``, ``hardware_error ID BITS``;
``--hold`` keeps the shafts where they are (a plate jig: goal currents do not move them), and
``--dump FILE`` writes the registers on exit.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import socket
import sys
import tempfile
import threading
import time
import tty
from collections.abc import Callable, Iterable

from ballplate_common.actuation import Actuation

from . import control_table as ct
from . import protocol as p2

TABLE_SIZE = 662  # addresses 0..661 (Indirect Data 56 is the last entry)

#: Registers in a register dump (the emulator's --control ``dump`` and emulated_plant's report).
REPORTED_REGISTERS = (
    'torque_enable',
    'goal_current',
    'present_current',
    'bus_watchdog',
    'hardware_error_status',
    'operating_mode',
    'current_limit',
    'present_position',
)

#: Reflected inertia on a motor shaft, kg m^2: rotor/gears are small next to the plate, whose
#: I_p = 4.315e-3 kg m^2 (corrected Table 2) seen through the linkage is (d/l)^2 I_p = 6.9e-4.
DEFAULT_INERTIA = 6.9e-4
#: Viscous damping on the shaft, N m s/rad (a guess: back-EMF and gear friction).
DEFAULT_DAMPING = 0.02


class EmulatedMotor:
    """One XM430-W210: control table, access rules, watchdog, faults and shaft dynamics."""

    def __init__(
        self,
        dxl_id: int,
        clock: Callable[[], float] = time.monotonic,
        inertia: float = DEFAULT_INERTIA,
        damping: float = DEFAULT_DAMPING,
        actuation: Actuation | None = None,
        position_ticks: int = ct.CENTRE_TICKS,
    ) -> None:
        if inertia <= 0 or damping <= 0:
            raise ValueError('inertia and damping must be > 0')
        self._clock = clock
        self.inertia = inertia
        self.damping = damping
        self.actuation = actuation or Actuation()
        self.lock = threading.RLock()
        self.table = bytearray(TABLE_SIZE)
        self._factory_reset(keep_id=False)
        self._set('id', dxl_id)
        # shaft state, raw motor direction: rad from tick 0, rad/s
        self.position = position_ticks * ct.RAD_PER_TICK
        self.velocity = 0.0
        self.external_torque = 0.0  #: N m on the shaft from outside (e.g. plate load)
        self.coupled = False  #: True: dynamics driven from outside via set_state
        self.temperature: float = 35  #: degC
        self.voltage = 120  #: 0.1 V units
        self.hardware_error = 0
        self.persistent_error = 0  #: bits that survive a reboot (a fault still present)
        self.watchdog_tripped = False
        # faults
        self.offline = False
        self._drop = 0
        self._corrupt = 0
        # bookkeeping for tests
        self.write_log: list[tuple[str, int]] = []
        self.packets_seen = 0
        self.reboots = 0
        self._registered: tuple[int, bytes] | None = None
        now = clock()
        self._t_last = now
        self._t_packet = now
        self._t_boot = now

    # ------------------------------------------------------------------ table access
    @property
    def dxl_id(self) -> int:
        return self.table[ct.REGISTERS['id'].address]

    def _factory_reset(self, keep_id: bool) -> None:
        for reg in ct.REGISTERS.values():
            if keep_id and reg.name == 'id':
                continue
            if reg.initial is not None:
                self._set(reg.name, reg.initial)

    def _reset_ram(self) -> None:
        for reg in ct.REGISTERS.values():
            if not reg.eeprom and reg.initial is not None:
                self._set(reg.name, reg.initial)

    def _set(self, name: str, value: int) -> None:
        reg = ct.REGISTERS[name]
        raw = ct.to_unsigned(value, reg.size)
        self.table[reg.address : reg.address + reg.size] = raw.to_bytes(reg.size, 'little')

    def get(self, name: str) -> int:
        """A register's value as the motor would report it now (with its sign)."""
        with self.lock:
            self.advance()
            self._refresh()
            return ct.field(self.table, name, 0)

    def _get(self, name: str) -> int:
        return ct.field(self.table, name, 0)

    def _refresh(self) -> None:
        """Write the measured quantities into the table before a read."""
        ticks = int(round(self.position / ct.RAD_PER_TICK))
        self._set('present_position', max(-(2**31), min(2**31 - 1, ticks)))
        self._set('position_trajectory', max(-(2**31), min(2**31 - 1, ticks)))
        vel_units = ct.rad_s_to_velocity_units(self.velocity)
        self._set('present_velocity', max(-(2**31), min(2**31 - 1, vel_units)))
        self._set('present_current', self._effective_goal_units())
        self._set('present_temperature', max(0, min(255, int(self.temperature))))
        self._set('present_input_voltage', int(self.voltage))
        self._set('hardware_error_status', self.hardware_error)
        self._set('realtime_tick', int((self._clock() - self._t_boot) * 1000) % 32768)
        self._set('moving', 1 if abs(vel_units) > self._get('moving_threshold') else 0)

    def _effective_goal_units(self) -> int:
        if (
            self._get('torque_enable') != 1
            or self.watchdog_tripped
            or self.hardware_error
            or self._get('operating_mode') != ct.OPERATING_MODE_CURRENT
        ):
            return 0
        return self._get('goal_current')

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """(error, data) for a Read of ``length`` bytes from ``address``."""
        with self.lock:
            if length < 1 or address < 0 or address + length > TABLE_SIZE:
                return p2.ERR_ACCESS, b''
            self.advance()
            self._refresh()
            return 0, bytes(self.table[address : address + length])

    def write(self, address: int, data: bytes) -> int:
        """Apply a Write; returns the status error number (0 = done). All or nothing."""
        with self.lock:
            self.advance()
            end = address + len(data)
            if not data or address < 0 or end > TABLE_SIZE:
                return p2.ERR_ACCESS
            touched = [reg for reg in ct.REGISTERS.values() if reg.address < end and reg.address + reg.size > address]
            covered: set[int] = set()
            for reg in touched:
                covered.update(range(reg.address, reg.address + reg.size))
            if any(a not in covered for a in range(address, end)):
                return p2.ERR_ACCESS  # an address that is not defined
            updates = []
            for reg in touched:
                if reg.address < address or reg.address + reg.size > end:
                    return p2.ERR_DATA_LENGTH  # only part of an entry
                if not reg.writable:
                    return p2.ERR_ACCESS
                if reg.eeprom and self._get('torque_enable'):
                    return p2.ERR_ACCESS  # EEPROM is locked while torque is on
                chunk = data[reg.address - address : reg.address - address + reg.size]
                value = int.from_bytes(chunk, 'little')
                if reg.signed:
                    value = ct.to_signed(value, reg.size)
                error = self._check(reg, value)
                if error:
                    return error
                updates.append((reg, value))
            for reg, value in updates:
                self._apply(reg, value)
            return 0

    def _check(self, reg: ct.Register, value: int) -> int:
        if reg.write_range is not None and not reg.write_range[0] <= value <= reg.write_range[1]:
            return p2.ERR_DATA_RANGE
        if reg.name.startswith('goal_') and self.watchdog_tripped:
            return p2.ERR_DATA_RANGE  # Goal values are read-only after a watchdog error
        if reg.name == 'goal_current' and abs(value) > self._get('current_limit'):
            return p2.ERR_DATA_LIMIT
        if reg.name == 'bus_watchdog' and self.watchdog_tripped and value != 0:
            return p2.ERR_DATA_RANGE
        if reg.name == 'torque_enable' and value == 1 and self.hardware_error:
            return p2.ERR_RESULT_FAIL  # only a reboot re-enables torque after a shutdown
        return 0

    def _apply(self, reg: ct.Register, value: int) -> None:
        old = self._get(reg.name)
        self._set(reg.name, value)
        self.write_log.append((reg.name, value))
        if reg.name == 'operating_mode' and value != old:
            # e-Manual: switching mode resets Goal PWM/Current to PWM/Current Limit
            self._set('goal_current', self._get('current_limit'))
            self._set('goal_pwm', self._get('pwm_limit'))
        elif reg.name == 'bus_watchdog' and value == 0:
            self.watchdog_tripped = False
        elif reg.name == 'torque_enable' and value == 1:
            self._t_packet = self._clock()

    # ------------------------------------------------------------------ time, watchdog, faults
    def note_packet(self) -> None:
        with self.lock:
            self.advance()
            self._t_packet = self._clock()
            self.packets_seen += 1

    def advance(self, now: float | None = None) -> None:
        """Integrate the shaft up to ``now`` and run the watchdog and thermal checks."""
        with self.lock:
            now = self._clock() if now is None else now
            dt = now - self._t_last
            if dt <= 0:
                return
            self._check_watchdog(now)
            if not self.coupled:
                self._integrate(dt)
            self._t_last = now
            if self.temperature > self._get('temperature_limit') and self._get('shutdown') & 0x04:
                self.inject_hardware_error(0x04)

    def _check_watchdog(self, now: float) -> None:
        units = self._get('bus_watchdog')
        if (
            units > 0
            and not self.watchdog_tripped
            and self._get('torque_enable') == 1
            and now - self._t_packet > units * ct.WATCHDOG_UNIT_S
        ):
            self.watchdog_tripped = True
            self._set('bus_watchdog', ct.WATCHDOG_ERROR)
            self.write_log.append(('bus_watchdog_expired', ct.WATCHDOG_ERROR))

    def _integrate(self, dt: float) -> None:
        torque = self.delivered_torque() + self.external_torque
        a = self.damping / self.inertia
        w_inf = torque / self.damping
        decay = math.exp(-a * dt)
        self.position += w_inf * dt + (self.velocity - w_inf) * (1.0 - decay) / a
        self.velocity = w_inf + (self.velocity - w_inf) * decay

    def delivered_torque(self) -> float:
        """Shaft torque from the current loop, N m (eq. 53 with its dead band), raw direction."""
        with self.lock:
            return self.actuation.torque_for_current(ct.units_to_amps(self._effective_goal_units()))

    def goal_current_a(self) -> float:
        """The current the motor is driving now, A (0 with torque off or after a watchdog stop)."""
        with self.lock:
            return ct.units_to_amps(self._effective_goal_units())

    def couple(self, coupled: bool = True) -> None:
        """Let an outside simulator own the shaft state (``set_state``) instead of the model."""
        with self.lock:
            self.advance()
            self.coupled = coupled

    def set_state(self, position_rad: float, velocity_rad_s: float = 0.0) -> None:
        """Shaft angle from tick 0 (2048 ticks = pi rad is the centre) and speed, raw direction."""
        with self.lock:
            self.advance()
            self.position = float(position_rad)
            self.velocity = float(velocity_rad_s)

    def set_position_ticks(self, ticks: float, velocity_rad_s: float = 0.0) -> None:
        self.set_state(ticks * ct.RAD_PER_TICK, velocity_rad_s)

    def inject_hardware_error(self, bits: int, persistent: bool = False) -> None:
        """Set Hardware Error Status bits: torque goes off (shutdown) and replies carry 0x80."""
        with self.lock:
            self.hardware_error |= bits & 0xFF
            if persistent:
                self.persistent_error |= bits & 0xFF
            self._set('torque_enable', 0)

    def set_temperature(self, celsius: float) -> None:
        with self.lock:
            self.temperature = celsius
            self.advance()

    def drop_replies(self, count: int) -> None:
        with self.lock:
            self._drop = count

    def corrupt_replies(self, count: int) -> None:
        with self.lock:
            self._corrupt = count

    def reboot(self) -> None:
        with self.lock:
            self.reboots += 1
            self._reset_ram()
            self.watchdog_tripped = False
            self.hardware_error = self.persistent_error
            if self.temperature > self._get('temperature_limit'):
                self.hardware_error |= 0x04
            self.velocity = 0.0
            self._t_boot = self._clock()

    def status_error(self, error: int = 0) -> int:
        return error | (p2.ALERT if self.hardware_error else 0)

    def outgoing(self, packet: bytes) -> bytes | None:
        """Apply the reply faults to an outgoing status packet (None: stay silent)."""
        with self.lock:
            if self._drop:
                self._drop -= 1
                return None
            if self._corrupt:
                self._corrupt -= 1
                return packet[:-1] + bytes([packet[-1] ^ 0x5A])
            return packet


class EmulatedBus:
    """The pty and the motors on it; serves packets on a background thread."""

    def __init__(
        self,
        motor_ids: Iterable[int] = (1, 2),
        link_path: str | None = None,
        clock: Callable[[], float] = time.monotonic,
        **motor_kwargs,
    ) -> None:
        self.motors: dict[int, EmulatedMotor] = {}
        for dxl_id in motor_ids:
            self.motors[dxl_id] = EmulatedMotor(dxl_id, clock=clock, **motor_kwargs)
        self._link_path = link_path
        self._clock = clock
        self._master: int | None = None
        self._slave: int | None = None
        self._slave_name = ''
        self._parser = p2.PacketParser()
        self._thread: threading.Thread | None = None
        self._running = False
        self._io_lock = threading.Lock()
        self.step_hooks: list[Callable[[float], None]] = []
        self.packets_in = 0
        self.crc_errors_in = 0
        self.reply_delay_s = 0.0

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> str:
        """The name to give the driver: the symlink if one was asked for, else the pty slave."""
        return self._link_path or self._slave_name

    @property
    def connected(self) -> bool:
        return self._master is not None

    def motor(self, dxl_id: int) -> EmulatedMotor:
        return self.motors[dxl_id]

    def start(self) -> EmulatedBus:
        self._open_pty()
        self._running = True
        self._thread = threading.Thread(target=self._serve, name='xm430-emulator', daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close_pty()

    def __enter__(self) -> EmulatedBus:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _open_pty(self) -> None:
        with self._io_lock:
            master, slave = os.openpty()
            tty.setraw(slave)  # no echo, no CR/LF translation: a byte pipe
            tty.setraw(master)
            self._master, self._slave = master, slave
            self._slave_name = os.ttyname(slave)
            self._parser = p2.PacketParser()
            if self._link_path:
                tmp = self._link_path + '.tmp'
                if os.path.lexists(tmp):
                    os.unlink(tmp)
                os.symlink(self._slave_name, tmp)
                os.replace(tmp, self._link_path)

    def _close_pty(self) -> None:
        with self._io_lock:
            for fd in (self._master, self._slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._master = self._slave = None
            if self._link_path and os.path.lexists(self._link_path):
                os.unlink(self._link_path)

    def disconnect(self) -> None:
        """The port disappears (USB cable pulled): the driver's file descriptor goes dead."""
        self._close_pty()

    def reconnect(self) -> None:
        """The port comes back, on a new pty behind the same symlink."""
        if self._master is None:
            self._open_pty()

    # ------------------------------------------------------------------ serving
    def _serve(self) -> None:
        while self._running:
            master = self._master
            now = self._clock()
            for hook in list(self.step_hooks):
                hook(now)
            for motor in self.motors.values():
                motor.advance(now)
            if master is None:
                time.sleep(0.002)
                continue
            try:
                ready, _, _ = select.select([master], [], [], 0.002)
                if not ready:
                    continue
                data = os.read(master, 4096)
            except (OSError, ValueError):
                time.sleep(0.002)
                continue
            for packet in self._parser.feed(data):
                self._handle(packet)

    def _send(self, data: bytes | None) -> None:
        if not data:
            return
        if self.reply_delay_s:
            time.sleep(self.reply_delay_s)
        master = self._master
        if master is None:
            return
        try:
            os.write(master, data)
        except OSError:
            pass

    def _reply(self, motor: EmulatedMotor, error: int = 0, params: bytes = b'') -> None:
        self._send(motor.outgoing(p2.build_status(motor.dxl_id, motor.status_error(error), params)))

    def _online(self, dxl_id: int) -> EmulatedMotor | None:
        for motor in self.motors.values():
            if motor.dxl_id == dxl_id and not motor.offline:
                return motor
        return None

    def _handle(self, packet: p2.Packet) -> None:
        self.packets_in += 1
        targets = (
            [m for m in self.motors.values() if not m.offline]
            if packet.dxl_id == p2.BROADCAST_ID
            else [m for m in [self._online(packet.dxl_id)] if m is not None]
        )
        if not packet.crc_ok:
            self.crc_errors_in += 1
            if packet.dxl_id != p2.BROADCAST_ID:
                for motor in targets:
                    self._reply(motor, p2.ERR_CRC)
            return
        for motor in targets:
            motor.note_packet()
        inst, params = packet.instruction, packet.params
        broadcast = packet.dxl_id == p2.BROADCAST_ID
        if inst == p2.INST_PING:
            for motor in sorted(targets, key=lambda m: m.dxl_id):
                model = motor.get('model_number')
                self._reply(motor, 0, bytes([model & 0xFF, model >> 8, motor.get('firmware_version')]))
        elif inst == p2.INST_READ and not broadcast:
            for motor in targets:
                if len(params) != 4:
                    self._reply(motor, p2.ERR_DATA_LENGTH)
                    continue
                address, length = _u16(params, 0), _u16(params, 2)
                error, data = motor.read(address, length)
                if motor.get('status_return_level') >= 1:
                    self._reply(motor, error, data)
        elif inst in (p2.INST_WRITE, p2.INST_REG_WRITE):
            for motor in targets:
                if len(params) < 3:
                    error = p2.ERR_DATA_LENGTH
                elif inst == p2.INST_WRITE:
                    error = motor.write(_u16(params, 0), params[2:])
                else:
                    motor._registered = (_u16(params, 0), bytes(params[2:]))
                    motor._set('registered_instruction', 1)
                    error = 0
                if not broadcast and motor.get('status_return_level') >= 2:
                    self._reply(motor, error)
        elif inst == p2.INST_ACTION:
            for motor in targets:
                if motor._registered is not None:
                    address, data = motor._registered
                    motor._registered = None
                    motor._set('registered_instruction', 0)
                    error = motor.write(address, data)
                else:
                    error = p2.ERR_INSTRUCTION
                if not broadcast and motor.get('status_return_level') >= 2:
                    self._reply(motor, error)
        elif inst == p2.INST_REBOOT:
            for motor in targets:
                if not broadcast:
                    self._reply(motor, 0)
                motor.reboot()
        elif inst == p2.INST_SYNC_READ and broadcast and len(params) >= 5:
            address, length = _u16(params, 0), _u16(params, 2)
            for dxl_id in params[4:]:
                online = self._online(dxl_id)
                if online is not None:
                    error, data = online.read(address, length)
                    self._reply(online, error, data)
        elif inst == p2.INST_SYNC_WRITE and broadcast and len(params) >= 5:
            address, length = _u16(params, 0), _u16(params, 2)
            body = params[4:]
            for start in range(0, len(body) - length, length + 1):
                online = self._online(body[start])
                if online is not None:
                    online.write(address, body[start + 1 : start + 1 + length])
        elif inst == p2.INST_BULK_READ and broadcast:
            for start in range(0, len(params) - 4, 5):
                online = self._online(params[start])
                if online is not None:
                    error, data = online.read(_u16(params, start + 1), _u16(params, start + 3))
                    self._reply(online, error, data)
        elif inst == p2.INST_BULK_WRITE and broadcast:
            i = 0
            while i + 5 <= len(params):
                dxl_id, address, length = params[i], _u16(params, i + 1), _u16(params, i + 3)
                online = self._online(dxl_id)
                if online is not None:
                    online.write(address, params[i + 5 : i + 5 + length])
                i += 5 + length
        elif not broadcast:
            for motor in targets:
                self._reply(motor, p2.ERR_INSTRUCTION)


def _u16(data: bytes, offset: int) -> int:
    return data[offset] | (data[offset + 1] << 8)


def register_dump(bus: EmulatedBus) -> dict:
    """The motors' registers as the motors would report them now (JSON-ready)."""
    motors = {}
    for dxl_id, motor in sorted(bus.motors.items()):
        values = {name: motor.get(name) for name in REPORTED_REGISTERS}
        values.update(reboots=motor.reboots, packets_seen=motor.packets_seen, offline=motor.offline)
        motors[str(dxl_id)] = values
    return {'connected': bus.connected, 'port': bus.port, 'motors': motors}


class ControlServer:
    """The --control socket of a standalone emulator: fault injection and register reads from
    another process (a test), one command per line, one JSON answer per line."""

    def __init__(self, bus: EmulatedBus, path: str) -> None:
        self.bus = bus
        self.path = path
        self._seen = {dxl_id: 0 for dxl_id in bus.motors}  # write_log entries already reported
        if os.path.lexists(path):
            os.unlink(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(path)
        self.sock.listen(4)
        self._thread = threading.Thread(target=self._serve, name='xm430-control', daemon=True)
        self._thread.start()

    def handle(self, line: str) -> dict:
        words = line.split()
        if not words:
            return {'error': 'empty command'}
        cmd, args = words[0], words[1:]
        try:
            if cmd == 'dump':
                return register_dump(self.bus)
            if cmd == 'writes':
                out = {}
                for dxl_id, motor in self.bus.motors.items():
                    with motor.lock:
                        log = motor.write_log[self._seen[dxl_id] :]
                        self._seen[dxl_id] += len(log)
                    out[str(dxl_id)] = [list(entry) for entry in log]
                return out
            if cmd == 'disconnect':
                self.bus.disconnect()
                return {'ok': True, 'connected': self.bus.connected}
            if cmd == 'reconnect':
                self.bus.reconnect()
                return {'ok': True, 'connected': self.bus.connected, 'port': self.bus.port}
            if cmd == 'offline' and len(args) == 2:
                self.bus.motor(int(args[0])).offline = bool(int(args[1]))
                return {'ok': True}
            if cmd == 'hardware_error' and len(args) == 2:
                self.bus.motor(int(args[0])).inject_hardware_error(int(args[1], 0))
                return {'ok': True}
        except (KeyError, ValueError) as exc:
            return {'error': f'{line.strip()!r}: {exc}'}
        return {'error': f'unknown command {line.strip()!r}'}

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return  # closed
            with conn, conn.makefile('rw', encoding='utf-8') as f:
                for line in f:
                    f.write(json.dumps(self.handle(line)) + '\n')
                    f.flush()

    def close(self) -> None:
        self.sock.close()
        if os.path.lexists(self.path):
            os.unlink(self.path)


def control(path: str, command: str, timeout: float = 5.0) -> dict:
    """Send one command to a standalone emulator's --control socket; its JSON answer."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(timeout)
        sock.connect(path)
        with sock.makefile('rw', encoding='utf-8') as f:
            f.write(command + '\n')
            f.flush()
            answer = json.loads(f.readline())
    if 'error' in answer:
        raise ValueError(f'emulator control: {answer["error"]}')
    return answer


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description='Emulated XM430-W210-T Protocol 2.0 bus on a pty.')
    parser.add_argument('--ids', type=int, nargs='+', default=[1, 2], help='motor IDs (default 1 2)')
    parser.add_argument(
        '--link',
        default=os.path.join(tempfile.gettempdir(), 'ttyXM430'),
        help='stable symlink to the pty slave (default %(default)s); "" for none',
    )
    parser.add_argument(
        '--control',
        default='',
        metavar='SOCKET',
        help='Unix socket for fault injection and register reads (see the module doc)',
    )
    parser.add_argument('--hold', action='store_true', help='hold the shafts at their positions (no motor dynamics)')
    parser.add_argument('--dump', default='', metavar='FILE', help='write the registers (JSON) here on exit')
    args = parser.parse_args(argv)
    bus = EmulatedBus(args.ids, link_path=args.link or None).start()
    if args.hold:
        for motor in bus.motors.values():
            motor.couple()
    server = ControlServer(bus, args.control) if args.control else None
    print(bus.port, flush=True)
    print(f'# emulated XM430-W210 IDs {args.ids} on {bus._slave_name}; Ctrl-C to stop', file=sys.stderr, flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        if server is not None:
            server.close()
        if args.dump:
            with open(args.dump, 'w', encoding='utf-8') as f:
                json.dump(register_dump(bus), f, indent=1)
        bus.stop()
    return 0


if __name__ == '__main__':
    sys.exit(main())
