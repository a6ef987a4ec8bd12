"""Vision node: camera frames + plate angles -> ball/state (thin rclpy glue over ``tracker``).

Input ``input:=topic`` (default): ``camera/image_raw`` (sensor_msgs/Image bgr8 or rgb8, sensor-data
QoS); ``input:=v4l2``: frames straight from ``device`` through cv2.VideoCapture (320x240 at 120 fps
requested, the actual rate measured and reported in diagnostics), stamped on arrival;
``capture_api:=any`` lets OpenCV pick the backend (a video file, played at ``requested_fps``).
Plate angles from ``plate/joint_states`` (joints plate_x, plate_y). Publishes ``ball/state``
(nav_msgs/Odometry, frame plate, child ball, position and velocity in the plate frame, covariance
filled; nothing while the ball is lost) and ``/diagnostics``.

Plate angles for a frame (eq. 2): the newest joint state stamped at or before the frame, carried
to the frame's stamp with its joint velocity (``angle_extrapolation``), so the result depends on
stamps, not on which message happened to arrive first (the lockstep simulation is
deterministic). A frame repeating the previous frame's stamp (a re-send) is not processed again;
the previous estimate is published again. The per-frame cost of detection + estimation is logged
at exit (p50/p99).
"""

from __future__ import annotations

import functools
import math
import os
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState

from ballplate_common import cdr
from ballplate_common.camera_model import CameraConfig
from ballplate_common.interfaces import (
    BALL_FRAME,
    JOINT_X,
    JOINT_Y,
    PLATE_FRAME,
    TOPIC_BALL_STATE,
    TOPIC_IMAGE,
    TOPIC_JOINT_STATES,
)
from ballplate_common.params import PlantParams
from ballplate_common.rosutil import declare, run_node, stamp_to_ns, steady_clock, stream_qos

from .detection import DetectorConfig, ImageFormatError, decode_image
from .estimator import FilterConfig
from .joint_history import DEFAULT_MAX_EXTRAPOLATION_S, AngleHistory, FrameAngleSync
from .tracker import BallTracker, TrackerConfig, TrackStatus

#: Odometry covariance for what a camera on a plate does not observe (z is pinned to r).
UNOBSERVED_VARIANCE = 1e6
Z_VARIANCE = 1e-10
#: Depth of the joint-state reader: what may pile up unread while the node works through a
#: backlog of frames (2.56 s at 100 Hz; the angle history keeps 2 s of them).
JOINT_READER_DEPTH = 256


