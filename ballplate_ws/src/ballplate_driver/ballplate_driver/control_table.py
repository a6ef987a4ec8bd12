"""The part of the XM430-W210-T control table the driver uses, and its register units.

Addresses, sizes, access and units are those of the ROBOTIS e-Manual (XM430-W210-T/R control
table, Protocol 2.0). EEPROM entries can only be written while Torque Enable(64) is 0; the
motor answers such a write with an Access Error otherwise.

No rclpy and no dynamixel_sdk here: the driver, the emulator and the tests share these numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ballplate_common.actuation import CURRENT_UNIT_A  # Goal/Present Current unit, A (2.69 mA)

#: Model Number(0) of an XM430-W210 (e-Manual; also the Ping example of Protocol 2.0).
XM430_W210_MODEL_NUMBER = 1030

#: Present/Goal Position unit: 4096 pulses per revolution, 2048 is the centre of the horn.
TICKS_PER_REV = 4096
CENTRE_TICKS = 2048
RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV

#: Velocity unit (Present Velocity, Velocity Limit): 0.229 rev/min, in rad/s.
VELOCITY_UNIT_RAD_S = 0.229 * 2.0 * math.pi / 60.0
#: Bus Watchdog(98) unit, s.
WATCHDOG_UNIT_S = 0.020
#: Return Delay Time(9) unit, s.
RETURN_DELAY_UNIT_S = 2e-6
#: Present Input Voltage unit, V.
VOLTAGE_UNIT_V = 0.1

#: Operating Mode(11) values.
OPERATING_MODE_CURRENT = 0
OPERATING_MODE_POSITION = 3  # factory default

#: Bus Watchdog(98) reads -1 once it expired; 0 disables it and clears the error.
WATCHDOG_ERROR = -1
WATCHDOG_MAX_UNITS = 127
#: Current Limit(38) maximum of an XM430-W210 (e-Manual), in 2.69 mA units.
CURRENT_LIMIT_MAX_UNITS = 1193

#: Baud Rate(8) register value -> bit/s (X series; factory default value 1 = 57600).
BAUD_RATE_CODES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}

#: Hardware Error Status(70) bits (bits 6, 7 and 1 unused).
HW_ERROR_BITS = {
    0: 'input voltage error',
    2: 'overheating error',
    3: 'motor encoder error',
    4: 'electrical shock error',
    5: 'overload error',
}

#: Status packet error field: bit 7 is the hardware alert, bits 0-6 the processing result.
STATUS_ALERT_BIT = 0x80
STATUS_ERRORS = {
    0x01: 'result fail',
    0x02: 'instruction error',
    0x03: 'CRC error',
    0x04: 'data range error',
    0x05: 'data length error',
    0x06: 'data limit error',
    0x07: 'access error',
}


@dataclass(frozen=True)
class Register:
    name: str
    address: int
    size: int  #: bytes, little endian
    access: str  #: 'R' or 'RW'
    eeprom: bool  #: writable only with torque off
    signed: bool = False
    initial: int | None = None  #: factory value (None: set by the motor itself)
    minimum: int | None = None  #: write range (None: unchecked / read only)
    maximum: int | None = None
    unit: str = '-'

    def __post_init__(self) -> None:
        if (self.minimum is None) != (self.maximum is None):
            raise ValueError(f'register {self.name}: give both minimum and maximum, or neither')

    @property
    def writable(self) -> bool:
        return self.access == 'RW'

    @property
    def write_range(self) -> tuple[int, int] | None:
        """(minimum, maximum) a written value must fall in, or None when unchecked."""
        if self.minimum is None or self.maximum is None:
            return None
        return self.minimum, self.maximum


def _r(*args, **kwargs) -> Register:
    return Register(*args, **kwargs)


#: The registers the driver and the emulator know, by name.
REGISTERS: dict[str, Register] = {
    reg.name: reg
    for reg in (
        # ---- EEPROM area
        _r('model_number', 0, 2, 'R', True, initial=XM430_W210_MODEL_NUMBER),
        _r('model_information', 2, 4, 'R', True, initial=0),
        _r('firmware_version', 6, 1, 'R', True, initial=46),
        _r('id', 7, 1, 'RW', True, initial=1, minimum=0, maximum=252),
        _r('baud_rate', 8, 1, 'RW', True, initial=1, minimum=0, maximum=7),
        _r('return_delay_time', 9, 1, 'RW', True, initial=250, minimum=0, maximum=254, unit='2 us'),
        _r('drive_mode', 10, 1, 'RW', True, initial=0, minimum=0, maximum=5),
        _r('operating_mode', 11, 1, 'RW', True, initial=OPERATING_MODE_POSITION, minimum=0, maximum=16),
        _r('secondary_id', 12, 1, 'RW', True, initial=255, minimum=0, maximum=255),
        _r('protocol_type', 13, 1, 'RW', True, initial=2, minimum=1, maximum=2),
        _r(
            'homing_offset',
            20,
            4,
            'RW',
            True,
            signed=True,
            initial=0,
            minimum=-1_044_479,
            maximum=1_044_479,
            unit='pulse',
        ),
        _r('moving_threshold', 24, 4, 'RW', True, initial=10, minimum=0, maximum=1023, unit='0.229 rpm'),
        _r('temperature_limit', 31, 1, 'RW', True, initial=80, minimum=0, maximum=100, unit='degC'),
        _r('max_voltage_limit', 32, 2, 'RW', True, initial=160, minimum=95, maximum=160, unit='0.1 V'),
        _r('min_voltage_limit', 34, 2, 'RW', True, initial=95, minimum=95, maximum=160, unit='0.1 V'),
        _r('pwm_limit', 36, 2, 'RW', True, initial=885, minimum=0, maximum=885, unit='0.113 %'),
        _r(
            'current_limit', 38, 2, 'RW', True, initial=1193, minimum=0, maximum=CURRENT_LIMIT_MAX_UNITS, unit='2.69 mA'
        ),
        _r('velocity_limit', 44, 4, 'RW', True, initial=330, minimum=0, maximum=1023, unit='0.229 rpm'),
        _r('max_position_limit', 48, 4, 'RW', True, initial=4095, minimum=0, maximum=4095, unit='pulse'),
        _r('min_position_limit', 52, 4, 'RW', True, initial=0, minimum=0, maximum=4095, unit='pulse'),
        _r('startup_configuration', 60, 1, 'RW', True, initial=0, minimum=0, maximum=3),
        _r('shutdown', 63, 1, 'RW', True, initial=52, minimum=0, maximum=255),
        # ---- RAM area
        _r('torque_enable', 64, 1, 'RW', False, initial=0, minimum=0, maximum=1),
        _r('led', 65, 1, 'RW', False, initial=0, minimum=0, maximum=1),
        _r('status_return_level', 68, 1, 'RW', False, initial=2, minimum=0, maximum=2),
        _r('registered_instruction', 69, 1, 'R', False, initial=0),
        _r('hardware_error_status', 70, 1, 'R', False, initial=0),
        _r(
            'bus_watchdog',
            98,
            1,
            'RW',
            False,
            signed=True,
            initial=0,
            minimum=0,
            maximum=WATCHDOG_MAX_UNITS,
            unit='20 ms',
        ),
        _r('goal_pwm', 100, 2, 'RW', False, signed=True, initial=0, minimum=-885, maximum=885, unit='0.113 %'),
        _r(
            'goal_current', 102, 2, 'RW', False, signed=True, initial=0, minimum=-1193, maximum=1193, unit='2.69 mA'
        ),  # range is really +-Current Limit(38): checked against it
        _r('goal_velocity', 104, 4, 'RW', False, signed=True, initial=0, minimum=-1023, maximum=1023, unit='0.229 rpm'),
        _r('goal_position', 116, 4, 'RW', False, signed=True, initial=0, minimum=0, maximum=4095, unit='pulse'),
        _r('realtime_tick', 120, 2, 'R', False),
        _r('moving', 122, 1, 'R', False, initial=0),
        _r('moving_status', 123, 1, 'R', False, initial=0),
        _r('present_pwm', 124, 2, 'R', False, signed=True),
        _r('present_current', 126, 2, 'R', False, signed=True, unit='2.69 mA'),
        _r('present_velocity', 128, 4, 'R', False, signed=True, unit='0.229 rpm'),
        _r('present_position', 132, 4, 'R', False, signed=True, unit='pulse'),
        _r('velocity_trajectory', 136, 4, 'R', False, signed=True, unit='0.229 rpm'),
        _r('position_trajectory', 140, 4, 'R', False, signed=True, unit='pulse'),
        _r('present_input_voltage', 144, 2, 'R', False, unit='0.1 V'),
        _r('present_temperature', 146, 1, 'R', False, unit='degC'),
        _r('backup_ready', 147, 1, 'R', False, initial=0),
    )
}

BY_ADDRESS: dict[int, Register] = {reg.address: reg for reg in REGISTERS.values()}

#: The block the driver sync-reads every cycle: Present Current(126) .. Present Temperature(146),
#: contiguous, so one Sync Read brings current, velocity, position, voltage and temperature.
FEEDBACK_START = REGISTERS['present_current'].address
FEEDBACK_LENGTH = REGISTERS['present_temperature'].address + REGISTERS['present_temperature'].size - FEEDBACK_START


def to_signed(value: int, size: int) -> int:
    """Two's complement of an unsigned little-endian register value of ``size`` bytes."""
    bits = 8 * size
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


