"""The emulated rig: XM430 emulator on a pty, coupled to the simulated plate, in real time.

It stands in for the two motors *and* the camera of a hardware run (scripts/hw.sh --emulated):
the real driver node opens the pty and talks Protocol 2.0 to it exactly as to a U2D2, and this
process publishes ``ball/state`` where the vision node would.

The coupling (``PlateCoupling``, no rclpy), run by the emulator thread before each service round
(``EmulatedBus.step_hooks``):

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

The ball goes out as ``ball/state`` (nav_msgs/Odometry, frame plate) at ``rate`` Hz: the truth,
or with the profile's camera noise and delay (``ballplate_sim.sensors.BallSensor``), in which case
the truth also goes to ``ground_truth/ball/state``. A ball leaving the plate (``plate_half_size``)
ends the emulation of the plant: the state freezes, ball/state stops (as a camera would lose it).
Until both motors have had torque on for ``release_delay`` the ball and plate are held still and
no ball/state goes out: the hand that places the ball and lets go once the loop is up (DDS
matching of late readers can stall a publisher for a moment at start-up).

On exit the final control-table values of every motor (Torque Enable, Goal Current, Bus Watchdog,
Hardware Error Status, ...) and the run's statistics are written to ``register_report`` (JSON),
which is how scripts/hw.sh checks that the driver left the motors torque-off.

    python -m ballplate_bringup.emulated_plant --ros-args -p port_link:=/tmp/ttyXM430 \\
        -p register_report:=/tmp/registers.json [-p profile:=hardware]
"""
from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ballplate_common.actuation import Actuation
from ballplate_common.params import PlantParams

from ballplate_driver import control_table as ct
from ballplate_driver.emulator import REPORTED_REGISTERS, EmulatedBus

#: Registers reported on exit, per motor.
#: A hook gap longer than this is a stall of the emulating process (the emulator thread normally
#: runs every <= 2 ms). The real plate would not wait, but that stall belongs to the host running
#: the emulation, not to the rig under test: the plant integrates STALL_S of it and the rest of
#: the gap is dropped (counted in ``dropped_s``), so a busy machine does not fake a control failure.
STALL_S = 0.02


@dataclass(frozen=True)
class PlantSnapshot:
    """The plant at one instant of the emulator's clock."""
    t: float                    #: emulator clock (monotonic), s
    q: np.ndarray               #: x, y (m), theta_x, theta_y (rad)
    qd: np.ndarray              #: their rates
    on_plate: bool


