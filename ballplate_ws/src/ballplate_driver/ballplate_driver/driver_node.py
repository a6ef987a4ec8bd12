"""ROS 2 glue of the XM430 current-mode driver: parameters, topics, the ~/reset service.

Every decision is made in ``core.DriverCore``; this node only converts messages.

  publishes   plate/joint_states  sensor_msgs/JointState  plate_x, plate_y: rad, rad/s, N m
              /diagnostics        diagnostic_msgs/DiagnosticArray
  subscribes  plate/effort_command sensor_msgs/JointState  one joint name + effort (N m), stamped
                                  with the joint state it answers (accepted within the current
                                  period or the one before: core.stamp_verdict)
  service     ~/reset             std_srvs/Trigger  reboot faulted motors, start up again (the only
                                  way torque comes back after a fault)

    python -m ballplate_driver.driver_node --ros-args -p port:=/dev/ttyUSB0 \
        --params-file ballplate_driver/config/driver.yaml

On exit (SIGINT, SIGTERM, an exception) the driver writes torque off, reads Torque Enable back
from every motor and prints one line starting ``torque off confirmed:`` or ``torque off NOT
confirmed:`` to stderr (and its log); the exit code is 0 (clean, confirmed), 1 (confirmed, but
the driver failed or was not running), 2 (bad configuration, bus not touched) or 3 (not confirmed).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ballplate_common.actuation import Actuation
from ballplate_common.interfaces import PLATE_FRAME, TOPIC_EFFORT_COMMAND, TOPIC_JOINT_STATES
from ballplate_common.rosutil import declare, run_node, stamp_to_ns

from . import control_table as ct
from .bus import DynamixelBus
from .core import ERROR, EXIT_BAD_CONFIG, STOPPED, WARN, CommandRejected, DriverConfig, DriverCore

#: Samples go out reliable (a reliable writer also serves best-effort readers, e.g. controllers
#: reading with qos_profile_sensor_data, and a recorder asking for reliable); commands are read
#: best effort: only the latest matters and a best-effort reader matches either kind of writer.
SAMPLE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)

T = TypeVar('T')


def _pair(name: str, values: Sequence[Any], kind: Callable[[Any], T]) -> tuple[T, T]:
    """[plate_x, plate_y] of an array parameter (a ROS array has no fixed length)."""
    if len(values) != 2:
        raise ValueError(f'{name} must be two values [plate_x, plate_y], got {list(values)!r}')
    return kind(values[0]), kind(values[1])


class DriverNode(Node):
    def __init__(self) -> None:
        super().__init__('ballplate_driver')
        self.config_error: str | None = None
        self.core: DriverCore | None = None
        try:
            self.config = self._declare_config()
        except (ValueError, TypeError, ParameterException) as exc:
            # before the bus is touched: run_node's loop ends at once (done), exit code 2
            self.config_error = f'{type(exc).__name__}: {exc}'
            self.get_logger().error(f'bad configuration: {self.config_error}')
            self.done, self.exit_code = True, EXIT_BAD_CONFIG
            return
        c = self.config
        self.bus = DynamixelBus(c.port, c.baud_rate, c.motor_ids, c.usb_latency_ms)
        self.core = DriverCore(c, self.bus)
        self.pub_joints = self.create_publisher(JointState, TOPIC_JOINT_STATES, SAMPLE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.sub_cmd = self.create_subscription(
            JointState, TOPIC_EFFORT_COMMAND, self._on_command, qos_profile_sensor_data
        )
        self.srv_reset = self.create_service(Trigger, '~/reset', self._on_reset)
        self.timer = self.create_timer(1.0 / c.rate, self._on_timer)
        self.diag_timer = self.create_timer(self.diagnostics_period, self._on_diagnostics)
        self.get_logger().info(
            f'driver on {c.port} at {c.baud_rate} bit/s, IDs {list(c.motor_ids)} (plate_x, plate_y), '
            f'signs {list(c.mounting_signs)}, zero offsets {list(c.zero_offsets)}, {c.rate} Hz, '
            f'current limit {c.current_limit_units} units ({c.current_limit_units * ct.CURRENT_UNIT_A:.3f} A)'
        )

    def _declare_config(self) -> DriverConfig:
        """Declare every parameter (``rosutil.declare``: description, range; read-only, as the
        driver reads them once, here), then build the configuration, which checks them together
        (arrays carry no range in ROS)."""
        d = DriverConfig()
        act = d.actuation
        v = dict(
            port=declare(self, 'port', d.port, 'serial device of the U2D2 (or the emulator pty)', read_only=True),
            baud_rate=declare(
                self,
                'baud_rate',
                d.baud_rate,
                'bit/s; the motors must be set to the same '
                '(Baud Rate(8) = 3 for 1 Mbps; factory default is 57600, too slow for 100 Hz)',
                (9600, 4_500_000, 1),
                read_only=True,
            ),
            motor_ids=declare(
                self,
                'motor_ids',
                list(d.motor_ids),
                '[ID of the motor turning plate_x, ID of the motor turning plate_y]',
                read_only=True,
            ),
            mounting_signs=declare(
                self,
                'mounting_signs',
                list(d.mounting_signs),
                '+1/-1 per motor: sign from motor ticks to the plate angle (REP 103)',
                read_only=True,
            ),
            zero_offsets=declare(
                self,
                'zero_offsets',
                list(d.zero_offsets),
                'Present Position (ticks) of each motor with the plate level',
                read_only=True,
            ),
            link_d=declare(
                self, 'link_d', act.link_d, 'lower link on the motor shaft, m (Table 2)', (1e-3, 1.0), read_only=True
            ),
            link_l=declare(
                self,
                'link_l',
                act.link_l,
                'plate centre to the upper link joint, m (Table 2)',
                (1e-3, 1.0),
                read_only=True,
            ),
            torque_per_amp=declare(
                self, 'torque_per_amp', act.torque_per_amp, 'eq. 53 slope, N m/A', (0.01, 10.0), read_only=True
            ),
            torque_offset=declare(
                self, 'torque_offset', act.torque_offset, 'eq. 53 offset (dead band), N m', (0.0, 5.0), read_only=True
            ),
            current_limit=declare(
                self,
                'current_limit',
                act.current_limit,
                'A; written to Current Limit(38), clamps Goal Current',
                (ct.CURRENT_UNIT_A, ct.CURRENT_LIMIT_MAX_UNITS * ct.CURRENT_UNIT_A),
                read_only=True,
            ),
            angle_limits=declare(
                self,
                'angle_limits',
                list(d.angle_limits),
                '|plate angle| limit per joint [plate_x, plate_y], rad: beyond it the joint gets zero current',
                read_only=True,
            ),
            command_timeout=declare(
                self,
                'command_timeout',
                d.command_timeout,
                's without a fresh command -> zero current',
                (0.01, 0.5),
                read_only=True,
            ),
            rate=declare(self, 'rate', d.rate, 'bus cycle rate, Hz', (1.0, 330.0), read_only=True),
            bus_watchdog=declare(
                self,
                'bus_watchdog',
                d.bus_watchdog,
                's; Bus Watchdog(98) on the motors (20 ms units)',
                (0.02, 2.54),
                read_only=True,
            ),
            return_delay_us=declare(
                self,
                'return_delay_us',
                d.return_delay_us,
                'Return Delay Time(9), us (2 us units)',
                (0.0, 508.0),
                read_only=True,
            ),
            max_consecutive_errors=declare(
                self,
                'max_consecutive_errors',
                d.max_consecutive_errors,
                'failed cycles before comm fault',
                (1, 100, 1),
                read_only=True,
            ),
            reconnect_period=declare(
                self,
                'reconnect_period',
                d.reconnect_period,
                's between reconnection attempts',
                (0.05, 60.0),
                read_only=True,
            ),
            usb_latency_ms=declare(
                self,
                'usb_latency_ms',
                d.usb_latency_ms,
                'USB latency allowed in the reply timeout, ms',
                (0.0, 32.0),
                read_only=True,
            ),
        )
        self.diagnostics_period = declare(
            self, 'diagnostics_period', 1.0, 's between /diagnostics messages', (0.05, 60.0), read_only=True
        )
        actuation = Actuation(
            link_d=v['link_d'],
            link_l=v['link_l'],
            torque_per_amp=v['torque_per_amp'],
            torque_offset=v['torque_offset'],
            current_limit=v['current_limit'],
        )
        return DriverConfig(
            port=v['port'],
            baud_rate=int(v['baud_rate']),
            motor_ids=_pair('motor_ids', v['motor_ids'], int),
            mounting_signs=_pair('mounting_signs', v['mounting_signs'], int),
            zero_offsets=_pair('zero_offsets', v['zero_offsets'], int),
            actuation=actuation,
            angle_limits=_pair('angle_limits', v['angle_limits'], float),
            command_timeout=v['command_timeout'],
            rate=v['rate'],
            bus_watchdog=v['bus_watchdog'],
            return_delay_us=v['return_delay_us'],
            max_consecutive_errors=int(v['max_consecutive_errors']),
            reconnect_period=v['reconnect_period'],
            usb_latency_ms=v['usb_latency_ms'],
        )

    def _live_core(self) -> DriverCore:
        """The core; the callbacks that use it are created only after it was built."""
        if self.core is None:
            raise RuntimeError(f'driver callback without a core (bad configuration: {self.config_error})')
        return self.core

    # ------------------------------------------------------------------ callbacks
    def _on_command(self, msg: JointState) -> None:
        core = self._live_core()
        now = time.monotonic()
        if len(msg.name) != len(msg.effort) or not msg.name:
            core.counts['rejected_commands'] += 1
            self.get_logger().warn(
                f'effort command with {len(msg.name)} names and {len(msg.effort)} efforts ignored',
                throttle_duration_sec=1.0,
            )
            return
        stamp_ns = stamp_to_ns(msg.header.stamp)
        for name, effort in zip(msg.name, msg.effort, strict=True):
            try:
                core.set_command(name, effort, now, stamp_ns)
            except CommandRejected as exc:
                # a throttled call site hides only its own kind: stamps apart from the rest
                if exc.kind in ('stale_stamp', 'future_stamp', 'no_sample'):
                    self.get_logger().warning(str(exc), throttle_duration_sec=1.0)
                else:
                    self.get_logger().warning(str(exc), throttle_duration_sec=1.0)

    def _on_timer(self) -> None:
        core = self._live_core()
        t0 = time.perf_counter()
        stamp = self.get_clock().now().to_msg()
        sample = core.cycle(time.monotonic())
        if sample is not None:
            msg = JointState()
            msg.header.stamp = stamp
            msg.header.frame_id = PLATE_FRAME
            msg.name = list(sample.names)
            msg.position = [float(x) for x in sample.position]
            msg.velocity = [float(x) for x in sample.velocity]
            msg.effort = [float(x) for x in sample.effort]
            if self.context.ok():  # a signal may shut the context down mid-callback
                self.pub_joints.publish(msg)
                core.note_published(stamp_to_ns(stamp))
        core.cycle_cost.add(time.perf_counter() - t0)
        self._flush_log()

    def _flush_log(self) -> None:
        core = self._live_core()
        log = self.get_logger()
        for level, text in core.drain_log():
            # one call site per severity: rclpy refuses a severity change at one site
            if level == ERROR:
                log.error(text)
            elif level == WARN:
                log.warning(text)
            else:
                log.info(text)

    def _on_diagnostics(self) -> None:
        core = self._live_core()
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        for entry in core.diagnostics(time.monotonic()):
            array.status.append(
                DiagnosticStatus(
                    level=bytes([entry.level]),
                    name=entry.name,
                    message=entry.message,
                    hardware_id=f'{self.config.port}',
                    values=[KeyValue(key=k, value=v) for k, v in entry.values.items()],
                )
            )
        if self.context.ok():
            self.pub_diag.publish(array)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        core = self._live_core()
        response.success, response.message = core.reset(time.monotonic())
        self._flush_log()
        return response

    def shutdown_motors(self) -> str:
        """Torque off with read-back (run_node's on_exit); prints and logs the contract's line."""
        if self.core is None:
            line = (
                f'torque off NOT confirmed: bad configuration, the bus was not touched: {self.config_error}; '
                'the motors are in whatever state they were left in'
            )
        else:
            try:
                if self.core.state != STOPPED:
                    self.core.shutdown()
                self._flush_log()
            except Exception as exc:  # noqa: BLE001 - the line must still be printed
                print(f'ballplate_driver: shutdown failed: {type(exc).__name__}: {exc}', file=sys.stderr)
            line = self.core.shutdown_line()
        if self.context.ok():
            if line.startswith('torque off confirmed'):
                self.get_logger().info(line)
            else:
                self.get_logger().error(line)
        # the contract: one stderr line that begins with 'torque off ' (the log record above is
        # prefixed with its severity and node name)
        print(line, file=sys.stderr, flush=True)
        return line

    def final_exit_code(self, spin_code: int) -> int:
        if self.core is None:
            return EXIT_BAD_CONFIG
        return self.core.exit_code(failed=spin_code != 0)


def main(args: list[str] | None = None) -> int:
    made: list[DriverNode] = []

    def make() -> DriverNode:
        made.append(DriverNode())
        return made[-1]

    try:
        code = run_node(make, args=args, on_exit=lambda node: node.shutdown_motors())
    except Exception as exc:  # noqa: BLE001 - e.g. bad --ros-args: rclpy.init raises
        print(f'ballplate_driver: {type(exc).__name__}: {exc}', file=sys.stderr, flush=True)
        code = 1
    if not made:
        # the node was never made (bad arguments, rclpy failure): nothing touched the bus
        print(
            'torque off NOT confirmed: the driver failed before it touched the bus; the motors are '
            'in whatever state they were left in',
            file=sys.stderr,
            flush=True,
        )
        return EXIT_BAD_CONFIG
    return made[-1].final_exit_code(code)


if __name__ == '__main__':
    sys.exit(main())
