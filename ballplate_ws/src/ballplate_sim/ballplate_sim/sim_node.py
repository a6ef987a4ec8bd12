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
  the latency from a sample's stamp to its command's arrival is measured. A command older than
  ``realtime_command_timeout`` is stale and ``realtime_stale_policy`` applies to its joint
  (zero torque, or a PD that levels the plate from the joint state; docs/graph.md, "Stalls").

Commands are judged by ballplate_common.command_gate: a non-finite effort is rejected (the last
good command stays), and a command must carry the stamp of a sample this simulator published
(lockstep: the step's; real time: the current period's or the one before). Rejections are
counted in /diagnostics and the exit summary and logged (throttled) with the stamp and window.

Virtual camera (``camera.enable``; docs/vision.md, "Camera in the loop"): renders what the
overhead camera sees (``ballplate_sim.camera.VirtualCamera``) and publishes ``camera/image_raw``
(bgr8) and ``camera/camera_info`` at ``camera.rate`` Hz of simulated time, stamped with the
frame's time (the middle of the exposure, where the renderer evaluates the state). Frame j is
taken at j / rate rounded to the plant step grid (dt, 1 ms by default: at 120 Hz the frames are
8 or 9 ms apart, each within dt/2 of its nominal time). In lockstep each control period is
integrated in pieces up to each frame inside it, the frame is published, and the next sample
goes out only once the vision estimate (``ball/state``) of the period's last frame has come back
(or ``camera.estimate_timeout`` has passed, e.g. with the ball lost): so the controllers answering
sample k have the estimate of the newest frame <= t_k. In real time a camera timer renders at the
plant state advanced to now.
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
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState

from ballplate_common import cdr
from ballplate_common import interfaces as itf
from ballplate_common.command_gate import FUTURE, NO_SAMPLE, STALE, UNMATCHED, CommandGate
from ballplate_common.rosutil import (declare, declare_plant_params, ns_to_stamp, run_node,
                                     steady_clock, stream_qos)
from ballplate_common.stale_policy import StaleCommandPolicy
from ballplate_sim.integrator import PlantSim, diverged
from ballplate_sim.sensors import BallSensor

