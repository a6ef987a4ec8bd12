"""The emulated rig's physics: two emulated XM430s coupled to the simulated plate (pure: no rclpy).

``PlateCoupling``, run by the emulator thread before each service round (``EmulatedBus.step_hooks``):

1. each motor's delivered shaft torque: its Goal Current through eq. 53 with the dead band
   (``EmulatedMotor.delivered_torque``; 0 with torque off or after a watchdog stop), raw
   direction; times the mounting sign it is the torque in the plate's sense;
2. through the linkage (Sect. 4.1) to plate torques, ``Actuation.plate_torque``:
   tau = (l/d) tau_m cos(theta_m) cos(theta_cross);
3. ``ballplate_sim.integrator.PlantSim`` advanced by the elapsed wall time (1 ms RK4 steps) under
   those torques held; its own motor-chain stage is switched off, since the emulated motors are
   that chain here;
   (a stall of this process beyond ``STALL_S`` is not integrated: see there; once the motors are
   both torque-off after the release, at the driver's shutdown or a fault, the plant stops);
4. the shaft angles and speeds set back from the plate angles through the linkage,
   theta_m = (l/d) theta, raw position = zero_offset + sign * theta_m, so Present Position and
   Present Velocity are what real motors on this plate would report.

Until both motors have had torque on for ``release_delay`` the ball and plate are held still:
the hand that places the ball and lets go once the loop is up. A ball leaving the plate
(``plate_half_size``) ends the emulation of the plant: the state freezes. The node that runs it
and publishes the ball is ``ballplate_bringup.emulated_plant``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ballplate_common.actuation import Actuation
from ballplate_common.metrics import DEFAULT_PLATE_HALF_SIZE_M
from ballplate_common.params import PlantParams
from ballplate_driver import control_table as ct
from ballplate_driver.emulator import REPORTED_REGISTERS, EmulatedBus

#: A hook gap longer than this is a stall of the emulating process (the emulator thread normally
#: runs every <= 2 ms). The real plate would not wait, but that stall belongs to the host running
#: the emulation, not to the rig under test: the plant integrates STALL_S of it and the rest of
#: the gap is dropped (counted in ``dropped_s``), so a busy machine does not fake a control failure.
STALL_S = 0.02


@dataclass(frozen=True)
class PlantSnapshot:
    """The plant at one instant of the emulator's clock."""

    t: float  #: emulator clock (monotonic), s
    q: np.ndarray  #: x, y (m), theta_x, theta_y (rad)
    qd: np.ndarray  #: their rates
    on_plate: bool


