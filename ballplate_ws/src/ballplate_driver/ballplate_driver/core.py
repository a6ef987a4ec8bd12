"""The driver's decisions, without ROS: unit conversions through the linkage and eq. 53, the
state machine, safety checks, the command gate and the per-cycle sequence (sync read -> joint
states -> latest commands -> sync write). ``driver_node`` only moves messages in and out of
``DriverCore``.

States::

    disconnected --start-up ok--> running --hardware alert--> hardware_fault --~/reset ok--> running
         ^ (start-up retried every        |
         |  reconnect_period)             +--N consecutive bus errors--> torque off + read back
                                                  confirmed: standby     not confirmed: comm_fault
    comm_fault --every reconnect_period: reopen, torque off, read back, confirmed--> standby
    standby (bus up, joint states published, torque off) --~/reset: start-up ok--> running
    any --shutdown()--> stopped (torque off written, Torque Enable(64) read back from every motor)

Torque comes back on only through a start-up: the first one when the driver starts, afterwards
only on an explicit ``~/reset``: after a comm fault the driver reconnects and publishes joint
states with torque off. "Torque off confirmed" always means every motor answered a read of Torque
Enable(64) with 0 (``verify_torque_off``); anything else is reported as not confirmed, with the
reason per motor.

Joint conventions: the plate angle of joint j is (d/l) * theta_m with theta_m = sign_j *
(ticks - zero_offset_j) * 2 pi / 4096; a plate torque tau_j asks the motor for
tau_m = (d/l) tau_j / (cos theta_m cos theta_cross) (Sect. 4.1), then eq. 53 inverted per sign
and rounded to 2.69 mA units within Current Limit (ballplate_common.actuation.Actuation), then
times sign_j on the wire.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

from ballplate_common.actuation import Actuation
from ballplate_common.interfaces import JOINT_X, JOINT_Y

from . import control_table as ct
from .bus import BusError, Feedback, HardwareFault

JOINTS = (JOINT_X, JOINT_Y)

DISCONNECTED = 'disconnected'
RUNNING = 'running'
COMM_FAULT = 'comm_fault'
HARDWARE_FAULT = 'hardware_fault'
STANDBY = 'standby'
STOPPED = 'stopped'

# diagnostic levels (the numbers of diagnostic_msgs/DiagnosticStatus)
OK, WARN, ERROR, STALE = 0, 1, 2, 3

# exit codes of the driver and of the torque_off tool (docs/hardware.md; scripts/hw.sh relies on them)
EXIT_OK = 0  #: clean, torque off confirmed by read-back
EXIT_FAILURE = 1  #: another failure, torque off confirmed
EXIT_BAD_CONFIG = 2  #: bad configuration, the bus was not touched
EXIT_NOT_CONFIRMED = 3  #: torque off not confirmed


@dataclass(frozen=True)
class DriverConfig:
    """Everything the driver is told; ``driver_node`` fills it from ROS parameters."""

    port: str = '/dev/ttyUSB0'
    baud_rate: int = 1_000_000
    motor_ids: tuple[int, int] = (1, 2)  #: the motor turning plate_x, then plate_y
    mounting_signs: tuple[int, int] = (1, 1)
    zero_offsets: tuple[int, int] = (ct.CENTRE_TICKS, ct.CENTRE_TICKS)
    actuation: Actuation = field(default_factory=lambda: Actuation(current_limit=1.0))
    angle_limits: tuple[float, float] = (0.25, 0.25)  #: |plate angle| limit per joint, rad
    command_timeout: float = 0.1  #: s without a command -> zero current
    rate: float = 100.0  #: Hz
    bus_watchdog: float = 0.1  #: s (20 ms units on the motor)
    return_delay_us: float = 0.0  #: Return Delay Time, us (2 us units)
    max_consecutive_errors: int = 3  #: failed cycles before comm_fault
    reconnect_period: float = 1.0  #: s between reconnection attempts
    usb_latency_ms: float = 4.0
    expected_model: int | None = ct.XM430_W210_MODEL_NUMBER
    watchdog_check_period: float = 0.1  #: s between Bus Watchdog(98) reads

    def __post_init__(self) -> None:
        if len(self.motor_ids) != 2 or len(set(self.motor_ids)) != 2:
            raise ValueError(f'motor_ids must be two different IDs, got {self.motor_ids!r}')
        for dxl_id in self.motor_ids:
            if not 0 <= dxl_id <= 252:
                raise ValueError(f'motor ID {dxl_id} outside 0..252')
        if len(self.mounting_signs) != 2 or any(s not in (-1, 1) for s in self.mounting_signs):
            raise ValueError(f'mounting_signs must be two of +1/-1, got {self.mounting_signs!r}')
        if len(self.zero_offsets) != 2 or any(not 0 <= z < ct.TICKS_PER_REV for z in self.zero_offsets):
            raise ValueError(f'zero_offsets must be two tick values in 0..4095, got {self.zero_offsets!r}')
        if len(self.angle_limits) != 2 or any(
            not (math.isfinite(a) and 0 < a < math.pi / 2) for a in self.angle_limits
        ):
            raise ValueError(f'angle_limits must be two values in (0, pi/2) rad, got {self.angle_limits!r}')
        limit_motor = max(self.angle_limits) / self.actuation.ratio
        if limit_motor >= math.pi / 2:
            raise ValueError(
                f'angle limit {max(self.angle_limits)} rad needs a motor angle of {limit_motor:.2f} '
                'rad >= pi/2, where the linkage torque cos(theta_m) vanishes'
            )
        for name in ('command_timeout', 'rate', 'reconnect_period', 'usb_latency_ms', 'watchdog_check_period'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be finite and > 0, got {value!r}')
        ct.watchdog_units(self.bus_watchdog)  # raises if out of 20 ms .. 2.54 s
        if self.bus_watchdog <= 1.0 / self.rate:
            raise ValueError(f'bus_watchdog {self.bus_watchdog} s must exceed one cycle (1/rate)')
        if not 0 <= self.return_delay_us <= 508:
            raise ValueError(f'return_delay_us must be in 0..508, got {self.return_delay_us!r}')
        if self.max_consecutive_errors < 1:
            raise ValueError('max_consecutive_errors must be >= 1')
        if self.actuation.current_limit > ct.CURRENT_LIMIT_MAX_UNITS * ct.CURRENT_UNIT_A + 1e-12:
            raise ValueError(
                f'current limit {self.actuation.current_limit} A exceeds the XM430-W210 maximum '
                f'{ct.CURRENT_LIMIT_MAX_UNITS * ct.CURRENT_UNIT_A:.3f} A'
            )

    @property
    def current_limit_units(self) -> int:
        # the same rounding as Actuation.current_to_units, so the register and the clamp agree
        return int(self.actuation.current_limit / ct.CURRENT_UNIT_A + 1e-9)

    @property
    def watchdog_units(self) -> int:
        return ct.watchdog_units(self.bus_watchdog)

    @property
    def return_delay_units(self) -> int:
        return int(round(self.return_delay_us / 2.0))


class Bus(Protocol):
    """What DriverCore needs of the bus (``bus.DynamixelBus``, or a fake in unit tests)."""

    motor_ids: tuple[int, ...]

    def open(self) -> None: ...
    def close(self) -> None: ...
    @property
    def is_open(self) -> bool: ...
    def start_up(
        self, current_limit_units: int, watchdog_units: int, return_delay_units: int, expected_model: int | None = ...
    ) -> dict[int, int]: ...
    def read_feedback(self) -> dict[int, Feedback]: ...
    def write_goal_currents(self, units: dict[int, int]) -> None: ...
    def read(self, dxl_id: int, name: str) -> int: ...
    def reboot(self, dxl_id: int) -> None: ...
    def rearm_watchdog(self, watchdog_units: int) -> None: ...
    def torque_off(self, attempts: int = 2) -> list[str]: ...


@dataclass(frozen=True)
class JointSample:
    names: tuple[str, str]
    position: tuple[float, float]  #: plate angles, rad
    velocity: tuple[float, float]  #: rad/s
    effort: tuple[float, float]  #: applied plate torque estimate from Present Current, N m


@dataclass
class _Command:
    effort: float
    received: float
    stamp_ns: int


@dataclass
class DiagnosticEntry:
    name: str
    level: int
    message: str
    values: dict[str, str]


class CommandRejected(ValueError):
    """An effort command the driver refused; ``kind`` is one of REJECT_KINDS."""

    def __init__(self, kind: str, text: str) -> None:
        super().__init__(text)
        self.kind = kind


#: why a command can be refused (each has its own counter, all add to ``rejected_commands``,
#: except unknown joints, counted in ``unknown_joints`` as before)
REJECT_KINDS = ('nonfinite', 'stale_stamp', 'future_stamp', 'no_sample', 'malformed')


def stamp_verdict(stamp_ns: int, published_ns: Sequence[int], period_ns: int) -> str | None:
    """Does a command stamped ``stamp_ns`` answer a sample this driver published?

    ``published_ns``: the stamps of the last two published samples, oldest first (t_{k-1}, t_k).
    A command must lie within the current period [t_k, t_k + T) or the one before
    [t_{k-1}, t_k): a controller copies the stamp of the sample it answers, so its command carries
    t_k, or t_{k-1} when it answers one period late; anything older answers a sample that is gone,
    anything from t_k + T on answers a sample that does not exist yet (a 1970 stamp, a clock from
    another machine, a replayed bag). Returns None when accepted, else 'stale_stamp',
    'future_stamp' or 'no_sample' (nothing published yet).
    """
    if not published_ns:
        return 'no_sample'
    if stamp_ns < published_ns[0]:
        return 'stale_stamp'
    if stamp_ns >= published_ns[-1] + period_ns:
        return 'future_stamp'
    return None


def format_ids(ids: Sequence[int]) -> str:
    return ('ID ' if len(ids) == 1 else 'IDs ') + ', '.join(str(i) for i in ids)


@dataclass(frozen=True)
class TorqueOffReport:
    """What a torque-off attempt read back: per motor ID, Torque Enable(64) as read (an int) or
    the reason it could not be read (a str)."""

    read_back: dict[int, int | str]

    @property
    def confirmed(self) -> bool:
        return bool(self.read_back) and all(v == 0 for v in self.read_back.values())

    def problems(self) -> str:
        """Per motor, what is not known to be off ('' when confirmed)."""
        groups: dict[int | str, list[int]] = {}  # motors with the same answer share one entry
        for dxl_id, value in self.read_back.items():
            groups.setdefault(value, []).append(dxl_id)
        parts = []
        for value, ids in groups.items():
            if value == 0:
                parts.append(f'{format_ids(ids)} read back Torque Enable 0')
            elif isinstance(value, int):
                parts.append(f'{format_ids(ids)} read back Torque Enable {value} (torque still ON)')
            else:
                parts.append(f'{format_ids(ids)} unknown: {value}')
        return '; '.join(parts)

    def line(self, watchdog_note: str) -> str:
        """The one line of the output contract (docs/hardware.md, "Torque off and exit codes")."""
        if self.confirmed:
            return f'torque off confirmed: {format_ids(list(self.read_back))} read back Torque Enable 0'
        return f'torque off NOT confirmed: {self.problems()}; {watchdog_note}'


def watchdog_note(bus_watchdog_s: float | None, certain: bool = True) -> str:
    """What still protects the rig when torque-off is not confirmed (e-Manual, Bus Watchdog(98)):
    the watchdog stops a motor that receives no instruction for its time, but Torque Enable stays
    1 (only the goal values become read-only), so the supply switch is the remedy. ``certain``:
    this driver armed it (False for the torque_off tool, which only knows the configured value)."""
    if bus_watchdog_s is None:
        return (
            'no Bus Watchdog was armed by this driver: the motors keep whatever torque and goal '
            'current they had; switch the motor supply off'
        )
    armed = 'armed at start-up' if certain else 'if the driver armed it'
    return (
        f"the motors' Bus Watchdog ({bus_watchdog_s * 1e3:.0f} ms, {armed}) stops their motion when "
        'no instruction arrives but leaves Torque Enable 1: switch the motor supply off'
    )


def verify_torque_off(bus: Bus, port_name: str) -> TorqueOffReport:
    """Goal Current 0 and Torque Enable 0 to every motor, then read Torque Enable(64) back.

    Opens the port if it is closed. If a motor could not be read (not: read back 1), the port is
    closed and opened once more and the whole sequence repeated: after an unplug the old file
    descriptor stays dead even when the device is back. Leaves the port open when it opened.
    """
    ids = tuple(bus.motor_ids)
    read_back: dict[int, int | str] = {}
    for attempt in range(2):
        if attempt or not bus.is_open:
            bus.close()
            try:
                bus.open()
            except BusError as exc:
                reason = f'port {port_name} cannot be opened ({exc})'
                # keep what the first attempt read; the rest stays unknown for this reason
                return TorqueOffReport({i: read_back[i] if isinstance(read_back.get(i), int) else reason for i in ids})
        try:
            bus.write_goal_currents({i: 0 for i in ids})  # sync write: no reply, not a proof
        except BusError:
            pass
        bus.torque_off()  # its failures show in the read-back below
        read_back = {}
        for dxl_id in ids:
            try:
                value = int(bus.read(dxl_id, 'torque_enable'))
                # Torque Enable holds 0 or 1: anything else is a reply that is not this one's
                read_back[dxl_id] = value if value in (0, 1) else f'implausible reply: Torque Enable {value}'
            except BusError as exc:
                read_back[dxl_id] = f'no valid reply ({exc})'
        if all(isinstance(v, int) for v in read_back.values()):
            break  # every motor answered: reopening cannot change what they said
    return TorqueOffReport(read_back)


class Conversions:
    """Register values <-> plate quantities for the two channels (pure, stateless)."""

    def __init__(self, config: DriverConfig) -> None:
        self.config = config
        self.act = config.actuation

    def motor_angles(self, positions: Sequence[int]) -> tuple[float, float]:
        c = self.config

        def angle(j: int) -> float:
            return ct.ticks_to_rad(positions[j], c.zero_offsets[j], c.mounting_signs[j])

        return angle(0), angle(1)

    def joint_sample(self, feedback: Sequence[Feedback]) -> JointSample:
        c = self.config
        theta_m = self.motor_angles([fb.position for fb in feedback])
        plate = (self.act.plate_angle(theta_m[0]), self.act.plate_angle(theta_m[1]))

        def velocity(j: int) -> float:
            return self.act.plate_angle(c.mounting_signs[j] * ct.velocity_units_to_rad_s(feedback[j].velocity))

        def effort(j: int) -> float:
            tau_m = self.act.torque_for_current(c.mounting_signs[j] * ct.units_to_amps(feedback[j].current))
            return self.act.plate_torque(tau_m, theta_m[j], plate[1 - j])

        return JointSample(JOINTS, plate, (velocity(0), velocity(1)), (effort(0), effort(1)))

    def goal_units(self, plate_torque: float, joint: int, theta_m: Sequence[float]) -> int:
        """Register value (with the mounting sign) for a plate torque on ``joint`` (0: x, 1: y)."""
        cross_plate = self.act.plate_angle(theta_m[1 - joint])
        units = self.act.units_for_plate_torque(plate_torque, theta_m[joint], cross_plate)
        return self.config.mounting_signs[joint] * units


class _Stats:
    def __init__(self, size: int = 1000) -> None:
        self.samples: deque[float] = deque(maxlen=size)

    def add(self, value: float) -> None:
        self.samples.append(value)

    def percentile(self, q: float) -> float:
        if not self.samples:
            return float('nan')
        ordered = sorted(self.samples)
        return ordered[min(len(ordered) - 1, int(round(q / 100.0 * (len(ordered) - 1))))]


class DriverCore:
    """State machine and cycle of the driver. ``now`` is a monotonic time in s."""

    def __init__(self, config: DriverConfig, bus: Bus) -> None:
        self.config = config
        self.bus = bus
        self.conv = Conversions(config)
        self.state = DISCONNECTED
        self.state_reason = 'not started'
        self.log: list[tuple[int, str]] = []  #: (level, text) for the node to print
        self._commands: dict[str, _Command] = {}
        self._theta_m: tuple[float, float] | None = None
        self.last_feedback: dict[int, Feedback] = {}
        self.last_goal: dict[int, int] = {i: 0 for i in config.motor_ids}
        self.joint_flags: dict[str, str] = {j: 'no command yet' for j in JOINTS}
        self.hardware_errors: dict[int, int] = {}
        self.rtt = _Stats()
        self.cycle_cost = _Stats()
        self.counts = dict(
            bus_errors=0,
            consecutive_errors=0,
            reconnects=0,
            watchdog_trips=0,
            rejected_commands=0,
            rejected_nonfinite=0,
            rejected_stale_stamps=0,
            rejected_future_stamps=0,
            unknown_joints=0,
            stale_cycles=0,
            limit_cycles=0,
            cycles=0,
            hardware_faults=0,
        )
        self._last_attempt = -math.inf
        self._last_watchdog_check = -math.inf
        self._last_cycle: float | None = None
        self._published: deque[int] = deque(maxlen=2)  #: stamps of the last two samples published, ns
        self.period_ns = int(round(1e9 / config.rate))
        self.watchdog_armed = False  #: a start-up armed the motors' Bus Watchdog
        self.state_at_stop: str | None = None
        self.stop_reason = ''
        self.last_torque_off: TorqueOffReport | None = None
        self._fault_cause = ''

    # ------------------------------------------------------------------ helpers
    def _note(self, level: int, text: str) -> None:
        self.log.append((level, text))

    def drain_log(self) -> list[tuple[int, str]]:
        out, self.log = self.log, []
        return out

    def _enter(self, state: str, reason: str, level: int = OK) -> None:
        if state != self.state or reason != self.state_reason:
            self._note(level, f'{self.state} -> {state}: {reason}')
        self.state, self.state_reason = state, reason

    # ------------------------------------------------------------------ commands
    def note_published(self, stamp_ns: int) -> None:
        """The node published a joint-state sample stamped ``stamp_ns``: commands may answer it."""
        self._published.append(int(stamp_ns))

    def command_window(self) -> str:
        """The accepted stamp range now, for messages: [t_{k-1}, t_k + T)."""
        if not self._published:
            return 'none (no joint state published yet)'
        lo, hi = self._published[0], self._published[-1] + self.period_ns
        return f'[{lo * 1e-9:.6f}, {hi * 1e-9:.6f}) s'

    def reject(self, kind: str, text: str) -> CommandRejected:
        """Count a refused command (``kind`` in REJECT_KINDS) and return the error to raise."""
        self.counts['rejected_commands'] += 1
        key = {
            'nonfinite': 'rejected_nonfinite',
            'stale_stamp': 'rejected_stale_stamps',
            'future_stamp': 'rejected_future_stamps',
            'no_sample': 'rejected_stale_stamps',
        }.get(kind)
        if key:
            self.counts[key] += 1
        return CommandRejected(kind, text)

    def set_command(self, joint: str, effort: float, now: float, stamp_ns: int) -> None:
        """Store the latest plate torque for ``joint``, answering the sample stamped ``stamp_ns``.

        Refused (CommandRejected, counted; the last good command stays, still subject to
        command_timeout): an unknown joint, a non-finite effort, a stamp outside the window of
        ``stamp_verdict``.
        """
        if joint not in JOINTS:
            self.counts['unknown_joints'] += 1
            raise CommandRejected('unknown_joint', f'unknown joint {joint!r}; expected one of {JOINTS}')
        if isinstance(effort, bool) or not isinstance(effort, (int, float)) or not math.isfinite(effort):
            raise self.reject(
                'nonfinite', f'effort for {joint} must be finite, got {effort!r}: rejected, the last good command stays'
            )
        verdict = stamp_verdict(stamp_ns, self._published, self.period_ns)
        if verdict is not None:
            what = {
                'stale_stamp': 'older than the previous joint state',
                'future_stamp': 'newer than the current period',
                'no_sample': 'no joint state published yet',
            }[verdict]
            raise self.reject(
                verdict,
                f'command for {joint} stamped {stamp_ns * 1e-9:.9f} s rejected: '
                f'{what}; accepted window {self.command_window()}',
            )
        self._commands[joint] = _Command(float(effort), now, int(stamp_ns))

    def _safe_torque(self, joint_index: int, now: float, theta_m: Sequence[float]) -> float:
        """The command to apply to one joint now (motor angles ``theta_m``), or 0 with the reason
        recorded."""
        joint = JOINTS[joint_index]
        command = self._commands.get(joint)
        plate_angle = self.config.actuation.plate_angle(theta_m[joint_index])
        if abs(plate_angle) > self.config.angle_limits[joint_index]:
            self.counts['limit_cycles'] += 1
            self.joint_flags[joint] = (
                f'angle {plate_angle:+.3f} rad beyond limit {self.config.angle_limits[joint_index]:.3f}: zero current'
            )
            return 0.0
        if command is None:
            if not self.joint_flags[joint].startswith('rejected'):
                self.joint_flags[joint] = 'no command yet'
            return 0.0
        age = now - command.received
        if age > self.config.command_timeout:
            self.counts['stale_cycles'] += 1
            self.joint_flags[joint] = f'command stale ({age:.3f} s > {self.config.command_timeout} s): zero current'
            return 0.0
        self.joint_flags[joint] = 'ok'
        return command.effort

    def goal_units(self, now: float) -> dict[int, int]:
        """Goal Current per motor ID for the latest commands (zero where unsafe)."""
        ids = self.config.motor_ids
        theta_m = self._theta_m
        if self.state != RUNNING or theta_m is None:
            return {i: 0 for i in ids}
        return {ids[j]: self.conv.goal_units(self._safe_torque(j, now, theta_m), j, theta_m) for j in range(2)}

    # ------------------------------------------------------------------ connection
    def connect(self, now: float) -> bool:
        """Open the port and run the start-up sequence (which ends with torque on); True when running.

        Called by the cycle only while ``disconnected`` (the driver's first start-up); after a
        fault only by ``reset``.
        """
        self._last_attempt = now
        c = self.config
        try:
            if not self.bus.is_open:
                self.bus.open()
            self.bus.start_up(c.current_limit_units, c.watchdog_units, c.return_delay_units, c.expected_model)
        except HardwareFault as exc:
            self._hardware_fault(exc.errors, str(exc))
            return False
        except BusError as exc:
            if self.state == DISCONNECTED:
                # the sequence may have stopped after Torque Enable 1: best effort, not a claim
                if self.bus.is_open:
                    self.bus.torque_off(attempts=1)
                self.bus.close()
                self._enter(DISCONNECTED, f'start-up failed: {exc}', WARN)
            else:
                self._fault_torque_off(f'start-up failed: {exc}')
            return False
        self.counts['consecutive_errors'] = 0
        self.hardware_errors = {}
        self.watchdog_armed = True
        self._enter(
            RUNNING, f'motors {list(c.motor_ids)} in current mode, torque on, watchdog {c.watchdog_units * 20} ms'
        )
        return True

    def _watchdog_note(self) -> str:
        return watchdog_note(self.config.bus_watchdog if self.watchdog_armed else None)

    def _fault_torque_off(self, cause: str, recovered: str | None = None) -> bool:
        """After losing the bus (``cause``): torque off with read-back; ``standby`` if confirmed,
        else ``comm_fault`` with the port closed (retried every reconnect_period). ``recovered``:
        the standby reason when this is such a retry. True if confirmed."""
        if recovered is None:
            self._fault_cause = cause
        self._theta_m = None
        self.last_goal = {i: 0 for i in self.config.motor_ids}
        report = verify_torque_off(self.bus, self.config.port)
        self.last_torque_off = report
        if report.confirmed:
            self.counts['consecutive_errors'] = 0
            self._enter(
                STANDBY,
                f'{recovered or cause}; {report.line("")}; torque stays off until ~/reset',
                WARN if recovered else ERROR,
            )
            return True
        self.bus.close()
        self._enter(
            COMM_FAULT,
            f'{self._fault_cause}; {report.line(self._watchdog_note())}; retrying every '
            f'{self.config.reconnect_period} s',
            ERROR,
        )
        return False

    def _hardware_fault(self, errors: dict[int, int], text: str) -> None:
        self.hardware_errors = dict(errors)
        self.counts['hardware_faults'] += 1
        self._theta_m = None
        self.last_goal = {i: 0 for i in self.config.motor_ids}
        report = verify_torque_off(self.bus, self.config.port)
        self.last_torque_off = report
        note = report.line('' if report.confirmed else self._watchdog_note())
        self._enter(HARDWARE_FAULT, f'{text}; {note}; call ~/reset to reboot the motors', ERROR)

    def reset(self, now: float) -> tuple[bool, str]:
        """Explicit reset (the ~/reset service), the only way torque comes back after a fault:
        reboot faulted motors, run the start-up sequence again."""
        if self.state == STOPPED:
            return False, 'driver is stopped'
        if self.state == RUNNING:
            return True, 'running; nothing to reset'
        try:
            if not self.bus.is_open:
                self.bus.open()
            for dxl_id in self.hardware_errors or {}:
                self.bus.reboot(dxl_id)
        except BusError as exc:
            return False, f'reset failed: {exc}'
        self._note(OK, f'reset requested in {self.state}: start-up (torque on)')
        # a failed start-up leaves standby or comm_fault (connect), never a retry on its own
        # commands received before the fault do not survive it
        self._commands.clear()
        ok = self.connect(now)
        return ok, self.state_reason

    # ------------------------------------------------------------------ the cycle
    def cycle(self, now: float) -> JointSample | None:
        """One control period: returns the joint sample to publish, if the bus gave one."""
        if self.state == STOPPED:
            return None
        if self.state == DISCONNECTED:
            if now - self._last_attempt >= self.config.reconnect_period:
                self.connect(now)
            if self.state != RUNNING:
                return None
        elif self.state == COMM_FAULT:
            # the bus may come back, but torque does not: only ~/reset runs the start-up
            if now - self._last_attempt >= self.config.reconnect_period:
                self._last_attempt = now
                if self._fault_torque_off(self._fault_cause, f'bus back after a comm fault ({self._fault_cause})'):
                    self.counts['reconnects'] += 1
            if self.state != STANDBY:
                return None
        gap = None if self._last_cycle is None else now - self._last_cycle
        self._last_cycle = now
        self.counts['cycles'] += 1
        ids = self.config.motor_ids
        try:
            t0 = _perf()
            feedback = self.bus.read_feedback()
            self.rtt.add(_perf() - t0)
        except BusError as exc:
            self._bus_error(f'sync read failed: {exc}')
            return None
        self.last_feedback = feedback
        ordered = [feedback[i] for i in ids]
        self._theta_m = self.conv.motor_angles([fb.position for fb in ordered])
        sample = self.conv.joint_sample(ordered)

        if self.state in (RUNNING, STANDBY):
            alerts = [fb.dxl_id for fb in ordered if fb.alert]
            if alerts:
                self._on_alert(alerts)
        if self.state == RUNNING:
            # a cycle gap longer than the watchdog means the motors have stopped: look at once
            stalled_for = gap if gap is not None and gap > self.config.bus_watchdog else None
            if stalled_for or now - self._last_watchdog_check >= self.config.watchdog_check_period:
                if not self._check_watchdog(now, stalled_for):
                    return sample
        if self.state == RUNNING:
            goal = self.goal_units(now)
            try:
                self.bus.write_goal_currents(goal)
            except BusError as exc:
                self._bus_error(f'sync write failed: {exc}')
                return sample
            self.last_goal = goal
        self.counts['consecutive_errors'] = 0
        return sample

    def _on_alert(self, alert_ids: list[int]) -> None:
        errors = {}
        for dxl_id in alert_ids:
            try:
                errors[dxl_id] = self.bus.read(dxl_id, 'hardware_error_status')
            except BusError as exc:
                errors[dxl_id] = -1
                self._note(WARN, f'ID {dxl_id}: alert bit set, status read failed: {exc}')
        text = '; '.join(
            f'ID {i}: {ct.describe_hardware_error(e) if e >= 0 else "unreadable"}' for i, e in errors.items()
        )
        self._hardware_fault(errors, f'hardware error: {text}')

    def _check_watchdog(self, now: float, stalled_for: float | None) -> bool:
        """Read Bus Watchdog(98); after an expiry clear and re-arm it. False on a bus error."""
        self._last_watchdog_check = now
        tripped = []
        for dxl_id in self.config.motor_ids:
            try:
                if self.bus.read(dxl_id, 'bus_watchdog') == ct.WATCHDOG_ERROR:
                    tripped.append(dxl_id)
            except BusError as exc:
                self._bus_error(f'watchdog read failed: {exc}')
                return False
        if tripped:
            self.counts['watchdog_trips'] += 1
            cause = f'driver cycle gap {stalled_for:.3f} s' if stalled_for else 'no instruction in time'
            self._note(
                WARN, f'bus watchdog expired on IDs {tripped} ({cause}); the motors stopped; clearing and re-arming it'
            )
            try:
                self.bus.rearm_watchdog(self.config.watchdog_units)
            except BusError as exc:
                self._bus_error(f're-arming the watchdog failed: {exc}')
                return False
        return True

    def _bus_error(self, text: str) -> None:
        self.counts['bus_errors'] += 1
        self.counts['consecutive_errors'] += 1
        n = self.counts['consecutive_errors']
        if n < self.config.max_consecutive_errors:
            self._note(WARN, f'{text} ({n}/{self.config.max_consecutive_errors})')
            return None
        self._fault_torque_off(f'{text}; {n} consecutive bus errors')
        self._last_attempt = self._last_cycle or 0.0  # next reconnection one period from now

    def shutdown(self) -> TorqueOffReport:
        """Torque off with read-back (reopening the port if needed), close, stop.

        Returns the report; ``state_at_stop`` keeps the state the driver was in."""
        if self.state == STOPPED and self.last_torque_off is not None:
            return self.last_torque_off
        self.state_at_stop, self.stop_reason = self.state, self.state_reason
        report = verify_torque_off(self.bus, self.config.port)
        self.last_torque_off = report
        self.bus.close()
        self._enter(
            STOPPED, report.line('' if report.confirmed else self._watchdog_note()), OK if report.confirmed else ERROR
        )
        return report

    def shutdown_line(self) -> str:
        """The output contract's line for the last shutdown."""
        report = self.last_torque_off
        if report is None:
            return 'torque off NOT confirmed: the driver did not shut down the bus; ' + self._watchdog_note()
        return report.line('' if report.confirmed else self._watchdog_note())

    def exit_code(self, failed: bool = False) -> int:
        """0 clean and confirmed; 3 torque off not confirmed; 1 confirmed off but the driver failed
        (``failed``: an exception) or was not running when stopped (a fault, standby, never up)."""
        if self.last_torque_off is None or not self.last_torque_off.confirmed:
            return EXIT_NOT_CONFIRMED
        if failed or self.state_at_stop != RUNNING:
            return EXIT_FAILURE
        return EXIT_OK

    # ------------------------------------------------------------------ diagnostics
    def diagnostics(self, now: float) -> list[DiagnosticEntry]:
        c = self.config
        level = {
            RUNNING: OK,
            DISCONNECTED: WARN,
            COMM_FAULT: ERROR,
            HARDWARE_FAULT: ERROR,
            STANDBY: WARN,
            STOPPED: WARN,
        }[self.state]
        p50, p99 = self.rtt.percentile(50), self.rtt.percentile(99)
        entries = [
            DiagnosticEntry(
                'ballplate_driver: bus',
                level,
                f'{self.state}: {self.state_reason}',
                {
                    'port': c.port,
                    'baud_rate': str(c.baud_rate),
                    'state': self.state,
                    'round_trip_p50_ms': f'{p50 * 1e3:.3f}',
                    'round_trip_p99_ms': f'{p99 * 1e3:.3f}',
                    'round_trip_max_ms': f'{max(self.rtt.samples, default=float("nan")) * 1e3:.3f}',
                    'cycle_cost_p99_ms': f'{self.cycle_cost.percentile(99) * 1e3:.3f}',
                    **{k: str(v) for k, v in self.counts.items()},
                },
            )
        ]
        for j, joint in enumerate(JOINTS):
            dxl_id = c.motor_ids[j]
            fb = self.last_feedback.get(dxl_id)
            hw = self.hardware_errors.get(dxl_id, 0)
            flag = self.joint_flags[joint]
            if hw:
                lvl, msg = ERROR, f'hardware error: {ct.describe_hardware_error(hw) if hw > 0 else "unreadable"}'
            elif self.state != RUNNING:
                lvl, msg = WARN, f'not driven ({self.state})'
            elif flag == 'ok':
                lvl, msg = OK, 'driven'
            else:
                lvl, msg = WARN, flag
            cmd = self._commands.get(joint)
            values = {
                'joint': joint,
                'motor_id': str(dxl_id),
                'goal_current_units': str(self.last_goal.get(dxl_id, 0)),
                'hardware_error_status': f'0x{max(hw, 0):02x}',
                'command_age_s': f'{now - cmd.received:.3f}' if cmd else 'none',
            }
            if fb is not None:
                values.update(
                    temperature_c=str(fb.temperature),
                    input_voltage_v=f'{fb.voltage * ct.VOLTAGE_UNIT_V:.1f}',
                    present_current_a=f'{ct.units_to_amps(fb.current):.4f}',
                    present_position_ticks=str(fb.position),
                )
            entries.append(DiagnosticEntry(f'ballplate_driver: motor {dxl_id} ({joint})', lvl, msg, values))
        return entries


_perf = time.perf_counter