class VisionNode(Node):
    def __init__(self) -> None:
        super().__init__('vision')
        d = functools.partial(declare, self)
        d('camera_config', '', 'Camera YAML (calibrate output); empty: the nominal 48 cm camera.', read_only=True)
        d(
            'input',
            'topic',
            'Frame source: camera/image_raw or a V4L2 device.',
            choices=('topic', 'v4l2'),
            read_only=True,
        )
        d('device', '/dev/video0', 'V4L2 device (path or index) for input:=v4l2.', read_only=True)
        d(
            'requested_fps',
            120.0,
            'Frame rate asked of the V4L2 device, Hz (a video file is played at it).',
            (1.0, 1000.0),
            read_only=True,
        )
        d(
            'capture_api',
            'v4l2',
            'OpenCV capture backend for input:=v4l2: v4l2, or any (OpenCV picks: a video '
            "file, a GStreamer pipeline, another platform's camera API).",
            choices=('v4l2', 'any'),
            read_only=True,
        )
        d('ball_radius', PlantParams().r, 'Ball radius, m.', (1e-3, 0.1), read_only=True)
        d('pixel_sigma', 0.15, 'Centroid noise, px (measurement covariance).', (1e-3, 10.0), read_only=True)
        d('lost_timeout', 0.1, 'Seconds without a measurement before the ball is lost.', (1e-3, 10.0), read_only=True)
        d('jerk_psd', 300.0, 'Kalman white-jerk spectral density, m^2/s^5.', (1e-6, 1e9), read_only=True)
        d('hue_low', 3, 'Ball hue window, low end (OpenCV H, 0..179).', (0, 179), read_only=True)
        d('hue_high', 22, 'Ball hue window, high end (low > high wraps through red).', (0, 179), read_only=True)
        d('saturation_min', 60, 'Ball saturation floor (0..255).', (0, 255), read_only=True)
        d('value_min', 45, 'Ball value floor (0..255).', (0, 255), read_only=True)
        d('diagnostics_period', 1.0, 'Seconds between diagnostics.', (0.05, 60.0), read_only=True)
        d(
            'joint_qos',
            'reliable',
            'plate/joint_states subscription: reliable (the simulator and the ballplate '
            'driver) or sensor_data (best effort: any driver, but a busy node may lose joint states).',
            choices=('reliable', 'sensor_data'),
            read_only=True,
        )
        d(
            'joint_wait',
            0.1,
            'Longest wall time a frame waits for the joint state of its time (a frame '
            f'whose nearest joint state is older than {DEFAULT_MAX_EXTRAPOLATION_S * 1e3:g} ms waits; 0: never), s.',
            (0.0, 1.0),
            read_only=True,
        )
        d(
            'image_qos',
            'sensor_data',
            'camera/image_raw subscription: sensor_data (best effort, any camera '
            'driver) or reliable (the lockstep simulator: no frame lost on the wire).',
            choices=('sensor_data', 'reliable'),
            read_only=True,
        )
        d('angle_extrapolation', True, 'Carry the joint state to the frame stamp with its velocity.', read_only=True)

        def g(name):
            return self.get_parameter(name).value

        path = g('camera_config')
        self.camera = CameraConfig.from_yaml(path) if path else CameraConfig.looking_down()
        config = TrackerConfig(
            detector=DetectorConfig(
                hue_low=g('hue_low'),
                hue_high=g('hue_high'),
                saturation_min=g('saturation_min'),
                value_min=g('value_min'),
            ),
            filter=FilterConfig(jerk_psd=g('jerk_psd')),
            ball_radius=g('ball_radius'),
            pixel_sigma=g('pixel_sigma'),
            lost_timeout=g('lost_timeout'),
        )
        self.tracker = BallTracker(self.camera, config)
        self._lock = threading.Lock()
        # held from releasing frames to tracking them (taken before _lock, never inside it): with
        # V4L2 input frames arrive on the capture thread and joint states on the executor's, and
        # frames released in one call must reach the tracker before those of the next
        self._release_lock = threading.Lock()
        self._angles: tuple[float, float] | None = None
        self._joints = AngleHistory()
        self._sync = FrameAngleSync(self._joints, max_wait_s=g('joint_wait'))
        self._last_submitted: float | None = None
        self._stale_angle_frames = 0  # frames whose joint state is older than the carry
        self._extrapolate = bool(g('angle_extrapolation'))
        self._last_msg: bytes | None = None  # the last estimate, serialised
        self.process_s: list[float] = []  # wall time per frame (includes waiting for a core)
        self.process_cpu_s: list[float] = []  # this thread's CPU time per frame
        self._frames = 0
        self._tracked = 0
        self._lost_events = 0
        self._last_status = TrackStatus.LOST
        self._format_error: str | None = None
        self._error_logged: set[str] = set()
        self._rate_window: list[float] = []

        # the graph's stream QoS (depth QUEUE_DEPTH, as the simulator's ball/state): with depth 10 a
        # recorder stalled 0.1 s could not get back the estimates lost in transport (CI: 957 of 961)
        self.pub_state = self.create_publisher(Odometry, TOPIC_BALL_STATE, stream_qos())
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # deep: a node that falls behind its frames (camera open loop on a busy machine) must still
        # find the joint state of each frame's period, not only the newest five; reliable (the
        # simulator and the driver publish reliable): best effort lost 20 joint states in a row
        # on a busy machine while the node worked through a backlog of frames
        joint_qos = QoSProfile(
            depth=JOINT_READER_DEPTH,
            history=HistoryPolicy.KEEP_LAST,
            reliability=ReliabilityPolicy.RELIABLE if g('joint_qos') == 'reliable' else ReliabilityPolicy.BEST_EFFORT,
        )
        self.create_subscription(JointState, TOPIC_JOINT_STATES, self._on_joints, joint_qos)
        self.create_timer(g('diagnostics_period'), self._publish_diagnostics)
        # releases frames that waited joint_wait for their joint state (steady: in lockstep sim
        # time stands still while the simulator waits); runs only while a frame waits
        self._expiry_timer = self.create_timer(
            max(0.005, g('joint_wait') / 4), self._expire_waiting_frames, clock=steady_clock()
        )
        self._expiry_timer.cancel()
        self._capture_thread = None
        self._stop = threading.Event()
        mode = g('input')
        if mode == 'topic':
            image_qos = (
                qos_profile_sensor_data
                if g('image_qos') == 'sensor_data'
                else QoSProfile(depth=120, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
            )
            self.create_subscription(Image, TOPIC_IMAGE, self._on_image, image_qos, raw=True)
        else:
            self._capture_thread = threading.Thread(
                target=self._capture_loop, daemon=True, args=(g('device'), g('requested_fps'), g('capture_api'))
            )
            self._capture_thread.start()
        self.get_logger().info(
            f'vision: {self.camera.width}x{self.camera.height}, input {mode}, camera {path or "nominal"}'
        )

    # ---------------------------------------------------------------- inputs
    def _on_joints(self, msg: JointState) -> None:
        try:
            ix, iy = msg.name.index(JOINT_X), msg.name.index(JOINT_Y)
            angles = (float(msg.position[ix]), float(msg.position[iy]))
        except (ValueError, IndexError):
            return  # a message for other joints
        try:
            rates = (float(msg.velocity[ix]), float(msg.velocity[iy]))
        except IndexError:
            rates = (0.0, 0.0)
        if all(math.isfinite(a) for a in angles):
            with self._release_lock:
                with self._lock:
                    self._angles = angles
                    ready = self._sync.add_joint(stamp_to_ns(msg.header.stamp) * 1e-9, angles, rates, time.monotonic())
                self._track_all(ready)

    def _on_image(self, data: bytes) -> None:
        # raw subscription: ballplate_common.cdr reads the header and leaves the pixels a view
        # into the received buffer (no copy into a message and out again)
        try:
            msg = cdr.decode_image(data)
            image = decode_image(
                msg.encoding, msg.height, msg.width, msg.step, msg.data, self.camera.width, self.camera.height
            )
        except ImageFormatError as err:
            self._report_format_error(str(err))
            return
        except ValueError as err:
            self._report_format_error(f'unreadable image message: {err}')
            return
        self._process(image, msg.stamp_ns)

    def _capture_loop(self, device: str, fps: float, api: str = 'v4l2') -> None:
        import cv2

        source = int(device) if device.isdigit() else device
        cap = cv2.VideoCapture(source, cv2.CAP_V4L2 if api == 'v4l2' else cv2.CAP_ANY)
        if not cap.isOpened():
            self._report_format_error(f'cannot open {"V4L2 device" if api == "v4l2" else "capture source"} {device!r}')
            return
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.camera.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.camera.height)
        cap.set(cv2.CAP_PROP_FPS, fps)
        self.get_logger().info(
            f'capture {device} ({cap.getBackendName()}): asked {self.camera.width}x'
            f'{self.camera.height}@{fps:g}, driver says {cap.get(cv2.CAP_PROP_FRAME_WIDTH):g}x'
            f'{cap.get(cv2.CAP_PROP_FRAME_HEIGHT):g}@{cap.get(cv2.CAP_PROP_FPS):g}'
        )
        # a camera paces the reads itself; a video file would be read as fast as it decodes
        pace = 1.0 / fps if isinstance(source, str) and os.path.isfile(source) else 0.0
        next_read = time.monotonic()
        try:
            while not self._stop.is_set():
                if pace:
                    next_read += pace
                    self._stop.wait(max(0.0, next_read - time.monotonic()))
                ok, frame = cap.read()
                if not ok:
                    self._report_format_error(f'capture {device}: read failed (end of stream or device gone)')
                    time.sleep(0.1)
                    continue
                now = self.get_clock().now()
                if frame.shape[:2] != (self.camera.height, self.camera.width):
                    self._report_format_error(
                        f'captured frames are {frame.shape[1]}x{frame.shape[0]}, the camera '
                        f'model is {self.camera.width}x{self.camera.height}'
                    )
                    continue
                self._process(frame, now.nanoseconds)
        finally:
            cap.release()

    def _report_format_error(self, text: str) -> None:
        """Log each distinct error once (no flood), keep it for the diagnostics."""
        self._format_error = text
        if text not in self._error_logged:
            self._error_logged.add(text)
            self.get_logger().error(text)

    # ---------------------------------------------------------------- processing
    def _process(self, image: np.ndarray, stamp_ns: int) -> None:
        # seconds as sec + nanosec * 1e-9, the way a Time message reads: the tracker's timeouts
        # compare differences of these, and frames on the 1 ms grid sit exactly on its boundaries
        stamp = stamp_ns // 1_000_000_000 + 1e-9 * (stamp_ns % 1_000_000_000)
        with self._release_lock:
            with self._lock:
                if stamp == self._last_submitted:  # a re-sent frame: answer it again, once tracked
                    if self._last_msg is not None and not self._sync.pending:
                        self.pub_state.publish(self._last_msg)
                    return
                self._last_submitted = stamp
                self._frames += 1
                self._rate_window.append(time.monotonic())
                del self._rate_window[:-240]
                ready = self._sync.submit((image, stamp_ns, stamp), stamp, time.monotonic())
                if self._sync.pending and self._expiry_timer.is_canceled():
                    self._expiry_timer.reset()
            self._track_all(ready)

    def _expire_waiting_frames(self) -> None:
        with self._release_lock:
            with self._lock:
                ready = self._sync.expire(time.monotonic())
                if not self._sync.pending:
                    self._expiry_timer.cancel()
            self._track_all(ready)

    def _track_all(self, frames) -> None:
        for image, stamp_ns, stamp in frames:
            self._track(image, stamp_ns, stamp)

    def _track(self, image: np.ndarray, stamp_ns: int, stamp: float) -> None:
        with self._lock:
            found = self._joints.at(stamp, self._extrapolate)
            if found is None:
                angles = (0.0, 0.0)  # no joint states yet: assume the plate level (diagnosed)
            else:
                angles = found.angles
                if not 0.0 <= found.age_s <= self._joints.max_extrapolation_s:
                    self._stale_angle_frames += 1  # the plate angles are a guess
                    if self._stale_angle_frames == 1:
                        self.get_logger().warn(
                            f'frame at {stamp:.3f} s: the nearest joint state is {found.age_s * 1e3:.0f} ms '
                            'away (joint states lost, or the node further behind than its history): its '
                            'plate angles are a guess (counted as frames_without_current_joint_state)'
                        )
            started, started_cpu = time.perf_counter(), time.thread_time()
            try:
                result = self.tracker.process(image, stamp, *angles)
            except ValueError as err:  # out-of-order stamp and the like: drop the frame
                self._report_format_error(str(err))
                return
            self.process_s.append(time.perf_counter() - started)
            self.process_cpu_s.append(time.thread_time() - started_cpu)
            self._last_msg = None
            self._format_error = None
            if result.status is TrackStatus.LOST and self._last_status is not TrackStatus.LOST:
                self._lost_events += 1
                self.get_logger().warn('ball lost')
            elif result.status is not TrackStatus.LOST and self._last_status is TrackStatus.LOST:
                self.get_logger().info('ball acquired')
            self._last_status = result.status
            if result.status is TrackStatus.TRACKING:
                self._tracked += 1
        if result.position is None:
            return
        # the tracker sets the velocity and both covariances together with the position
        velocity, position_cov, velocity_cov = result.velocity, result.position_covariance, result.velocity_covariance
        if velocity is None or position_cov is None or velocity_cov is None:
            raise RuntimeError('track result with a position but without its velocity and covariances')
        msg = cdr.encode_odometry(
            stamp_ns,
            PLATE_FRAME,
            BALL_FRAME,
            (
                float(result.position[0]),
                float(result.position[1]),
                self.camera.plate_surface_offset + self.tracker.config.ball_radius,
            ),
            (0.0, 0.0, 0.0, 1.0),
            (float(velocity[0]), float(velocity[1]), 0.0),
            pose_covariance=_covariance6(position_cov),
            twist_covariance=_covariance6(velocity_cov),
        )
        self._last_msg = msg
        self.pub_state.publish(msg)

    def _publish_diagnostics(self) -> None:
        with self._lock:
            status = DiagnosticStatus(name='vision: ball tracker', hardware_id=self.camera.frame_id)
            window = self._rate_window
            rate = (len(window) - 1) / (window[-1] - window[0]) if len(window) > 1 and window[-1] > window[0] else 0.0
            if self._format_error:
                status.level, status.message = DiagnosticStatus.ERROR, self._format_error
            elif self._frames == 0:
                status.level, status.message = DiagnosticStatus.WARN, 'no frames'
            elif self._last_status is TrackStatus.LOST:
                status.level, status.message = DiagnosticStatus.WARN, 'ball lost: ball/state not published'
            elif self._angles is None:
                status.level, status.message = DiagnosticStatus.WARN, 'no plate/joint_states: assuming a level plate'
            else:
                status.level, status.message = DiagnosticStatus.OK, self._last_status.value
            status.values = [
                KeyValue(key=k, value=str(v))
                for k, v in (
                    ('frames', self._frames),
                    ('tracked_frames', self._tracked),
                    ('lost_events', self._lost_events),
                    ('frame_rate_hz', f'{rate:.1f}'),
                    ('frames_without_current_joint_state', self._stale_angle_frames),
                    ('frames_waited_for_joint_state', self._sync.waited),
                    ('status', self._last_status.value),
                )
            ]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self.pub_diag.publish(array)

    def destroy_node(self) -> None:
        self._stop.set()
        if self._capture_thread is not None:
            self._capture_thread.join(timeout=1.0)
        super().destroy_node()