COMMAND_QOS = stream_qos()
#: rejections for a stamp that answers no current sample (lockstep: a late answer, not an error)
STAMP_REASONS = (STALE, FUTURE, UNMATCHED, NO_SAMPLE)
# Samples go out reliable (a reliable writer serves best-effort readers too); controllers read
# them with qos_profile_sensor_data like any sensor stream.
SAMPLE_QOS = stream_qos()
#: Wall seconds the graph must have been ready before t = 0 (endpoint matching settles).
START_SETTLE_S = 0.5
CLOCK_QOS = stream_qos()
# Frames: reliable (a lockstep frame lost on the wire would cost a re-send) but a bounded history,
# 1 s of frames (28 MB): a reader that falls behind (the vision node in an open-loop run on a busy
# machine lagged 0.5 s; the recorder with --record-images) catches up on them, one further behind
# loses the oldest; KEEP_LAST never holds the loop back.
IMAGE_QOS = QoSProfile(depth=120, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


def frame_steps(rate_hz: float, dt: float, after_step: int, last_step: int) -> list[tuple[int, int]]:
    """(frame index j, plant step) of the frames taken in plant steps after_step < step <= last_step.

    Frame j is at j / rate_hz, rounded to the nearest plant step; the rounding error is at most
    dt / 2. rate_hz <= 1 / dt keeps every frame on a step of its own. after_step = -1 includes
    the frame at t = 0.
    """
    steps_per_frame = 1.0 / (rate_hz * dt)
    j = max(0, int(math.floor(after_step / steps_per_frame)) - 1)
    out = []
    while True:
        step = int(round(j * steps_per_frame))
        if step > last_step:
            return out
        if step > after_step:
            out.append((j, step))
        j += 1


def parse_intervals(text: str, name: str) -> list[tuple[float, float]]:
    """'a:b,c:d' (seconds) -> [(a, b), (c, d)]; empty -> []."""
    out = []
    for item in filter(None, (part.strip() for part in text.split(','))):
        try:
            start, end = (float(v) for v in item.split(':'))
        except ValueError:
            raise ValueError(f'{name}: {item!r} is not start:end (seconds)') from None
        if not (math.isfinite(start) and math.isfinite(end) and 0 <= start < end):
            raise ValueError(f'{name}: interval {item!r} needs 0 <= start < end')
        out.append((start, end))
    return out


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
        # 0.3 s hold, then level: the best of bench/bench_stall.py (docs/graph.md, "Stalls"): holding
        # a ball at rest is exact and the circle's plate swings on small torques, which levelling
        # stops (ball lost); beyond the hold the levelled plate lets a resting ball stay ~1 s
        self.realtime_timeout = declare(self, 'realtime_command_timeout', 0.3, 'Realtime: the last command '
                                        'is held this long (s); an older one is stale and '
                                        'realtime_stale_policy applies.', (0.001, 10.0))
        self.stale_policy = declare(self, 'realtime_stale_policy', 'level', 'Realtime, a joint whose command '
                                    'is stale: zero (no torque: the plate falls with the ball) or level (a PD '
                                    'on the joint state levels the plate, as a driver could; the ball coasts). '
                                    'docs/graph.md, "Stalls".', choices=('zero', 'level'))
        level_bw = declare(self, 'level.bandwidth', 30.0, 'Realtime, stale policy level: natural frequency '
                           '(rad/s, critically damped) of the levelling PD; its gains come from the plate '
                           'inertias, kp = I w^2, kd = 2 I w.', (1.0, 200.0))
        self.load_tc = declare(self, 'level.load_time_constant', 1.0, 'Realtime, stale policy level: time '
                               'constant (s) of the running mean of each joint\'s accepted commands, held as '
                               'the levelling PD\'s feed-forward (the static load: the ball\'s weight '
                               'where it rests); 0: none.', (0.0, 60.0))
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
        self.camera_enable = declare(self, 'camera.enable', False, 'Render the virtual camera and publish '
                                     'camera/image_raw and camera/camera_info.', read_only=True)
        self.camera_rate = declare(self, 'camera.rate', 120.0, 'Frame rate, Hz of simulated time.', (1.0, 1000.0),
                                   read_only=True)
        camera_config = declare(self, 'camera.config', '', 'Camera YAML (the schema calibrate writes); '
                                'empty: the nominal camera 0.48 m above the plate.', read_only=True)
        self.estimate_timeout = declare(self, 'camera.estimate_timeout', 0.5, 'Lockstep: wall seconds to wait '
                                        'for the vision estimate of a period\'s last frame before the next '
                                        'sample goes out anyway (the ball may be lost).', (0.0, 600.0))
        self.pace_with_vision = declare(self, 'camera.pace_with_vision', False, 'Lockstep with publish_ball_state '
                                        '(camera open loop): wait for each period\'s vision estimate on '
                                        'vision/ball/state as if it were the loop\'s, so the vision node '
                                        'keeps up (it steers nothing).', read_only=True)
        hide_ball = declare(self, 'camera.hide_ball', '', "Simulated intervals 'start:end,...' (s) in which "
                            'the ball is hidden from the camera (a hand over it).', read_only=True)
        init = [declare(self, f'initial.{n}', 0.0, f'Initial {n} (m, rad, m/s, rad/s).', (-1.0, 1.0))
                for n in ('x', 'y', 'theta_x', 'theta_y', 'x_dot', 'y_dot', 'theta_x_dot', 'theta_y_dot')]

        self.n_sub = int(round(self.period / self.dt))
        if abs(self.n_sub * self.dt - self.period) > 1e-9:
            raise ValueError(f'control_period {self.period} is not a multiple of dt {self.dt}')
        self.period_ns = int(round(self.period * 1e9))
        self.sim = PlantSim(self.params, dt=self.dt, q0=np.array(init[:4]), qd0=np.array(init[4:]))
        # Load/compile the numba kernels now, not inside the first real-time step (~0.4 s).
        PlantSim(self.params, dt=self.dt).run((0.0, 0.0), 1)
        self.max_catchup_steps = int(round(declare(
            self, 'realtime_max_catchup', 0.05, 'Real time: the most wall time (s) one tick integrates '
            'after a stall; beyond it simulated time lags the wall clock.', (0.001, 10.0), read_only=True) / self.dt))
        self.sensor = BallSensor.from_params(self.params, self.period, np.random.default_rng(self.seed))
        # the levelling PD about each joint's plate inertia (theta_x about x: I_px; theta_y: I_py)
        self.stale = StaleCommandPolicy((itf.JOINT_X, itf.JOINT_Y), self.realtime_timeout, self.stale_policy,
                                        (self.params.I_px, self.params.I_py), level_bw, self.load_tc)
        # real time: the current sample or the one before; lockstep: exactly the step's stamp
        self.gate = CommandGate((itf.JOINT_X, itf.JOINT_Y), window=1 if self.time_mode == 'lockstep' else 2)
        self.dt_ns = int(round(self.dt * 1e9))
        self.camera = None
        if self.camera_enable:
            self._setup_camera(camera_config, parse_intervals(hide_ball, 'camera.hide_ball'))

        self.pub_joints = self.create_publisher(JointState, itf.TOPIC_JOINT_STATES, SAMPLE_QOS)
        self.pub_ball = self.create_publisher(Odometry, itf.TOPIC_BALL_STATE, SAMPLE_QOS) if self.publish_ball_state else None
        # Ground truth is published only where ball/state is not already the truth (a noisy or
        # delayed sensor, or a vision node providing ball/state): one message less per step.
        self.truth_differs = not self.publish_ball_state or self.sensor.delay_samples > 0 or bool(
            self.sensor.position_noise_std or self.sensor.velocity_noise_std)
        self.pub_truth = self.create_publisher(Odometry, itf.TOPIC_GROUND_TRUTH, SAMPLE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.pub_clock = self.create_publisher(Clock, '/clock', CLOCK_QOS) if self.time_mode == 'lockstep' else None
        self.create_subscription(JointState, itf.TOPIC_EFFORT_COMMAND, self._on_command, COMMAND_QOS, raw=True)
        # Lockstep with a vision node providing ball/state: its estimates release the next sample.
        # In a camera open loop (the simulator's ball/state steers) they may pace the run too: a
        # vision node left to lag behind 230 frames/s overflowed its transport, and the joint
        # states its eq. 2 needs came late (docs/vision.md, "Camera in the loop").
        self.wait_estimates = self.camera is not None and self.time_mode == 'lockstep' and (
            not self.publish_ball_state or self.pace_with_vision)
        self.estimate_topic = itf.TOPIC_BALL_STATE if not self.publish_ball_state else itf.TOPIC_VISION_ESTIMATE
        if self.camera is not None:
            self.pub_image = self.create_publisher(Image, itf.TOPIC_IMAGE, IMAGE_QOS)
            self.pub_info = self.create_publisher(CameraInfo, itf.TOPIC_CAMERA_INFO, IMAGE_QOS)
            if self.publish_ball_state:
                self.get_logger().warning('camera.enable with publish_ball_state true: the simulator publishes '
                                          'ball/state itself' + (f' and waits for the estimates on {self.estimate_topic}'
                                                                 if self.wait_estimates else
                                                                 ' and does not wait for vision estimates'))
        if self.wait_estimates:
            self.create_subscription(Odometry, self.estimate_topic, self._on_estimate, SAMPLE_QOS, raw=True)

        self.k = 0
        self.commands = {}            # lockstep: joint -> effort for the current step
        self.reject_logged = {}       # reason -> wall time of the last rejection logged
        self.latencies_ns = []
        self.answer_s = []            # lockstep: wall time from a step's samples to both commands
        self.integrate_s = []         # wall time of one control period's integration
        self.started = False
        self.ready_since = None
        self.done = False
        self.exit_code = 0
        self.missing_reported = False
        self.sample_sent_wall = 0.0
        self.step_started_wall = 0.0
        self.wall_start = time.monotonic()
        self.counts = {'steps': 0, 'resends': 0, 'late_commands': 0, 'rejected_commands': 0,
                       'rejected_non_finite': 0, 'rejected_stamp': 0, 'rejected_unknown_joint': 0,
                       'rejected_malformed': 0, 'overruns': 0}
        if self.time_mode == 'realtime':
            # ticks with at least one joint's command stale, and the oldest command held (ms)
            self.counts.update(stale_ticks=0, max_command_age_ms=0, max_overrun_ms=0)
        if self.camera is not None:
            self.counts.update(frames=0, frame_resends=0, estimates_missed=0)
        self.awaiting_ns = None       # lockstep: stamp of the frame whose estimate releases the sample
        self.awaiting_since = 0.0
        self.frame_sent_wall = 0.0
        self.last_frame = None        # (image, camera_info), serialised, for re-sends
        self.render_s = []            # wall time to render and publish one frame
        self.estimate_wait_s = []     # lockstep: wall time from a period's last frame to its estimate
        self.status = (DiagnosticStatus.OK, 'waiting for the graph')

        # The simulator is the clock source: its own timers run on the steady clock, never on
        # /clock (which would not advance while it waits).
        steady = steady_clock()
        if self.time_mode == 'lockstep':
            self.create_timer(0.01, self._lockstep_watchdog, clock=steady)
        else:
            self.last_wall = None
            self.create_timer(self.period, self._realtime_tick, clock=steady)
            if self.camera is not None:
                self.create_timer(1.0 / self.camera_rate, self._realtime_camera_tick, clock=steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self.get_logger().info(
            f'sim ready: {self.time_mode}, dt={self.dt}s, period={self.period}s, duration={self.duration}s')

    # ------------------------------------------------------------------ camera
    def _setup_camera(self, config_path: str, hidden: list) -> None:
        from ballplate_sim.camera import RenderConfig, VirtualCamera
        from ballplate_common.camera_model import CameraConfig

        config = CameraConfig.from_yaml(config_path) if config_path else CameraConfig.looking_down()
        config = config.replace(rate_hz=float(self.camera_rate))
        if self.camera_rate * self.dt > 1.0 + 1e-12:
            raise ValueError(f'camera.rate {self.camera_rate} Hz exceeds the plant step rate 1/dt = {1 / self.dt:g} Hz')
        self.camera = VirtualCamera(config, RenderConfig(ball_radius=self.params.r, seed=self.seed))
        self.camera_rng = np.random.default_rng([self.seed, 1])       # noise windows, own stream
        self.hidden = hidden
        info = self.camera.camera_info()
        self.info_msg = CameraInfo(width=int(info['width']), height=int(info['height']),
                                   distortion_model=info['distortion_model'], d=[float(v) for v in info['D']],
                                   k=[float(v) for v in info['K']], r=[float(v) for v in info['R']],
                                   p=[float(v) for v in info['P']])
        self.info_msg.header.frame_id = info['frame_id']
        self.info_cdr = serialize_message(self.info_msg)     # re-stamped per frame (cdr.with_stamp)
        self.frame_id = info['frame_id']
        self.get_logger().info(f'virtual camera: {info["width"]}x{info["height"]} at {self.camera_rate:g} Hz, '
                               f'{config_path or "nominal camera"}, frames on the {self.dt * 1e3:g} ms step grid')

    def _publish_frame(self, stamp_ns: int) -> None:
        """Render the plant's present state as the frame stamped stamp_ns and publish it."""
        t0 = time.monotonic()
        t = stamp_ns * 1e-9
        visible = not any(start <= t < end for start, end in self.hidden)
        img = self.camera.render(self.sim.q, self.sim.qd, self.camera_rng, ball_visible=visible)
        frame = cdr.encode_image(stamp_ns, self.frame_id, int(img.shape[0]), int(img.shape[1]), 'bgr8',
                                 int(img.shape[1] * 3), img.tobytes())
        info = cdr.with_stamp(self.info_cdr, stamp_ns)
        self.pub_image.publish(frame)
        self.pub_info.publish(info)
        self.last_frame = (frame, info)
        self.counts['frames'] += 1
        self.frame_sent_wall = time.monotonic()
        self.render_s.append(self.frame_sent_wall - t0)

    def _integrate_with_frames(self, tau, first_step: int, n_steps: int) -> None:
        """Integrate n_steps from plant step first_step, stopping at each frame time to render it."""
        if self.camera is None:
            self.sim.run(tau, n_steps)
            return
        done = 0
        for _, step in frame_steps(self.camera_rate, self.dt, first_step, first_step + n_steps):
            self.sim.run(tau, step - first_step - done)
            done = step - first_step
            self._frame_taken(step * self.dt_ns)
        self.sim.run(tau, n_steps - done)

    def _frame_taken(self, stamp_ns: int) -> None:
        self._publish_frame(stamp_ns)
        if self.wait_estimates:
            self.awaiting_ns = stamp_ns
            self.awaiting_since = self.frame_sent_wall

    def _on_estimate(self, data: bytes) -> None:
        try:
            stamp_ns = cdr.decode_odometry(data).stamp_ns
        except ValueError as exc:
            self.get_logger().error(f'vision estimate not readable: {exc}', throttle_duration_sec=2.0)
            return
        if self.awaiting_ns is None or stamp_ns < self.awaiting_ns:
            return
        self.estimate_wait_s.append(time.monotonic() - self.awaiting_since)
        self.awaiting_ns = None
        self._after_period()

    # ------------------------------------------------------------------ samples
    def _now_ns(self) -> int:
        return self.k * self.period_ns if self.time_mode == 'lockstep' else self.get_clock().now().nanoseconds

    def _make_samples(self, stamp_ns: int) -> None:
        """Measure once per step (a re-send repeats the same messages, noise draws included).
        The messages are serialised by ballplate_common.cdr: rclpy's conversion cost ~35 µs a
        step here (an Odometry ~26 µs), a third of the step's integration."""
        q, qd = self.sim.q, self.sim.qd
        self.samples = []
        if self.pub_clock is not None:
            self.samples.append((self.pub_clock, cdr.encode_clock(stamp_ns)))
        if self.pub_ball is not None:
            t_meas, pos, vel = self.sensor.measure(stamp_ns * 1e-9, q[:2], qd[:2])
            self.samples.append((self.pub_ball, self._odometry(int(round(t_meas * 1e9)), pos, vel)))
        if self.truth_differs:
            self.samples.append((self.pub_truth, self._odometry(stamp_ns, q[:2], qd[:2])))
        # joint_states last: it triggers the controllers, whose other inputs are then (usually) in.
        self.samples.append((self.pub_joints, cdr.encode_joint_state(
            stamp_ns, itf.PLATE_FRAME, (itf.JOINT_X, itf.JOINT_Y), (float(q[2]), float(q[3])),
            (float(qd[2]), float(qd[3])), [float(v) for v in self.sim.tau_applied])))

    def _publish_samples(self, stamp_ns: int, fresh: bool = True) -> None:
        if fresh:
            self._make_samples(stamp_ns)
            self.gate.sample_published(stamp_ns)
        for publisher, msg in self.samples:
            # a re-send is for the readers that must answer; ground truth (for the recorder,
            # over a reliable link) goes out once per sample
            if fresh or publisher is not self.pub_truth:
                publisher.publish(msg)

    @staticmethod
    def _odometry(stamp_ns: int, pos, vel) -> bytes:
        return cdr.encode_odometry(stamp_ns, itf.PLATE_FRAME, itf.BALL_FRAME,
                                   (float(pos[0]), float(pos[1]), 0.0), (0.0, 0.0, 0.0, 1.0),
                                   (float(vel[0]), float(vel[1]), 0.0))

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
        lockstep = self.time_mode == 'lockstep'
        for name, effort in zip(msg.name, msg.effort):
            verdict = self.gate.judge(name, effort, stamp_ns)
            if not verdict:
                if lockstep and verdict.reason in STAMP_REASONS:
                    # an answer to an earlier (re-sent) step: normal in lockstep, not applied
                    self.counts['late_commands'] += 1
                else:
                    # rejected, never stored: the last good command stays in force
                    self._reject('stamp' if verdict.reason in STAMP_REASONS else verdict.reason,
                                 lambda: self.gate.describe(name, effort, stamp_ns, verdict))
                continue
            if lockstep:
                if self.started:
                    self.commands[name] = float(effort)
            else:
                now_ns = self.get_clock().now().nanoseconds
                wall = time.monotonic()
                self.stale.accepted(name, float(effort), wall)
                self.latencies_ns.append(now_ns - stamp_ns)
        if (lockstep and self.started and self.awaiting_ns is None
                and len(self.commands) == 2):
            self._lockstep_advance()

    def _reject(self, reason: str, text) -> None:
        """Count a rejected command; log it (text: a string, or a callable making it) at most every
        2 s per reason, so a rogue at hundreds of Hz costs the loop no string formatting."""
        self.counts['rejected_commands'] += 1
        self.counts[f'rejected_{reason}'] += 1
        wall = time.monotonic()
        if wall - self.reject_logged.get(reason, -math.inf) >= 2.0:
            self.reject_logged[reason] = wall
            self.get_logger().warning(text() if callable(text) else text)

    # ------------------------------------------------------------------ lockstep
    def _ready_to_start(self, wall: float) -> bool:
        """The graph has been ready for START_SETTLE_S: a reader counted by discovery may still be
        matching its writer, and the first samples would not reach it (seen: the recorder)."""
        if not self._graph_ready():
            self.ready_since = None
            return False
        if self.ready_since is None:
            self.ready_since = wall
        return wall - self.ready_since >= START_SETTLE_S

    def _graph_ready(self) -> bool:
        ready = (self.count_subscribers(itf.TOPIC_JOINT_STATES) >= self.wait_subscribers
                 and self.count_publishers(itf.TOPIC_EFFORT_COMMAND) >= self.wait_publishers)
        # Every stream the run is judged by must have its readers too (the recorder discovers
        # topics one at a time: joint_states alone being subscribed does not mean /clock is).
        if ready and self.pub_ball is not None:
            # a vision node beside a simulator that publishes ball/state (camera open loop) is one
            # of the joint_states and /clock readers but does not read ball/state; it is known by
            # its image subscription (a render-only run has none and waits for every reader)
            vision = self.camera is not None and self.count_subscribers(itf.TOPIC_IMAGE) > 0
            readers = self.wait_subscribers - (1 if vision else 0)
            ready = self.count_subscribers(itf.TOPIC_BALL_STATE) >= readers
        if ready and self.pub_clock is not None:
            ready = self.count_subscribers('/clock') >= self.wait_subscribers
        if ready and self.truth_differs and self.wait_subscribers > 2:
            ready = self.count_subscribers(itf.TOPIC_GROUND_TRUTH) >= 1
        if ready and self.wait_estimates:
            # the vision node: reading frames and publishing the ball state the loop waits for
            ready = (self.count_subscribers(itf.TOPIC_IMAGE) >= 1
                     and self.count_publishers(self.estimate_topic) >= 1)
        return ready

    def _lockstep_watchdog(self) -> None:
        if self.done:
            return
        wall = time.monotonic()
        if not self.started:
            if self._ready_to_start(wall):
                self.started = True
                self.status = (DiagnosticStatus.OK, 'running (lockstep)')
                self.get_logger().info('graph ready: starting lockstep at t=0')
                self.wall_start = wall
                if self.camera is not None:
                    self._frame_taken(0)                 # the frame at t = 0 precedes sample 0
                self._release_period()
            elif wall - self.wall_start > self.startup_timeout:
                self._fail(f'graph not ready after {self.startup_timeout:.0f} s: '
                           f'{self.count_subscribers(itf.TOPIC_JOINT_STATES)} joint_states readers, '
                           f'{self.count_publishers(itf.TOPIC_EFFORT_COMMAND)} command writers')
            return
        if self.awaiting_ns is not None:
            if wall - self.awaiting_since > self.estimate_timeout:
                self.counts['estimates_missed'] += 1
                if self.counts['estimates_missed'] == 1:
                    self.get_logger().warning(f'no vision estimate for the frame at '
                                              f'{self.awaiting_ns * 1e-9:.3f} s after {self.estimate_timeout} s '
                                              '(ball lost?): going on without it (counted in estimates_missed)')
                self.awaiting_ns = None
                self._after_period()
            elif wall - self.frame_sent_wall > self.resend_period:
                self.counts['frame_resends'] += 1
                self.pub_image.publish(self.last_frame[0])
                self.pub_info.publish(self.last_frame[1])
                self.frame_sent_wall = wall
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
        self.commands = {}
        t_run = time.monotonic()
        self._integrate_with_frames(tau, self.k * self.n_sub, self.n_sub)   # includes rendering
        self.integrate_s.append(time.monotonic() - t_run)
        self.k += 1
        self.counts['steps'] += 1
        if not self.sim_ok():
            return
        self._release_period()

    def _release_period(self) -> None:
        """Send the next sample, or wait until the vision estimate of the last frame is back."""
        if self.awaiting_ns is None:
            self._after_period()

    def _after_period(self) -> None:
        if self.duration and self.k * self.period >= self.duration - 1e-12:
            # The final sample is published so the record ends at `duration`; nobody must answer it.
            self._publish_samples(self._now_ns())
            self._finish()
            return
        self._send_step()

    # ------------------------------------------------------------------ realtime
    def _realtime_advance(self, wall: float) -> int:
        """Integrate up to wall time under the held commands; the number of plant steps taken."""
        if self.last_wall is None:
            self.last_wall = wall
            self.wall_start = wall
            return 0
        n = int(round((wall - self.last_wall) / self.dt))
        if n <= 0:
            return 0
        self.last_wall += n * self.dt
        if n > self.max_catchup_steps:
            # The process stalled (scheduler, swap): integrating the whole gap open loop under a
            # stale command would fling the ball; let simulated time lag the wall clock instead.
            self.counts['overruns'] += 1
            self.counts['max_overrun_ms'] = max(self.counts['max_overrun_ms'], int((n - self.n_sub) * self.dt * 1e3))
            self.get_logger().warning(f'real-time step overran by {(n - self.n_sub) * self.dt * 1e3:.0f} ms; '
                                      f'simulated time drops {(n - self.max_catchup_steps) * self.dt * 1e3:.0f} ms',
                                      throttle_duration_sec=2.0)
            n = self.max_catchup_steps
        self.sim.run(self._realtime_torques(wall), n)
        return n

    def _realtime_torques(self, wall: float) -> tuple:
        """Each joint's last accepted command while it is fresh; once older than
        realtime_command_timeout, the stale policy: zero, or level (PD to the plate's zero angle
        from the joint state, held over the tick as a driver's cycle would, plus the running mean
        of the joint's commands as feed-forward)."""
        tau, stale = [], False
        for i, joint in enumerate((itf.JOINT_X, itf.JOINT_Y)):
            age = self.stale.age(joint, wall)
            if math.isfinite(age) and self.started:
                self.counts['max_command_age_ms'] = max(self.counts['max_command_age_ms'], int(age * 1e3))
            torque, joint_stale = self.stale.torque(i, wall, float(self.sim.q[2 + i]), float(self.sim.qd[2 + i]))
            tau.append(torque)
            stale = stale or joint_stale
        if stale and self.started:
            self.counts['stale_ticks'] += 1
        return tuple(tau)

    def _realtime_camera_tick(self) -> None:
        if self.done or self.last_wall is None:
            return
        self._realtime_advance(time.monotonic())
        if self.sim_ok():
            self._publish_frame(self.get_clock().now().nanoseconds)

    def _realtime_tick(self) -> None:
        if self.done:
            return
        wall = time.monotonic()
        if not self.started:
            # As in lockstep, the plant starts once the graph listens and answers: a ball
            # released before the controllers are up would roll away under zero torque.
            if self._ready_to_start(wall):
                self.started = True
                self.status = (DiagnosticStatus.OK, 'running (real time)')
                self.get_logger().info('graph ready: starting in real time')
            elif wall - self.wall_start > self.startup_timeout:
                self._fail('graph not ready after %.0f s' % self.startup_timeout)
                return
            else:
                # no samples before the start: a controller would run its law (and integrate the
                # NN-PID's error) against a plate that is not moving yet
                return
        first = self.last_wall is None
        if self._realtime_advance(wall) > 0:
            self.counts['steps'] += 1
        if not first and not self.sim_ok():
            return
        self._publish_samples(self.get_clock().now().nanoseconds)
        if self.duration and wall - self.wall_start >= self.duration:
            self._finish()

    # ------------------------------------------------------------------ ending
    def sim_ok(self) -> bool:
        q = self.sim.q
        if diverged(q):
            self._fail(f'plant state diverged at t={self.sim.t:.3f}s: q={q.tolist()}')
            return False
        return True

    def _fail(self, text: str) -> None:
        self.get_logger().error(text)
        self.get_logger().info(f'stopped at {self.sim.t:.2f} s simulated: {self.counts}')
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
        if self.render_s:
            render = np.array(self.render_s) * 1e3
            timing += (f'; frame render+publish p50 {np.percentile(render, 50):.3f} ms, '
                       f'p99 {np.percentile(render, 99):.3f} ms')
        if self.estimate_wait_s:
            wait = np.array(self.estimate_wait_s) * 1e3
            timing += (f'; frame-to-estimate p50 {np.percentile(wait, 50):.2f} ms, '
                       f'p99 {np.percentile(wait, 99):.2f} ms')
        self.get_logger().info(f'finished: {simulated:.2f} s simulated in {elapsed:.2f} s wall '
                               f'({simulated / max(elapsed, 1e-9):.1f}x real time), {self.counts}{timing}')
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
