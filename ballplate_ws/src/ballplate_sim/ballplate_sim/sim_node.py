"""Simulator node: the plant standing in for the Dynamixel driver and the camera.

Publishes ``plate/joint_states`` (what the driver would), ``ball/state`` (what the vision node
would; truth plus the profile's noise and delay) and ``ground_truth/ball/state``; consumes
``plate/effort_command``. Two time modes (docs/graph.md, "Time"): ``lockstep`` (publishes
``/clock`` and the samples of step k, integrates one control period once both joints' commands
stamped k are in; deterministic, as fast as the graph answers) and ``realtime`` (a wall timer
steps the plant under the last commands, zero-order hold; a stale one is replaced by
``realtime_stale_policy``, docs/graph.md, "Stalls"; latencies measured). What goes out when, re-sends,
timeouts and overruns are decided by the pure ``ballplate_sim.scheduler``; this node wires it to
timers on the steady clock, subscriptions and publishers. The run starts once the graph is ready
(``ballplate_sim.readiness``: the ``wait_for.readers`` / ``wait_for.writers`` lists, or with both
empty the rule of ``wait_for_subscribers`` / ``wait_for_command_publishers``).

Commands are judged by ballplate_common.command_gate: a non-finite effort is rejected (the last
good command stays), and a command must carry the stamp of a sample this simulator published
(lockstep: the step's; real time: the current period's or the one before). Rejections are
counted in /diagnostics and the exit summary and logged (throttled) with the stamp and window.

Virtual camera (``camera.enable``; docs/vision.md, "Camera in the loop"): renders what the
overhead camera sees (``ballplate_sim.camera.VirtualCamera``) and publishes ``camera/image_raw``
(bgr8) and ``camera/camera_info`` at ``camera.rate`` Hz of simulated time, stamped with the
frame's time, on the plant step grid (``scheduler.frame_steps``). In lockstep the next sample
waits for the vision estimate of the period's last frame (so the controllers answering sample k
have the estimate of the newest frame <= t_k); in real time a camera timer renders the plant
state advanced to now.
"""

from __future__ import annotations

import json
import math
import time
from functools import partial
from typing import TYPE_CHECKING

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState

from ballplate_common import cdr
from ballplate_common import interfaces as itf
from ballplate_common.command_gate import FUTURE, NO_SAMPLE, STALE, UNMATCHED, CommandGate
from ballplate_common.rosutil import RefusedToStart, ns_to_stamp, run_node, steady_clock, stream_qos
from ballplate_common.stale_policy import StaleCommandPolicy
from ballplate_sim import readiness, samples
from ballplate_sim.integrator import PlantSim, diverged
from ballplate_sim.samples import JOINTS, FrameSource
from ballplate_sim.scheduler import (
    START,
    START_SETTLE_S,
    TIMEOUT,
    LockstepScheduler,
    RealtimeScheduler,
    StartGate,
    frame_steps,  # noqa: F401 - re-exported: tests/test_camera_loop.py imports it here
)
from ballplate_sim.sensors import BallSensor
from ballplate_sim.sim_params import declare_sim_params
from ballplate_sim.sim_report import latency_report, timing_summary

if TYPE_CHECKING:
    from rclpy.publisher import Publisher

    from ballplate_sim.camera import VirtualCamera