class PlateCoupling:
    """Couples an ``EmulatedBus`` of two motors (plate_x, plate_y) to a ``PlantSim``."""

    def __init__(
        self,
        bus: EmulatedBus,
        params: PlantParams,
        motor_ids: Sequence[int] = (1, 2),
        mounting_signs: Sequence[int] = (1, 1),
        zero_offsets: Sequence[int] = (ct.CENTRE_TICKS, ct.CENTRE_TICKS),
        actuation: Actuation | None = None,
        dt: float = 1e-3,
        q0=None,
        qd0=None,
        plate_half_size: float = DEFAULT_PLATE_HALF_SIZE_M,
        release_delay: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        from ballplate_sim.integrator import PlantSim  # the plant lives in ballplate_sim

        if len(motor_ids) != 2 or any(i not in bus.motors for i in motor_ids):
            raise ValueError(f'motor_ids {list(motor_ids)} must be two IDs of the bus {sorted(bus.motors)}')
        if len(mounting_signs) != 2 or any(s not in (-1, 1) for s in mounting_signs):
            raise ValueError(f'mounting_signs must be two of +1/-1, got {list(mounting_signs)}')
        if len(zero_offsets) != 2 or any(not 0 <= z < ct.TICKS_PER_REV for z in zero_offsets):
            raise ValueError(f'zero_offsets must be two tick values in 0..4095, got {list(zero_offsets)}')
        if not (math.isfinite(plate_half_size) and plate_half_size > 0):
            raise ValueError(f'plate_half_size must be finite and > 0, got {plate_half_size!r}')
        self.bus = bus
        self.motors = [bus.motor(i) for i in motor_ids]
        self.signs = tuple(int(s) for s in mounting_signs)
        self.zeros = tuple(int(z) for z in zero_offsets)
        self.act = actuation or Actuation()
        self.plate_half_size = float(plate_half_size)
        if not (math.isfinite(release_delay) and release_delay >= 0):
            raise ValueError(f'release_delay must be finite and >= 0, got {release_delay!r}')
        self.release_delay = float(release_delay)
        self.released_at: float | None = None if release_delay > 0 else clock()
        self._torque_on_since: float | None = None
        self.torque_off_at: float | None = None  #: plant time the motors went torque-off after release
        self._driven = False
        self._clock = clock
        # the emulated motors are the motor chain: the plant gets their torques as they are
        self.sim = PlantSim(params.replace(motor_chain=False), dt=dt, q0=q0, qd0=qd0)
        # load the compiled kernel now (~0.4 s), not in the first hook, where it would stall the bus
        PlantSim(self.sim.params, dt=dt).run((0.0, 0.0), 1)
        self._lock = threading.Lock()
        self._t: float | None = None
        self.on_plate = True
        self.fell_off_at: float | None = None
        self.error: str | None = None
        self.stalls = 0
        self.dropped_s = 0.0
        self.max_gap_s = 0.0
        self.steps = 0
        self.hooks = 0

    # ------------------------------------------------------------------ linkage
    def plate_torques(self, q: np.ndarray) -> tuple[float, float]:
        """Plate torques (tau_x, tau_y) the motors deliver now at plate angles q[2:4]."""
        torques = []
        for j, motor in enumerate(self.motors):
            theta, cross = q[2 + j], q[3 - j]
            tau_m = self.signs[j] * motor.delivered_torque()
            torques.append(self.act.plate_torque(tau_m, self.act.motor_angle(theta), cross))
        return torques[0], torques[1]

    def _set_shafts(self, q: np.ndarray, qd: np.ndarray) -> None:
        for j, motor in enumerate(self.motors):
            theta_m = self.act.motor_angle(q[2 + j])
            omega_m = self.act.motor_angle(qd[2 + j])
            motor.set_state(self.zeros[j] * ct.RAD_PER_TICK + self.signs[j] * theta_m, self.signs[j] * omega_m)

    # ------------------------------------------------------------------ lifecycle
    def attach(self) -> None:
        """Take the shafts over and start integrating on the emulator thread."""
        with self._lock:
            for motor in self.motors:
                motor.couple()
            self._set_shafts(self.sim.q, self.sim.qd)
            self._t = self._clock()
        self.bus.step_hooks.append(self.step_to)

    def detach(self) -> None:
        if self.step_to in self.bus.step_hooks:
            self.bus.step_hooks.remove(self.step_to)

    @property
    def held(self) -> bool:
        """True while the ball and plate are held still, waiting to be released."""
        return self.released_at is None

    def _hold(self, now: float) -> bool:
        """Hands on the plate until both motors have had torque on for ``release_delay``."""
        if all(m.get('torque_enable') == 1 for m in self.motors):
            if self._torque_on_since is None:
                self._torque_on_since = now
            if now - self._torque_on_since >= self.release_delay - 1e-9:
                self.released_at = now
                self._t = now
                return False
        else:
            self._torque_on_since = None
        self._t = now
        return True

    def step_to(self, now: float) -> None:
        """Integrate the plate from the last call to ``now`` (the emulator thread's hook)."""
        with self._lock:
            if self._t is None or not self.on_plate or self.error:
                return
            if self.released_at is None and self._hold(now):
                return
            if self.torque_off_at is not None:
                return
            torque = [m.get('torque_enable') for m in self.motors]
            self._driven = self._driven or any(torque)
            if self._driven and not any(torque):
                # the driver has shut the motors down (end of the run, or a fault): the run is
                # over for the plant; what the ball does on a free plate afterwards is not the
                # loop's doing, so the state stays as the driver left it
                self.torque_off_at = self.sim.t
                return
            gap = now - self._t
            n = int(gap / self.sim.dt + 1e-6)  # whole steps; the rest carries over
            if n <= 0:
                return
            self.hooks += 1
            self.max_gap_s = max(self.max_gap_s, gap)
            if gap > STALL_S:
                self.stalls += 1
                self.dropped_s += gap - STALL_S
                self._t = now - STALL_S
                n = int(round(STALL_S / self.sim.dt))
            try:
                self.sim.run(self.plate_torques(self.sim.q), n)
            except Exception as exc:  # noqa: BLE001 - never let the emulator thread die
                self.error = f'{type(exc).__name__}: {exc}'
                return
            self._t += n * self.sim.dt
            self.steps += n
            q, qd = self.sim.q, self.sim.qd
            if max(abs(q[0]), abs(q[1])) > self.plate_half_size:
                self.on_plate = False
                self.fell_off_at = self.sim.t
            self._set_shafts(q, qd)

    def snapshot(self) -> PlantSnapshot:
        with self._lock:
            return PlantSnapshot(
                self._t if self._t is not None else self._clock(), self.sim.q, self.sim.qd, self.on_plate
            )

    # ------------------------------------------------------------------ report
    def register_report(self) -> dict:
        """Control-table values of each motor now, plus the coupling's statistics."""
        motors = {}
        for motor in self.motors:
            values = {name: motor.get(name) for name in REPORTED_REGISTERS}
            values['packets_seen'] = motor.packets_seen
            values['watchdog_tripped'] = motor.watchdog_tripped
            motors[str(motor.dxl_id)] = values
        snap = self.snapshot()
        return {
            'motors': motors,
            'torque_off': all(m['torque_enable'] == 0 for m in motors.values()),
            'ball_on_plate': snap.on_plate,
            'fell_off_at_s': self.fell_off_at,
            'final_q': [float(v) for v in snap.q],
            'plant_time_s': float(self.sim.t),
            'released': self.released_at is not None,
            'torque_off_at_s': self.torque_off_at,
            'plant_steps': self.steps,
            'stalls_over_20ms': self.stalls,
            'dropped_s': self.dropped_s,
            'max_gap_ms': 1e3 * self.max_gap_s,
            'error': self.error,
            'bus_packets_in': self.bus.packets_in,
            'bus_crc_errors_in': self.bus.crc_errors_in,
        }
