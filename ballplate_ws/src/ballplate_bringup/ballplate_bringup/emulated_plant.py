"""The emulated rig: XM430 emulator on a pty, coupled to the simulated plate, in real time.

It stands in for the two motors *and* the camera of a hardware run (scripts/hw.sh --emulated):
the real driver node opens the pty and talks Protocol 2.0 to it exactly as to a U2D2, and this
process publishes ``ball/state`` where the vision node would. The physics, how the motors'
currents move the plate and the plate the motors' shafts, is ``plate_coupling.PlateCoupling``
(pure); this node only declares the parameters, starts the bus and publishes the ball.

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
import sys
import time

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from ballplate_common import interfaces as itf
from ballplate_common.metrics import DEFAULT_PLATE_HALF_SIZE_M
from ballplate_common.rosutil import declare, declare_plant_params, ns_to_stamp, run_node, steady_clock
from ballplate_driver import control_table as ct
from ballplate_driver.emulator import EmulatedBus
from ballplate_sim.sensors import BallSensor

from .plate_coupling import PlateCoupling

SAMPLE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


class EmulatedPlantNode(Node):
    """The rig's ROS side: parameters, the emulated bus and its coupling, ball/state."""

    def __init__(self) -> None:
        super().__init__('emulated_plant')
        params = declare_plant_params(self)
        link = declare(
            self, 'port_link', '', 'Path of the symlink to the pty the driver opens (its port).', read_only=True
        )
        if not link:
            raise ValueError('parameter port_link is required (e.g. -p port_link:=/tmp/ttyXM430)')
        self.report_path = declare(
            self,
            'register_report',
            '',
            'Write the final control-table values here (JSON) on exit; empty: log only.',
            read_only=True,
        )
        ids = [
            int(i)
            for i in declare(
                self, 'motor_ids', [1, 2], '[motor turning plate_x, motor turning plate_y].', read_only=True
            )
        ]
        signs = [
            int(s)
            for s in declare(
                self,
                'mounting_signs',
                [1, 1],
                "How the motors are mounted (+1/-1): the driver's mounting_signs must match.",
                read_only=True,
            )
        ]
        zeros = [
            int(z)
            for z in declare(
                self,
                'zero_offsets',
                [ct.CENTRE_TICKS, ct.CENTRE_TICKS],
                "Shaft ticks with the plate level: the driver's zero_offsets must match.",
                read_only=True,
            )
        ]
        rate = declare(
            self,
            'rate',
            100.0,
            "ball/state rate, Hz (a camera; the paper's runs at 120).",
            (1.0, 1000.0),
            read_only=True,
        )
        half = declare(
            self,
            'plate_half_size',
            DEFAULT_PLATE_HALF_SIZE_M,
            'Half the plate side, m: beyond it the ball is off.',
            (0.01, 1.0),
            read_only=True,
        )
        init = [
            declare(self, f'initial.{n}', 0.0, f'Initial {n} (m, rad).', (-0.5, 0.5), read_only=True)
            for n in ('x', 'y', 'theta_x', 'theta_y')
        ]
        seed = declare(self, 'seed', 0, 'Seed of the camera noise.', (0, 2**31 - 1), read_only=True)
        release = declare(
            self,
            'release_delay',
            3.0,
            'Ball and plate are held still (no ball/state) until '
            'both motors have had torque on this long, s: the hand that lets go of the ball '
            'once the loop is up. 0: free from the start.',
            (0.0, 600.0),
            read_only=True,
        )

        self.bus = EmulatedBus(ids, link_path=link)
        self.coupling = PlateCoupling(
            self.bus, params, ids, signs, zeros, q0=np.array(init), plate_half_size=half, release_delay=release
        )
        self.coupling.attach()
        self.bus.start()
        self.sensor = BallSensor.from_params(params, 1.0 / rate, np.random.default_rng(seed))
        self.truth_differs = self.sensor.delay_samples > 0 or bool(
            self.sensor.position_noise_std or self.sensor.velocity_noise_std
        )
        self.pub_ball = self.create_publisher(Odometry, itf.TOPIC_BALL_STATE, SAMPLE_QOS)
        self.pub_truth = (
            self.create_publisher(Odometry, itf.TOPIC_GROUND_TRUTH, SAMPLE_QOS) if self.truth_differs else None
        )
        self.reported_off = False
        self.reported_error = False
        self.reported_release = False
        self.create_timer(1.0 / rate, self._publish, clock=steady_clock())
        self.get_logger().info(
            f'emulated XM430 IDs {ids} on {self.bus.port} -> {self.bus._slave_name}, signs {signs}, '
            f'zero offsets {zeros}; plant profile {self.get_parameter("profile").value}, ball/state at '
            f'{rate:g} Hz{" with camera noise/delay" if self.truth_differs else " (truth)"}'
        )

    @staticmethod
    def _odometry(stamp_ns: int, pos, vel) -> Odometry:
        msg = Odometry()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.header.frame_id = itf.PLATE_FRAME
        msg.child_frame_id = itf.BALL_FRAME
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
            return  # the ball is in the hand: nothing for the camera yet
        if not self.reported_release:
            self.reported_release = True
            self.get_logger().info(f'ball released ({c.release_delay:g} s after torque on)')
        snap = c.snapshot()
        if not snap.on_plate:
            if self.reported_off:
                return
            # one last sample, off the plate, so that the bag (and its analysis) show where it went
            self.reported_off = True
            self.get_logger().error(
                f'the ball left the plate at plant t={c.fell_off_at:.3f} s, '
                f'q={snap.q.tolist()}; plant frozen, ball/state stops'
            )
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
        state = ', '.join(
            f'ID {i}: torque_enable={m["torque_enable"]} goal_current={m["goal_current"]}'
            for i, m in report['motors'].items()
        )
        print(
            f'[emulated_plant] final registers: {state}; ball on plate: {report["ball_on_plate"]}; '
            f'stalls > 20 ms: {report["stalls_over_20ms"]}, max gap {report["max_gap_ms"]:.1f} ms',
            flush=True,
        )


def main(args=None) -> int:
    # The emulator thread answers the driver while the executor thread publishes: hand the GIL
    # over every 0.5 ms instead of 5 ms, or a reply can wait behind a whole switch interval.
    sys.setswitchinterval(5e-4)

    return run_node(EmulatedPlantNode, args, on_exit=lambda node: node.finish())


if __name__ == '__main__':
    raise SystemExit(main())