def to_unsigned(value: int, size: int) -> int:
    bits = 8 * size
    if not -(1 << (bits - 1)) <= value < (1 << bits):
        raise ValueError(f'{value} does not fit in {size} byte(s)')
    return value & ((1 << bits) - 1)


def field(block: bytes | bytearray, name: str, start: int = FEEDBACK_START) -> int:
    """Decode register ``name`` (with its sign) from a block read from address ``start``."""
    reg = REGISTERS[name]
    offset = reg.address - start
    if offset < 0 or offset + reg.size > len(block):
        raise ValueError(
            f'register {name} ({reg.address}, {reg.size} B) is outside the block [{start}, {start + len(block)})'
        )
    raw = int.from_bytes(bytes(block[offset : offset + reg.size]), 'little')
    return to_signed(raw, reg.size) if reg.signed else raw


def describe_hardware_error(status: int) -> str:
    """Hardware Error Status(70) as words, e.g. 'overheating error, overload error'."""
    names = [text for bit, text in sorted(HW_ERROR_BITS.items()) if status & (1 << bit)]
    unknown = status & ~sum(1 << bit for bit in HW_ERROR_BITS) & 0xFF
    if unknown:
        names.append(f'unknown bits 0x{unknown:02x}')
    return ', '.join(names) if names else 'none'