COMMAND_QOS = stream_qos()
#: rejections for a stamp that answers no current sample (lockstep: a late answer, not an error)
STAMP_REASONS = (STALE, FUTURE, UNMATCHED, NO_SAMPLE)
# Samples go out reliable (a reliable writer serves best-effort readers too); controllers read
# them with qos_profile_sensor_data like any sensor stream.
SAMPLE_QOS = stream_qos()
CLOCK_QOS = stream_qos()
# Frames: reliable (a lockstep frame lost on the wire would cost a re-send) but a bounded history,
# 1 s of frames (28 MB): a reader that falls behind (the vision node in an open-loop run on a busy
# machine lagged 0.5 s; the recorder with --record-images) catches up on them, one further behind
# loses the oldest; KEEP_LAST never holds the loop back.
IMAGE_QOS = QoSProfile(depth=120, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__('sim')
        cfg = self.cfg = declare_sim_params(self)
        self.dt, self.params = cfg.dt, cfg.plant
        lockstep = cfg.lockstep
        try:
            self.needs = readiness.parse_needs(cfg.wait_readers, readiness.READERS, 'wait_for.readers', self._resolve)
            self.needs += readiness.parse_needs(cfg.wait_writers, readiness.WRITERS, 'wait_for.writers', self._resolve)
        except ValueError as exc:
            raise RefusedToStart(f'{self.get_name()}: error: {exc}') from None

        self.sim = PlantSim(self.params, dt=self.dt, q0=np.array(cfg.initial[:4]), qd0=np.array(cfg.initial[4:]))
        # Load/compile the numba kernels now, not inside the first real-time step (~0.4 s).
        PlantSim(self.params, dt=self.dt).run((0.0, 0.0), 1)
        self.sensor = BallSensor.from_params(self.params, cfg.period, np.random.default_rng(cfg.seed))
        # real time: the current sample or the one before; lockstep: exactly the step's stamp
        self.gate = CommandGate(JOINTS, window=1 if lockstep else 2)
        self.camera: VirtualCamera | None = None
        self.pub_image: Publisher | None = None
        self.pub_info: Publisher | None = None
        self.last_frame: tuple[bytes, bytes] | None = None  # (image, camera_info), serialised, for re-sends
        if cfg.camera_enable:
            self._setup_camera()

        self.pub_joints = self.create_publisher(JointState, itf.TOPIC_JOINT_STATES, SAMPLE_QOS)
        self.pub_ball = (
            self.create_publisher(Odometry, itf.TOPIC_BALL_STATE, SAMPLE_QOS) if cfg.publish_ball_state else None
        )
        # Ground truth is published only where ball/state is not already the truth (a noisy or
        # delayed sensor, or a vision node providing ball/state): one message less per step.
        self.truth_differs = (
            not cfg.publish_ball_state
            or self.sensor.delay_samples > 0
            or bool(self.sensor.position_noise_std or self.sensor.velocity_noise_std)
        )
        self.pub_truth = self.create_publisher(Odometry, itf.TOPIC_GROUND_TRUTH, SAMPLE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.pub_clock = self.create_publisher(Clock, '/clock', CLOCK_QOS) if lockstep else None
        self.publisher_of = {
            samples.CLOCK: self.pub_clock,
            samples.BALL: self.pub_ball,
            samples.TRUTH: self.pub_truth,
            samples.JOINT_STATES: self.pub_joints,
        }
        self.create_subscription(JointState, itf.TOPIC_EFFORT_COMMAND, self._on_command, COMMAND_QOS, raw=True)
        # Lockstep with a vision node providing ball/state: its estimates release the next sample.
        # In a camera open loop (the simulator's ball/state steers) they may pace the run too: a
        # vision node left to lag behind 230 frames/s overflowed its transport, and the joint
        # states its eq. 2 needs came late (docs/vision.md, "Camera in the loop").
        self.wait_estimates = (
            self.camera is not None and lockstep and (not cfg.publish_ball_state or cfg.pace_with_vision)
        )
        self.estimate_topic = itf.TOPIC_BALL_STATE if not cfg.publish_ball_state else itf.TOPIC_VISION_ESTIMATE
        if self.camera is not None:
            self.pub_image = self.create_publisher(Image, itf.TOPIC_IMAGE, IMAGE_QOS)
            self.pub_info = self.create_publisher(CameraInfo, itf.TOPIC_CAMERA_INFO, IMAGE_QOS)
            if cfg.publish_ball_state:
                waits = (
                    f' and waits for the estimates on {self.estimate_topic}'
                    if self.wait_estimates
                    else ' and does not wait for vision estimates'
                )
                self.get_logger().warning(
                    'camera.enable with publish_ball_state true: the simulator publishes ball/state itself' + waits
                )
        if self.wait_estimates:
            self.create_subscription(Odometry, self.estimate_topic, self._on_estimate, SAMPLE_QOS, raw=True)

        self.reject_logged: dict[str, float] = {}  # reason -> wall time of the last rejection logged
        self.latencies_ns: list[int] = []
        self.latency_stamps_ns: list[int] = []  #: the sample stamp of each latency
        self.render_s: list[float] = []  # wall time to render and publish one frame
        self.done = False
        self.exit_code = 0
        self.counts = {
            'steps': 0,
            'resends': 0,
            'late_commands': 0,
            'rejected_commands': 0,
            'rejected_non_finite': 0,
            'rejected_stamp': 0,
            'rejected_unknown_joint': 0,
            'rejected_malformed': 0,
            'overruns': 0,
        }
        if not lockstep:
            # ticks with at least one joint's command stale, and the oldest command held (ms)
            self.counts.update(stale_ticks=0, max_command_age_ms=0, max_overrun_ms=0)
        if self.camera is not None:
            self.counts.update(frames=0, frame_resends=0, estimates_missed=0)
        self.status = (DiagnosticStatus.OK, 'waiting for the graph')
        self.start_gate = StartGate(START_SETTLE_S, cfg.startup_timeout, since=time.monotonic())

        # The simulator is the clock source: its own timers run on the steady clock, never on
        # /clock (which would not advance while it waits).
        steady = steady_clock()
        self.scheduler: LockstepScheduler | RealtimeScheduler
        if lockstep:
            self.scheduler = LockstepScheduler(
                self,
                time.monotonic,
                self.counts,
                joints=JOINTS,
                period_ns=cfg.period_ns,
                n_sub=cfg.n_sub,
                dt=self.dt,
                duration_s=cfg.duration,
                command_timeout_s=cfg.command_timeout,
                resend_period_s=cfg.resend_period,
                on_missing=cfg.on_missing,
                frame_rate_hz=cfg.camera_rate if self.camera is not None else None,
                wait_estimates=self.wait_estimates,
                estimate_timeout_s=cfg.estimate_timeout,
            )
            self.create_timer(0.01, self._lockstep_tick, clock=steady)
        else:
            # the levelling PD about each joint's plate inertia (theta_x about x: I_px; theta_y: I_py)
            stale = StaleCommandPolicy(
                JOINTS,
                cfg.realtime_timeout,
                cfg.stale_policy,
                (self.params.I_px, self.params.I_py),
                cfg.level_bandwidth,
                cfg.load_time_constant,
            )
            self.scheduler = RealtimeScheduler(
                self,
                self.counts,
                stale=stale,
                dt=self.dt,
                n_sub=cfg.n_sub,
                max_catchup_steps=cfg.max_catchup_steps,
                duration_s=cfg.duration,
            )
            self.create_timer(cfg.period, self._realtime_tick, clock=steady)
            if self.camera is not None:
                self.create_timer(1.0 / cfg.camera_rate, self._realtime_camera_tick, clock=steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self.get_logger().info(
            f'sim ready: {cfg.time_mode}, dt={cfg.dt}s, period={cfg.period}s, '
            f'duration={cfg.duration}s; waiting for {self._describe_needs()}'
        )

    # ------------------------------------------------------------------ graph readiness
    def _resolve(self, topic: str) -> str:
        """A topic name as this node's own publishers and subscriptions resolve it (namespace, remaps)."""
        try:
            return self.resolve_topic_name(topic)
        except Exception as exc:  # noqa: BLE001 - rclpy raises its own types for an invalid name
            raise ValueError(f'{topic!r} is not a valid topic name ({exc})') from None

    def _current_needs(self) -> list:
        if self.needs:
            return self.needs
        # no wait lists: today's rule from the counts (a command line written before the lists)
        vision_beside = self.camera is not None and self.count_subscribers(itf.TOPIC_IMAGE) > 0
        legacy = readiness.legacy_needs(
            self.cfg.wait_subscribers,
            self.cfg.wait_publishers,
            lockstep=self.cfg.lockstep,
            publishes_ball_state=self.pub_ball is not None,
            truth_differs=self.truth_differs,
            estimate_topic=self.estimate_topic if self.wait_estimates else None,
            vision_beside=vision_beside,
        )
        return [readiness.Need(n.kind, self._resolve(n.topic), n.count) for n in legacy]

    def _describe_needs(self) -> str:
        text = ', '.join(str(need) for need in self._current_needs())
        if self.needs:
            return text
        text += ' (from wait_for_subscribers and wait_for_command_publishers'
        if self.camera is not None and self.pub_ball is not None:
            text += '; ball/state one reader less once camera/image_raw has one: a vision node'
        return text + ')'

    def _count(self, kind: str, topic: str) -> int:
        observers = self.cfg.wait_observers
        if not observers:
            return self.count_subscribers(topic) if kind == readiness.READERS else self.count_publishers(topic)
        infos = (
            self.get_subscriptions_info_by_topic(topic)
            if kind == readiness.READERS
            else self.get_publishers_info_by_topic(topic)
        )
        return readiness.count_endpoints(
            ((i.node_namespace, i.node_name) for i in infos), observers, self.get_namespace()
        )

    def _poll_start(self, wall: float) -> bool:
        """Whether the run has started; starts it once the graph has been ready START_SETTLE_S."""
        if self.scheduler.started:
            return True
        missing = readiness.unmet(self._current_needs(), self._count)
        verdict = self.start_gate.poll(not missing, wall)
        if verdict == START:
            self.status = (DiagnosticStatus.OK, f'running ({"lockstep" if self.cfg.lockstep else "real time"})')
            self.get_logger().info(
                'graph ready: starting ' + ('lockstep at t=0' if self.cfg.lockstep else 'in real time')
            )
            self.scheduler.start(wall)
            return True
        if verdict == TIMEOUT:
            missing_text = readiness.describe_unmet(missing)
            self.fail_run(f'graph not ready after {self.cfg.startup_timeout:.0f} s: {missing_text}')
        return False

    # ------------------------------------------------------------------ timers
    def _lockstep_tick(self) -> None:
        if self.done:
            return
        wall = time.monotonic()
        if self.scheduler.started:
            self.scheduler.tick(wall)
        else:
            self._poll_start(wall)

    def _realtime_tick(self) -> None:
        # As in lockstep, the plant starts once the graph listens and answers: a ball released
        # before the controllers are up would roll away under zero torque. And no samples before
        # the start: a controller would run its law (and integrate the NN-PID's error) against a
        # plate that is not moving yet.
        wall = time.monotonic()
        if not self.done and self._poll_start(wall):
            self.scheduler.tick(wall)

    def _realtime_camera_tick(self) -> None:
        if not self.done and isinstance(self.scheduler, RealtimeScheduler):
            self.scheduler.camera_tick(time.monotonic())

    # ------------------------------------------------------------------ camera
    def _setup_camera(self) -> None:
        from ballplate_common.camera_model import CameraConfig
        from ballplate_sim.camera import RenderConfig, VirtualCamera

        cfg = self.cfg
        config = CameraConfig.from_yaml(cfg.camera_config) if cfg.camera_config else CameraConfig.looking_down()
        self.camera = VirtualCamera(
            config.replace(rate_hz=float(cfg.camera_rate)), RenderConfig(ball_radius=self.params.r, seed=cfg.seed)
        )
        # noise windows: a stream of their own
        self.frames = FrameSource(self.camera, np.random.default_rng([cfg.seed, 1]), cfg.hidden)
        info = self.camera.camera_info()
        info_msg = CameraInfo(
            width=int(info['width']),
            height=int(info['height']),
            distortion_model=info['distortion_model'],
            d=[float(v) for v in info['D']],
            k=[float(v) for v in info['K']],
            r=[float(v) for v in info['R']],
            p=[float(v) for v in info['P']],
        )
        info_msg.header.frame_id = info['frame_id']
        self.info_cdr = serialize_message(info_msg)  # re-stamped per frame (cdr.with_stamp)
        self.get_logger().info(
            f'virtual camera: {info["width"]}x{info["height"]} at {cfg.camera_rate:g} Hz, '
            f'{cfg.camera_config or "nominal camera"}, frames on the {self.dt * 1e3:g} ms step grid'
        )

    def publish_frame(self, stamp_ns: int) -> None:
        """Render the plant's present state as the frame stamped stamp_ns and publish it."""
        t0 = time.monotonic()
        if self.pub_image is None or self.pub_info is None:
            raise RuntimeError('publish_frame without the virtual camera (camera.enable is false)')
        frame = self.frames.frame(stamp_ns, self.sim.q, self.sim.qd)
        info = cdr.with_stamp(self.info_cdr, stamp_ns)
        self.pub_image.publish(frame)
        self.pub_info.publish(info)
        self.last_frame = (frame, info)
        self.counts['frames'] += 1
        self.render_s.append(time.monotonic() - t0)

    def resend_frame(self) -> None:
        if self.last_frame is None or self.pub_image is None or self.pub_info is None:
            return  # no frame sent yet: nothing to repeat
        self.pub_image.publish(self.last_frame[0])
        self.pub_info.publish(self.last_frame[1])

    def _on_estimate(self, data: bytes) -> None:
        try:
            stamp_ns = cdr.decode_odometry(data).stamp_ns
        except ValueError as exc:
            self.get_logger().error(f'vision estimate not readable: {exc}', throttle_duration_sec=2.0)
            return
        if isinstance(self.scheduler, LockstepScheduler):  # real time waits for no estimate
            self.scheduler.on_estimate(stamp_ns)

    # ------------------------------------------------------------------ plant and samples
    def run_plant(self, tau: tuple, n_steps: int) -> None:
        self.sim.run(tau, n_steps)

    def joint_state(self) -> tuple:
        return self.sim.q[2:], self.sim.qd[2:]

    def ros_now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _now_ns(self) -> int:
        if isinstance(self.scheduler, LockstepScheduler):
            return self.scheduler.now_ns()
        return self.ros_now_ns()

    def publish_samples(self, stamp_ns: int, fresh: bool = True) -> None:
        """The samples of stamp_ns: measured now (fresh), or the last ones again (a re-send)."""
        if fresh:
            self.samples = samples.make_samples(
                stamp_ns,
                self.sim.q,
                self.sim.qd,
                self.sim.tau_applied,
                clock=self.pub_clock is not None,
                sensor=self.sensor if self.pub_ball is not None else None,
                truth=self.truth_differs,
            )
            self.gate.sample_published(stamp_ns)
        for stream, msg in self.samples:
            # a re-send is for the readers that must answer; ground truth (for the recorder,
            # over a reliable link) goes out once per sample
            publisher = self.publisher_of[stream]
            if publisher is not None and (fresh or stream != samples.TRUTH):
                publisher.publish(msg)

    # ------------------------------------------------------------------ commands
    def _on_command(self, data: bytes) -> None:
        if self.done:
            return
        try:
            msg = cdr.decode_joint_state(data)
        except ValueError as exc:
            self._reject('malformed', f'effort command not readable: {exc}')
            return
        if len(msg.name) != len(msg.effort) or not msg.name:
            self._reject('malformed', 'effort command needs equal-length name and effort arrays')
            return
        stamp_ns = msg.stamp_ns
        lockstep = self.cfg.lockstep
        accepted = {}
        for name, effort in zip(msg.name, msg.effort, strict=True):  # equal lengths: checked above
            verdict = self.gate.judge(name, effort, stamp_ns)
            if not verdict:
                if lockstep and verdict.reason in STAMP_REASONS:
                    # an answer to an earlier (re-sent) step: normal in lockstep, not applied
                    self.counts['late_commands'] += 1
                else:
                    # rejected, never stored: the last good command stays in force
                    # the text is made only when it is logged (partial: the call, not its string)
                    self._reject(
                        'stamp' if verdict.reason in STAMP_REASONS else verdict.reason,
                        partial(self.gate.describe, name, effort, stamp_ns, verdict),
                    )
                continue
            if isinstance(self.scheduler, LockstepScheduler):
                accepted[name] = float(effort)
            else:
                self.scheduler.on_command(name, float(effort), time.monotonic())
                self.latencies_ns.append(self.ros_now_ns() - stamp_ns)
                self.latency_stamps_ns.append(stamp_ns)
        if isinstance(self.scheduler, LockstepScheduler):
            self.scheduler.on_commands(accepted)

    def _reject(self, reason: str, text) -> None:
        """Count a rejected command; log it (text: a string, or a callable making it) at most every
        2 s per reason, so a rogue at hundreds of Hz costs the loop no string formatting."""
        self.counts['rejected_commands'] += 1
        self.counts[f'rejected_{reason}'] += 1
        wall = time.monotonic()
        if wall - self.reject_logged.get(reason, -math.inf) >= 2.0:
            self.reject_logged[reason] = wall
            self.get_logger().warning(text() if callable(text) else text)

    # ------------------------------------------------------------------ ending
    def plant_ok(self) -> bool:
        q = self.sim.q
        if diverged(q):
            self.fail_run(f'plant state diverged at t={self.sim.t:.3f}s: q={q.tolist()}')
            return False
        return True

    def log(self, level: str, text: str) -> None:
        getattr(self.get_logger(), level)(text)

    def set_error_status(self, text: str) -> None:
        self.status = (DiagnosticStatus.ERROR, text)

    def fail_run(self, text: str) -> None:
        self.get_logger().error(text)
        self.get_logger().info(f'stopped at {self.sim.t:.2f} s simulated: {self.counts}')
        self.status = (DiagnosticStatus.ERROR, text)
        self._publish_diagnostics()
        self.exit_code = 2
        self.done = True

    def end_run(self) -> None:
        start = self.scheduler.wall_start
        elapsed = 0.0 if start is None else time.monotonic() - start  # None: ended before t = 0
        simulated = self.sim.t
        sched = self.scheduler
        answer, integrate, wait = (
            (sched.answer_s, sched.integrate_s, sched.estimate_wait_s)
            if isinstance(sched, LockstepScheduler)
            else ((), (), ())
        )
        timing = timing_summary(answer, integrate, self.render_s, wait)
        self.get_logger().info(
            f'finished: {simulated:.2f} s simulated in {elapsed:.2f} s wall '
            f'({simulated / max(elapsed, 1e-9):.1f}x real time), {self.counts}{timing}'
        )
        self.status = (DiagnosticStatus.OK, 'finished')
        self._publish_diagnostics()
        self._wait_for_acks()
        self.done = True

    def _wait_for_acks(self, timeout_s: float = 5.0) -> None:
        """Before the process (and its writers) goes: let the reliable readers (the recorder)
        acknowledge the last samples, which a loaded machine may not have delivered yet (in a
        camera open-loop run in CI the recorder was 0.8 s behind at the end: 1 s was too short)."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout_s
        for publisher in self.publishers:
            left = deadline - time.monotonic()
            if left <= 0 or not publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                self.get_logger().warning(f'{publisher.topic_name}: not every reader acknowledged the last messages')
                return

    def write_latency_report(self) -> None:
        if self.cfg.latency_report and self.latencies_ns:
            with open(self.cfg.latency_report, 'w', encoding='utf-8') as stream:
                json.dump(latency_report(self.latencies_ns, self.latency_stamps_ns), stream)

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