def _covariance6(block: np.ndarray) -> list[float]:
    """6x6 row-major (x, y, z, rot x, rot y, rot z) covariance from a 2x2 (x, y) block."""
    cov = np.zeros((6, 6))
    cov[:2, :2] = block
    cov[2, 2] = Z_VARIANCE
    cov[3, 3] = cov[4, 4] = cov[5, 5] = UNOBSERVED_VARIANCE
    return cov.ravel().tolist()


def report_timing(node: VisionNode) -> None:
    """Per-frame detection + estimation cost, for the benchmark and the curious: wall time (what
    the loop waits) and CPU time (what the work costs; the difference is time spent preempted)."""
    if node.process_s:
        ms = np.array(node.process_s) * 1e3
        cpu = np.array(node.process_cpu_s) * 1e3
        print(
            f'vision: {ms.size} frames, {node._tracked} tracked, {node._lost_events} lost events, '
            f'{node._stale_angle_frames} without a current joint state ({node._sync.waited} waited for one); '
            f'detection+estimation p50 {np.percentile(ms, 50):.3f} ms, p99 {np.percentile(ms, 99):.3f} ms '
            f'(CPU time p50 {np.percentile(cpu, 50):.3f} ms, p99 {np.percentile(cpu, 99):.3f} ms)',
            flush=True,
        )


def main(args=None) -> int:
    return run_node(VisionNode, args=args, on_exit=report_timing)


if __name__ == '__main__':
    raise SystemExit(main())
