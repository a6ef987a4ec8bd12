"""Simulator node: the plant standing in for the Dynamixel driver and the camera.

Publishes ``plate/joint_states`` (what the driver would), ``ball/state`` (what the vision node
would; truth plus the profile's noise and delay) and ``ground_truth/ball/state``; consumes
``plate/effort_command``. Two time modes (architecture.md, "Time"):

* ``lockstep``: publishes ``/clock`` and the samples of step k, waits until both joints'
  commands stamped k have arrived, then integrates one control period; deterministic, as fast as
  the graph answers. A sample unanswered for ``command_timeout`` wall seconds is reported and,
  by default, ends the run with an error (exit code 2). Samples are re-sent every
  ``resend_period`` while waiting, so a best-effort sample lost on the wire costs time, not the
  run (controllers answer a repeated stamp with their cached command).
* ``realtime``: a wall timer steps the plant and holds the last command (zero-order hold);
  the latency from a sample's stamp to its command's arrival is measured.
"""
from __future__ import annotations

import json
import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ballplate_common import interfaces as itf
from ballplate_common.rosutil import declare, declare_plant_params, ns_to_stamp, run_node, stamp_to_ns, steady_clock
from ballplate_sim.integrator import PlantSim
from ballplate_sim.sensors import BallSensor

COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# Samples go out reliable (a reliable writer serves best-effort readers too); controllers read
# them with qos_profile_sensor_data like any sensor stream.
SAMPLE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
CLOCK_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__('sim')
        self.params = declare_plant_params(self)
        self.time_mode = declare(self, 'time_mode', 'lockstep', 'lockstep (publishes /clock, waits for '
                                 'commands) or realtime (wall timer, zero-order hold).',
                                 choices=('lockstep', 'realtime'), read_only=True)
        self.dt = declare(self, 'dt', 1e-3, 'Plant integration step, s.', (1e-5, 0.01), read_only=True)
        self.period = declare(self, 'control_period', 0.01, 'Sampling/control period, s.', (1e-3, 0.1), read_only=True)
        self.duration = declare(self, 'duration', 0.0, 'Simulated seconds to run; 0 runs until stopped.', (0.0, 1e6))
        self.command_timeout = declare(self, 'command_timeout', 3.0, 'Wall seconds a lockstep sample may '
                                       'wait for its commands before it is reported.', (0.01, 600.0))
        self.on_missing = declare(self, 'on_missing_command', 'abort', 'After command_timeout in lockstep: '
                                  'abort (exit 2), or zero (step with zero torque for the missing joint).',
                                  choices=('abort', 'zero'))
        self.resend_period = declare(self, 'resend_period', 0.2, 'Wall seconds between re-sends of an '
                                     'unanswered lockstep sample.', (0.005, 10.0))
        self.realtime_timeout = declare(self, 'realtime_command_timeout', 0.1, 'Realtime: a command older '
                                        'than this (s) is replaced by zero torque.', (0.001, 10.0))
        self.wait_subscribers = declare(self, 'wait_for_subscribers', 2, 'Lockstep: start once this many '
                                        'readers subscribe to plate/joint_states.', (0, 64))
        self.wait_publishers = declare(self, 'wait_for_command_publishers', 2, 'Lockstep: start once this '
                                       'many writers publish plate/effort_command.', (0, 64))
        self.startup_timeout = declare(self, 'startup_timeout', 60.0, 'Wall seconds to wait for the graph '
                                       'before giving up.', (0.1, 3600.0))
        self.publish_ball_state = declare(self, 'publish_ball_state', True, 'Publish the measured ball state '
                                          'on ball/state (false when a vision node provides it).')
        self.seed = declare(self, 'seed', 0, 'Seed of the sensor noise.', (0, 2**31 - 1))
        self.latency_report = declare(self, 'latency_report', '', 'Realtime: write command latency '
                                      'percentiles (JSON) to this file on exit.')
        init = [declare(self, f'initial.{n}', 0.0, f'Initial {n} (m, rad, m/s, rad/s).', (-1.0, 1.0))
                for n in ('x', 'y', 'theta_x', 'theta_y', 'x_dot', 'y_dot', 'theta_x_dot', 'theta_y_dot')]

        self.n_sub = int(round(self.period / self.dt))
        if abs(self.n_sub * self.dt - self.period) > 1e-9:
            raise ValueError(f'control_period {self.period} is not a multiple of dt {self.dt}')
        self.period_ns = int(round(self.period * 1e9))
        self.sim = PlantSim(self.params, dt=self.dt, q0=np.array(init[:4]), qd0=np.array(init[4:]))
        self.sensor = BallSensor.from_params(self.params, self.period, np.random.default_rng(self.seed))

        self.pub_joints = self.create_publisher(JointState, itf.TOPIC_JOINT_STATES, SAMPLE_QOS)
        self.pub_ball = self.create_publisher(Odometry, itf.TOPIC_BALL_STATE, SAMPLE_QOS) if self.publish_ball_state else None
        # Ground truth is published only where ball/state is not already the truth (a noisy or
        # delayed sensor, or a vision node providing ball/state): one message less per step.
        self.truth_differs = not self.publish_ball_state or self.sensor.delay_samples > 0 or bool(
            self.sensor.position_noise_std or self.sensor.velocity_noise_std)
        self.pub_truth = self.create_publisher(Odometry, itf.TOPIC_GROUND_TRUTH, SAMPLE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.pub_clock = self.create_publisher(Clock, '/clock', CLOCK_QOS) if self.time_mode == 'lockstep' else None
        self.create_subscription(JointState, itf.TOPIC_EFFORT_COMMAND, self._on_command, COMMAND_QOS)

        self.k = 0
        self.commands = {}            # lockstep: joint -> effort for the current step
        self.latest = {}              # realtime: joint -> (effort, receive wall time)
        self.latencies_ns = []
        self.answer_s = []            # lockstep: wall time from a step's samples to both commands
        self.integrate_s = []         # wall time of one control period's integration
        self.started = False
        self.done = False
        self.exit_code = 0
        self.missing_reported = False
        self.sample_sent_wall = 0.0
        self.step_started_wall = 0.0
        self.wall_start = time.monotonic()
        self.counts = {'steps': 0, 'resends': 0, 'late_commands': 0, 'rejected_commands': 0}
        self.status = (DiagnosticStatus.OK, 'waiting for the graph')

        # The simulator is the clock source: its own timers run on the steady clock, never on
        # /clock (which would not advance while it waits).
        steady = steady_clock()
        if self.time_mode == 'lockstep':
            self.create_timer(0.01, self._lockstep_watchdog, clock=steady)
        else:
            self.last_wall = None
            self.create_timer(self.period, self._realtime_tick, clock=steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self.get_logger().info(
            f'sim ready: {self.time_mode}, dt={self.dt}s, period={self.period}s, duration={self.duration}s')

    # ------------------------------------------------------------------ samples
    def _now_ns(self) -> int:
        return self.k * self.period_ns if self.time_mode == 'lockstep' else self.get_clock().now().nanoseconds

    def _make_samples(self, stamp_ns: int) -> None:
        """Measure once per step (a re-send repeats the same messages, noise draws included)."""
        stamp = ns_to_stamp(stamp_ns)
        q, qd = self.sim.q, self.sim.qd
        self.samples = []
        if self.pub_clock is not None:
            self.samples.append((self.pub_clock, Clock(clock=stamp)))
        if self.pub_ball is not None:
            t_meas, pos, vel = self.sensor.measure(stamp_ns * 1e-9, q[:2], qd[:2])
            self.samples.append((self.pub_ball, self._odometry(int(round(t_meas * 1e9)), pos, vel)))
        if self.truth_differs:
            self.samples.append((self.pub_truth, self._odometry(stamp_ns, q[:2], qd[:2])))
        js = JointState()
        js.header.stamp = stamp
        js.header.frame_id = itf.PLATE_FRAME
        js.name = [itf.JOINT_X, itf.JOINT_Y]
        js.position = [float(q[2]), float(q[3])]
        js.velocity = [float(qd[2]), float(qd[3])]
        js.effort = [float(v) for v in self.sim.tau_applied]
        # joint_states last: it triggers the controllers, whose other inputs are then (usually) in.
        self.samples.append((self.pub_joints, js))

    def _publish_samples(self, stamp_ns: int, fresh: bool = True) -> None:
        if fresh:
            self._make_samples(stamp_ns)
        for publisher, msg in self.samples:
            publisher.publish(msg)

    @staticmethod
    def _odometry(stamp_ns: int, pos, vel) -> Odometry:
        msg = Odometry()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.header.frame_id = itf.PLATE_FRAME
        msg.child_frame_id = itf.BALL_FRAME
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(pos[0]), float(pos[1])
        msg.pose.pose.orientation.w = 1.0
        msg.twist.twist.linear.x, msg.twist.twist.linear.y = float(vel[0]), float(vel[1])
        return msg

    # ------------------------------------------------------------------ commands
    def _on_command(self, msg: JointState) -> None:
        if self.done:
            return
        if len(msg.name) != len(msg.effort) or not msg.name:
            self.counts['rejected_commands'] += 1
            self.get_logger().error('effort command needs equal-length name and effort arrays',
                                    throttle_duration_sec=2.0)
            return
        stamp_ns = stamp_to_ns(msg.header.stamp)
        for name, effort in zip(msg.name, msg.effort):
            if name not in (itf.JOINT_X, itf.JOINT_Y) or not math.isfinite(effort):
                self.counts['rejected_commands'] += 1
                self.get_logger().error(f'rejected command {name}={effort}: unknown joint or not finite; '
                                        'treated as zero torque', throttle_duration_sec=2.0)
                effort = 0.0
                if name not in (itf.JOINT_X, itf.JOINT_Y):
                    continue
            if self.time_mode == 'lockstep':
                if stamp_ns == self._now_ns() and self.started:
                    self.commands[name] = float(effort)
                else:
                    self.counts['late_commands'] += 1
            else:
                now_ns = self.get_clock().now().nanoseconds
                self.latest[name] = (float(effort), time.monotonic())
                self.latencies_ns.append(now_ns - stamp_ns)
        if self.time_mode == 'lockstep' and self.started and len(self.commands) == 2:
            self._lockstep_advance()

    # ------------------------------------------------------------------ lockstep
    def _graph_ready(self) -> bool:
        return (self.count_subscribers(itf.TOPIC_JOINT_STATES) >= self.wait_subscribers
                and self.count_publishers(itf.TOPIC_EFFORT_COMMAND) >= self.wait_publishers)

    def _lockstep_watchdog(self) -> None:
        if self.done:
            return
        wall = time.monotonic()
        if not self.started:
            if self._graph_ready():
                self.started = True
                self.status = (DiagnosticStatus.OK, 'running (lockstep)')
                self.get_logger().info('graph ready: starting lockstep at t=0')
                self.wall_start = wall
                self._send_step()
            elif wall - self.wall_start > self.startup_timeout:
                self._fail(f'graph not ready after {self.startup_timeout:.0f} s: '
                           f'{self.count_subscribers(itf.TOPIC_JOINT_STATES)} joint_states readers, '
                           f'{self.count_publishers(itf.TOPIC_EFFORT_COMMAND)} command writers')
            return
        waited = wall - self.step_started_wall
        if waited > self.command_timeout:
            missing = sorted({itf.JOINT_X, itf.JOINT_Y} - set(self.commands))
            text = (f'no command for {", ".join(missing)} at t={self.k * self.period:.3f}s '
                    f'after {waited:.1f} s (a controller stopped?)')
            if self.on_missing == 'abort':
                self._fail(text)
                return
            if not self.missing_reported:
                self.get_logger().error(text + '; stepping with zero torque for it')
                self.missing_reported = True
            self.status = (DiagnosticStatus.ERROR, text)
            for name in missing:
                self.commands[name] = 0.0
            self._lockstep_advance()
        elif wall - self.sample_sent_wall > self.resend_period:
            self.counts['resends'] += 1
            self._publish_samples(self._now_ns(), fresh=False)
            self.sample_sent_wall = wall

    def _send_step(self) -> None:
        self.commands = {}
        self.step_started_wall = self.sample_sent_wall = time.monotonic()
        self._publish_samples(self._now_ns())

    def _lockstep_advance(self) -> None:
        self.answer_s.append(time.monotonic() - self.step_started_wall)
        tau = (self.commands[itf.JOINT_X], self.commands[itf.JOINT_Y])
        t_run = time.monotonic()
        self.sim.run(tau, self.n_sub)
        self.integrate_s.append(time.monotonic() - t_run)
        self.k += 1
        self.counts['steps'] += 1
        if not self.sim_ok():
            return
        if self.duration and self.k * self.period >= self.duration - 1e-12:
            # The final sample is published so the record ends at `duration`; nobody must answer it.
            self._publish_samples(self._now_ns())
            self._finish()
            return
        self._send_step()

    # ------------------------------------------------------------------ realtime
    def _realtime_tick(self) -> None:
        if self.done:
            return
        wall = time.monotonic()
        if self.last_wall is None:
            self.last_wall = wall
            self.wall_start = wall
        else:
            n = int(round((wall - self.last_wall) / self.dt))
            self.last_wall += n * self.dt
            tau = []
            for joint in (itf.JOINT_X, itf.JOINT_Y):
                effort, received = self.latest.get(joint, (0.0, -math.inf))
                tau.append(effort if wall - received <= self.realtime_timeout else 0.0)
            if n > 0:
                self.sim.run(tuple(tau), n)
                self.counts['steps'] += 1
            if not self.sim_ok():
                return
        self._publish_samples(self.get_clock().now().nanoseconds)
        if self.duration and wall - self.wall_start >= self.duration:
            self._finish()

    # ------------------------------------------------------------------ ending
    def sim_ok(self) -> bool:
        q = self.sim.q
        if not np.all(np.isfinite(q)) or np.any(np.abs(q[:2]) > 1.0):
            self._fail(f'plant state diverged at t={self.sim.t:.3f}s: q={q.tolist()}')
            return False
        return True

    def _fail(self, text: str) -> None:
        self.get_logger().error(text)
        self.status = (DiagnosticStatus.ERROR, text)
        self._publish_diagnostics()
        self.exit_code = 2
        self.done = True

    def _finish(self) -> None:
        elapsed = time.monotonic() - self.wall_start
        simulated = self.sim.t
        timing = ''
        if self.answer_s:
            answer, integrate = np.array(self.answer_s) * 1e3, np.array(self.integrate_s) * 1e3
            timing = (f'; graph answer p50 {np.percentile(answer, 50):.2f} ms, p99 '
                      f'{np.percentile(answer, 99):.2f} ms; integration p50 {np.percentile(integrate, 50):.3f} ms')
        self.get_logger().info(f'finished: {simulated:.2f} s simulated in {elapsed:.2f} s wall '
                               f'({simulated / max(elapsed, 1e-9):.1f}x real time), {self.counts}{timing}')
        self.status = (DiagnosticStatus.OK, 'finished')
        self._publish_diagnostics()
        self.done = True

    def write_latency_report(self) -> None:
        if not self.latency_report or not self.latencies_ns:
            return
        lat = np.array(self.latencies_ns) * 1e-6
        report = {'samples': int(lat.size), 'p50_ms': float(np.percentile(lat, 50)),
                  'p90_ms': float(np.percentile(lat, 90)), 'p99_ms': float(np.percentile(lat, 99)),
                  'max_ms': float(lat.max())}
        with open(self.latency_report, 'w', encoding='utf-8') as stream:
            json.dump(report, stream)

    def _publish_diagnostics(self) -> None:
        level, text = self.status
        status = DiagnosticStatus(level=level, name='ballplate/sim', message=text, hardware_id='simulator')
        status.values = [KeyValue(key=k, value=str(v)) for k, v in self.counts.items()]
        status.values.append(KeyValue(key='sim_time_s', value=f'{self.sim.t:.3f}'))
        status.values.extend(KeyValue(key=f'event.{k}', value=str(v)) for k, v in self.sim.events.items())
        array = DiagnosticArray(status=[status])
        array.header.stamp = ns_to_stamp(self._now_ns())
        self.pub_diag.publish(array)


def main(args=None) -> int:
    return run_node(SimNode, args, on_exit=lambda node: node.write_latency_report())


if __name__ == '__main__':
    raise SystemExit(main())