class PlateCoupling:
    """Couples an ``EmulatedBus`` of two motors (plate_x, plate_y) to a ``PlantSim``."""

    def __init__(self, bus: EmulatedBus, params: PlantParams, motor_ids: Sequence[int] = (1, 2),
                 mounting_signs: Sequence[int] = (1, 1),
                 zero_offsets: Sequence[int] = (ct.CENTRE_TICKS, ct.CENTRE_TICKS),
                 actuation: Actuation | None = None, dt: float = 1e-3, q0=None, qd0=None,
                 plate_half_size: float = 0.15, release_delay: float = 0.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        from ballplate_sim.integrator import PlantSim   # the plant lives in ballplate_sim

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
        self.torque_off_at: float | None = None   #: plant time the motors went torque-off after release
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
            n = int(gap / self.sim.dt + 1e-6)    # whole steps; the rest carries over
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
            return PlantSnapshot(self._t if self._t is not None else self._clock(), self.sim.q, self.sim.qd,
                                 self.on_plate)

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


# ---------------------------------------------------------------------- the node
def _make_node():
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from ballplate_common import interfaces as itf
    from ballplate_common.rosutil import declare, declare_plant_params, ns_to_stamp, steady_clock
    from ballplate_sim.sensors import BallSensor

    sample_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)

    class EmulatedPlantNode(Node):
        def __init__(self) -> None:
            super().__init__('emulated_plant')
            params = declare_plant_params(self)
            d = lambda *a, **k: declare(self, *a, **k)   # noqa: E731
            link = d('port_link', '', 'Path of the symlink to the pty the driver opens (its port).',
                     read_only=True)
            if not link:
                raise ValueError('parameter port_link is required (e.g. -p port_link:=/tmp/ttyXM430)')
            self.report_path = d('register_report', '', 'Write the final control-table values here (JSON) '
                                 'on exit; empty: log only.', read_only=True)
            ids = [int(i) for i in d('motor_ids', [1, 2], '[motor turning plate_x, motor turning plate_y].',
                                     read_only=True)]
            signs = [int(s) for s in d('mounting_signs', [1, 1], 'How the motors are mounted (+1/-1): '
                                       'the driver\'s mounting_signs must match.', read_only=True)]
            zeros = [int(z) for z in d('zero_offsets', [ct.CENTRE_TICKS, ct.CENTRE_TICKS], 'Shaft ticks with '
                                       'the plate level: the driver\'s zero_offsets must match.', read_only=True)]
            rate = d('rate', 100.0, 'ball/state rate, Hz (a camera; the paper\'s runs at 120).', (1.0, 1000.0),
                     read_only=True)
            half = d('plate_half_size', 0.15, 'Half the plate side, m: beyond it the ball is off.', (0.01, 1.0),
                     read_only=True)
            init = [d(f'initial.{n}', 0.0, f'Initial {n} (m, rad).', (-0.5, 0.5), read_only=True)
                    for n in ('x', 'y', 'theta_x', 'theta_y')]
            seed = d('seed', 0, 'Seed of the camera noise.', (0, 2**31 - 1), read_only=True)
            release = d('release_delay', 3.0, 'Ball and plate are held still (no ball/state) until both '
                        'motors have had torque on this long, s: the hand that lets go of the ball once the '
                        'loop is up. 0: free from the start.', (0.0, 600.0), read_only=True)

            self.bus = EmulatedBus(ids, link_path=link)
            self.coupling = PlateCoupling(self.bus, params, ids, signs, zeros, q0=np.array(init),
                                          plate_half_size=half, release_delay=release)
            self.coupling.attach()
            self.bus.start()
            self.sensor = BallSensor.from_params(params, 1.0 / rate, np.random.default_rng(seed))
            self.truth_differs = self.sensor.delay_samples > 0 or bool(
                self.sensor.position_noise_std or self.sensor.velocity_noise_std)
            self.pub_ball = self.create_publisher(Odometry, itf.TOPIC_BALL_STATE, sample_qos)
            self.pub_truth = (self.create_publisher(Odometry, itf.TOPIC_GROUND_TRUTH, sample_qos)
                              if self.truth_differs else None)
            self.itf = itf
            self.ns_to_stamp = ns_to_stamp
            self.Odometry = Odometry
            self.reported_off = False
            self.reported_error = False
            self.reported_release = False
            self.create_timer(1.0 / rate, self._publish, clock=steady_clock())
            self.get_logger().info(
                f'emulated XM430 IDs {ids} on {self.bus.port} -> {self.bus._slave_name}, signs {signs}, '
                f'zero offsets {zeros}; plant profile {self.get_parameter("profile").value}, ball/state at '
                f'{rate:g} Hz{" with camera noise/delay" if self.truth_differs else " (truth)"}')

        def _odometry(self, stamp_ns: int, pos, vel):
            msg = self.Odometry()
            msg.header.stamp = self.ns_to_stamp(stamp_ns)
            msg.header.frame_id = self.itf.PLATE_FRAME
            msg.child_frame_id = self.itf.BALL_FRAME
            msg.pose.pose.position.x, msg.pose.pose.position.y = float(pos[0]), float(pos[1])
            msg.pose.pose.position.z = 0.0
            msg.pose.pose.orientation.w = 1.0
            msg.twist.twist.linear.x, msg.twist.twist.linear.y = float(vel[0]), float(vel[1])
            return msg

        def _publish(self) -> None:
            c = self.coupling
            if c.error and not self.reported_error:
                self.reported_error = True
                self.get_logger().error(f'plant emulation stopped: {c.error}')
            if c.held:
                return                  # the ball is in the hand: nothing for the camera yet
            if not self.reported_release:
                self.reported_release = True
                self.get_logger().info(f'ball released ({c.release_delay:g} s after torque on)')
            snap = c.snapshot()
            if not snap.on_plate:
                if self.reported_off:
                    return
                # one last sample, off the plate, so that the bag (and its analysis) show where it went
                self.reported_off = True
                self.get_logger().error(f'the ball left the plate at plant t={c.fell_off_at:.3f} s, '
                                        f'q={snap.q.tolist()}; plant frozen, ball/state stops')
            # stamp: the ROS time of the snapshot's instant (it lags the present by < 2 ms)
            stamp_ns = self.get_clock().now().nanoseconds - int(round((time.monotonic() - snap.t) * 1e9))
            t_meas, pos, vel = self.sensor.measure(stamp_ns * 1e-9, snap.q[:2], snap.qd[:2])
            if self.context.ok():
                self.pub_ball.publish(self._odometry(int(round(t_meas * 1e9)), pos, vel))
                if self.pub_truth is not None:
                    self.pub_truth.publish(self._odometry(stamp_ns, snap.q[:2], snap.qd[:2]))

        def finish(self) -> None:
            """Report the motors' final registers (after the driver has shut them down), stop the bus."""
            report = self.coupling.register_report()
            self.coupling.detach()
            self.bus.stop()
            text = json.dumps(report, indent=1)
            if self.report_path:
                with open(self.report_path, 'w', encoding='utf-8') as stream:
                    stream.write(text + '\n')
            state = ', '.join(f'ID {i}: torque_enable={m["torque_enable"]} goal_current={m["goal_current"]}'
                              for i, m in report['motors'].items())
            print(f'[emulated_plant] final registers: {state}; ball on plate: {report["ball_on_plate"]}; '
                  f'stalls > 20 ms: {report["stalls_over_20ms"]}, max gap {report["max_gap_ms"]:.1f} ms',
                  flush=True)

    return EmulatedPlantNode()


def main(args=None) -> int:
    import sys

    from ballplate_common.rosutil import run_node

    # The emulator thread answers the driver while the executor thread publishes: hand the GIL
    # over every 0.5 ms instead of 5 ms, or a reply can wait behind a whole switch interval.
    sys.setswitchinterval(5e-4)

    return run_node(_make_node, args, on_exit=lambda node: node.finish())


if __name__ == '__main__':
    raise SystemExit(main())
