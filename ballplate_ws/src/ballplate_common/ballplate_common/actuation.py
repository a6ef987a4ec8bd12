"""The actuation chain between a plate torque and a Dynamixel current (Sect. 4.1, eq. 53).

Used by the driver (to command real motors) and by the simulator's "hardware" profile (to model
what the motors do to a commanded torque), so both sides share one definition.

Linkage (Sect. 4.1, small-angle geometry): plate angle theta = (d/l) theta_m, and plate torque
tau = (l/d) tau_m cos(theta_m) cos(theta_cross), theta_cross being the other plate angle.

Torque-current fit of the XM430-W210-T in current mode (eq. 53): tau_m = 1.3 i - 0.32
(tau_m in N m, i in A). The offset reads as a dead band: |i| below 0.32/1.3 A gives no torque.
Inverting it per sign makes zero torque ask for zero current and a torque of either sign ask for
|i| = (|tau_m| + 0.32)/1.3 with that sign, so forward(inverse(tau_m)) == tau_m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: XM430 Goal/Present Current unit (control table), A per unit.
CURRENT_UNIT_A = 2.69e-3


@dataclass(frozen=True)
class Actuation:
    """Linkage lengths, eq. 53 coefficients and the current limit of one motor channel."""

    link_d: float = 0.056  #: lower link on the motor shaft, m (Table 2)
    link_l: float = 0.140  #: plate centre to the upper link's joint, m (Table 2)
    torque_per_amp: float = 1.3  #: eq. 53 slope, N m / A
    torque_offset: float = 0.32  #: eq. 53 offset, N m (a dead band)
    current_limit: float = 1193 * CURRENT_UNIT_A  #: A; XM430-W210 default Current Limit (1193)

    def __post_init__(self) -> None:
        for name in ('link_d', 'link_l', 'torque_per_amp', 'current_limit'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'actuation parameter {name!r} must be finite and > 0, got {value!r}')
        if not (math.isfinite(self.torque_offset) and self.torque_offset >= 0):
            raise ValueError('actuation parameter torque_offset must be finite and >= 0')

    @property
    def ratio(self) -> float:
        """d/l: plate angle per motor angle."""
        return self.link_d / self.link_l

    # ---- angles
    def plate_angle(self, motor_angle: float) -> float:
        return self.ratio * motor_angle

    def motor_angle(self, plate_angle: float) -> float:
        return plate_angle / self.ratio

    # ---- torques through the linkage
    def plate_torque(self, motor_torque: float, motor_angle: float, cross_plate_angle: float) -> float:
        return motor_torque * math.cos(motor_angle) * math.cos(cross_plate_angle) / self.ratio

    def motor_torque(self, plate_torque: float, motor_angle: float, cross_plate_angle: float) -> float:
        return self.ratio * plate_torque / (math.cos(motor_angle) * math.cos(cross_plate_angle))

    # ---- eq. 53
    def current_for_torque(self, motor_torque: float) -> float:
        """Eq. 53 inverted per sign, unclamped: 0 N m -> 0 A."""
        if motor_torque == 0.0:
            return 0.0
        return math.copysign((abs(motor_torque) + self.torque_offset) / self.torque_per_amp, motor_torque)

    def torque_for_current(self, current: float) -> float:
        """Eq. 53 forward with its offset as a dead band (what the motor delivers)."""
        magnitude = self.torque_per_amp * abs(current) - self.torque_offset
        return math.copysign(magnitude, current) if magnitude > 0.0 else 0.0

    # ---- register units
    def current_to_units(self, current: float) -> int:
        """Goal Current register value: rounded to 2.69 mA units and clamped at the current limit."""
        limit_units = int(self.current_limit / CURRENT_UNIT_A + 1e-9)
        units = int(round(current / CURRENT_UNIT_A))
        return max(-limit_units, min(limit_units, units))

    @staticmethod
    def units_to_current(units: int) -> float:
        return units * CURRENT_UNIT_A

    # ---- the whole chain, plate torque -> register units -> delivered plate torque
    def units_for_plate_torque(self, plate_torque: float, motor_angle: float, cross_plate_angle: float) -> int:
        return self.current_to_units(
            self.current_for_torque(self.motor_torque(plate_torque, motor_angle, cross_plate_angle))
        )

    def delivered_plate_torque(self, units: int, motor_angle: float, cross_plate_angle: float) -> float:
        return self.plate_torque(self.torque_for_current(self.units_to_current(units)), motor_angle, cross_plate_angle)