def describe_status_error(error: int) -> str:
    parts = []
    if error & STATUS_ALERT_BIT:
        parts.append('hardware alert')
    code = error & 0x7F
    if code:
        parts.append(STATUS_ERRORS.get(code, f'error 0x{code:02x}'))
    return ', '.join(parts) if parts else 'none'


# ---------------------------------------------------------------- unit conversions
def ticks_to_rad(ticks: int, zero_offset: int = CENTRE_TICKS, sign: int = 1) -> float:
    """Motor shaft angle (rad) in the plate's convention: sign * (ticks - zero_offset) * 2 pi/4096."""
    return sign * (ticks - zero_offset) * RAD_PER_TICK


def rad_to_ticks(angle: float, zero_offset: int = CENTRE_TICKS, sign: int = 1) -> int:
    return int(round(zero_offset + sign * angle / RAD_PER_TICK))


def units_to_amps(units: int) -> float:
    return units * CURRENT_UNIT_A


def amps_to_units(current: float) -> int:
    return int(round(current / CURRENT_UNIT_A))


def velocity_units_to_rad_s(units: int) -> float:
    return units * VELOCITY_UNIT_RAD_S


def rad_s_to_velocity_units(velocity: float) -> int:
    return int(round(velocity / VELOCITY_UNIT_RAD_S))


def watchdog_units(timeout_s: float) -> int:
    """Bus Watchdog(98) value for a timeout in seconds: 20 ms units, rounded up, 1..127."""
    if not (math.isfinite(timeout_s) and timeout_s > 0.0):
        raise ValueError(f'bus watchdog timeout must be finite and > 0 s, got {timeout_s!r}')
    units = math.ceil(timeout_s / WATCHDOG_UNIT_S - 1e-9)
    if units > WATCHDOG_MAX_UNITS:
        raise ValueError(f'bus watchdog timeout {timeout_s} s exceeds {WATCHDOG_MAX_UNITS * WATCHDOG_UNIT_S} s')
    return max(1, units)
