"""The viewer node: the graph's topics, live, over the Foxglove WebSocket protocol (foxglove-sdk),
and a 3D scene of the plate (docs/viewer.md).

* Every allowed topic (``topics``) that the graph publishes is advertised as a channel with its
  ros2msg schema (viewer_scene.ros2msg_schema, the text the bags carry) and encoding ``cdr``;
  its messages pass through as received (raw subscriptions, no decoding or re-encoding).
* A topic's ROS subscription exists only while a client subscribes to its channel (checked 10
  times a second), or to the scene, the transforms or the detection, which are drawn from joint
  states, ball state and references: with no client the viewer reads nothing. Every
  subscription is best-effort, depth 100 (1 s of samples, held by DDS while the viewer's thread
  waits for a core): nothing the viewer does can hold a writer (the simulator, in lockstep or
  real time) back.
* The scripts run it in the recorder's process (ballplate_bringup.observers, ``own_process``
  False), whose DDS participant reads every topic already: a writer sends nothing more for the
  viewer. Started alone (console script ``viewer``) it is a participant of its own, best on the
  UDP-only profile (graphs.dds_profile), since it idles every thread of its process.
* What arrives is forwarded every ``forward_period`` (33 ms) in one go, each message with its
  arrival as log time: the work runs off the samples' instants, when the loop answers them.
* ``/viewer/scene`` (foxglove.SceneUpdate) and ``/viewer/transforms`` (foxglove.FrameTransforms)
  at ``scene_rate`` on a steady timer, while a client watches them.
* With ``allow_client_publish`` (off by default) a client may publish a goal on
  ``reference/goal`` (geometry_msgs/msg/PointStamped, CDR or JSON); a malformed goal, one that is
  not finite or off the plate, or any other topic is refused, logged and reported to the client,
  and nothing reaches the graph. Without it the server does not offer client publishing at all.
* With ``allow_client_parameters`` (off by default) a client may get and set the reference node's
  trajectory parameters (``/reference.trajectory``, ``/reference.target_x``, ...; Foxglove's
  Parameters panel): the viewer forwards them to the reference node's parameter services, which
  check them (a path off the plate is refused) and blend into the new trajectory. No other node's
  parameter is reachable. Without it the server does not offer parameters at all.

The server binds ``host`` (127.0.0.1 unless the user sets it); a port in use or a bad host is an
error at start (exit 2). The URL is logged as ``viewer: serving ws://HOST:PORT``.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any

from foxglove.websocket import ServerListener
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription

from ballplate_bringup import graphs
from ballplate_bringup import viewer_scene as vs
from ballplate_common import cdr
from ballplate_common import interfaces as itf
from ballplate_common.metrics import DEFAULT_PLATE_HALF_SIZE_M
from ballplate_common.params import PlantParams
from ballplate_common.rosutil import RefusedToStart, declare, run_node, steady_clock, stream_qos
from ballplate_control.reference_node import SHAPE_PARAMS

#: Every topic of the graphs (graphs.py passes each run's own list); relative, as the nodes name them:
#: the recorder's topic order, the one list of them (ballplate_bringup.graphs), without /clock
DEFAULT_TOPICS = tuple(t.lstrip('/') for t in graphs.TOPIC_ORDER if t != graphs.CLOCK)
SCENE_CHANNEL = '/viewer/scene'
TRANSFORMS_CHANNEL = '/viewer/transforms'
DETECTION_CHANNEL = '/viewer/detection'  #: foxglove.ImageAnnotations on camera/image_raw, while a camera runs
VIEWER_QOS = QoSProfile(
    depth=100,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)
#: s between the viewer's forwardings of what arrived (one scene frame): forwarded as each message
#: arrived, the work (the Python callback's, foxglove-sdk's send, the client's wake-up) ran right
#: after each sample, while the controllers answer it: p50 x1.10 watching the layout, against
#: x0.97 forwarded every 33 ms (bench/bench_viewer.py, docs/viewer.md)
FORWARD_PERIOD_S = 0.033
#: s the server may take to stop when the node ends (sim.sh kills a node 5 s after SIGTERM)
STOP_TIMEOUT_S = 2.0

#: The reference node's parameters a client may get and set (allow_client_parameters), and what a
#: client calls them: '/<node>.<parameter>', as foxglove_bridge names ROS 2 parameters
PARAMETER_NODE = 'reference'
CLIENT_PARAMETERS = (*SHAPE_PARAMS, 'blend_s')
PARAMETER_TIMEOUT_S = 2.0
DISCOVERY_PERIOD_S = 1.0
RECONCILE_PERIOD_S = 0.1
URL_LOG = 'viewer: serving {url}'  #: scripts/sim.sh prints the line it finds in the viewer's log
SCHEDULING = ('idle', 'nice', 'none')  #: the viewer's scheduling parameter


class _Listener(ServerListener):
    """The server's callbacks (they run on the server's thread): client channels and their data."""

    def __init__(self, node: ViewerNode):
        self.node = node
        self.lock = threading.Lock()
        self.goal_channels: dict[tuple[int, int], str] = {}  #: (client, client channel) -> encoding

    def _refuse(self, text: str) -> None:
        self.node.refused += 1
        self.node.get_logger().warning(text)
        self.node.status(text)

    def on_client_advertise(self, client, channel) -> None:
        node = self.node
        topic = node.resolve_topic_name(channel.topic.lstrip('/'))
        if topic != node.goal_topic:
            self._refuse(f'client {client.id}: refused channel {channel.topic!r}: only {node.goal_topic} takes goals')
        elif channel.schema_name not in vs.GOAL_TYPES:
            self._refuse(
                f'client {client.id}: refused {channel.topic} of type {channel.schema_name!r} '
                '(a goal is a geometry_msgs/msg/PointStamped)'
            )
        elif channel.encoding not in vs.GOAL_ENCODINGS:
            self._refuse(
                f'client {client.id}: refused {channel.topic} in encoding {channel.encoding!r} '
                f'(one of {", ".join(vs.GOAL_ENCODINGS)})'
            )
        else:
            with self.lock:
                self.goal_channels[(client.id, channel.id)] = channel.encoding
            node.get_logger().info(f'client {client.id} may publish goals on {node.goal_topic} ({channel.encoding})')

    def on_client_unadvertise(self, client, client_channel_id: int) -> None:
        with self.lock:
            self.goal_channels.pop((client.id, client_channel_id), None)

    def on_message_data(self, client, client_channel_id: int, data: bytes) -> None:
        with self.lock:
            encoding = self.goal_channels.get((client.id, client_channel_id))
        if encoding is None:
            self._refuse(
                f'client {client.id}: data on channel {client_channel_id}, which was refused or never advertised'
            )
            return
        try:
            x, y = vs.parse_goal(encoding, data, self.node.plate_half_size)
        except ValueError as exc:
            self._refuse(f'client {client.id}: goal refused: {exc}')
            return
        self.node.publish_goal(x, y)

    def on_get_parameters(self, client, param_names: list[str], request_id: str | None = None) -> list:
        bridge = self.node.parameters
        return bridge.get(param_names or None) if bridge is not None else []

    def on_set_parameters(self, client, parameters: list, request_id: str | None = None) -> list:
        bridge = self.node.parameters
        return bridge.set(client.id, parameters) if bridge is not None else []

    def on_subscribe(self, client, channel) -> None:
        return None

    def on_unsubscribe(self, client, channel) -> None:
        return None


class ParameterBridge:
    """The reference node's trajectory parameters for the server's clients, through its parameter
    services (called from the server's thread; the node's executor serves the replies)."""

    def __init__(self, node: ViewerNode):
        from rclpy.parameter_client import AsyncParameterClient

        self.node = node
        self.prefix = f'/{PARAMETER_NODE}.'
        self.client = AsyncParameterClient(node, PARAMETER_NODE)
        self.types: dict[str, type] = {}  #: the ROS type of each value got so far

    def _wait(self, future):
        deadline = time.monotonic() + PARAMETER_TIMEOUT_S
        while not future.done():
            if time.monotonic() > deadline:
                raise TimeoutError(f'the {PARAMETER_NODE} node did not answer in {PARAMETER_TIMEOUT_S} s')
            time.sleep(0.005)
        return future.result()

    def get(self, names: list[str] | None) -> list:
        """Foxglove Parameters of `names` (client names; None: every one offered); names not
        offered are left out."""
        from foxglove import Parameter, ParameterType
        from rclpy.parameter import parameter_value_to_python

        wanted = (
            [n[len(self.prefix) :] for n in names if n.startswith(self.prefix)] if names else list(CLIENT_PARAMETERS)
        )
        wanted = [n for n in wanted if n in CLIENT_PARAMETERS]
        if not wanted:
            return []
        try:
            reply = self._wait(self.client.get_parameters(wanted))
        except TimeoutError as exc:
            self.node.get_logger().warning(f'parameters for a client: {exc}')
            return []
        out = []
        for name, msg in zip(wanted, reply.values, strict=False):
            value = parameter_value_to_python(msg)
            if value is None:
                continue
            self.types[name] = type(value)
            hint = ParameterType.Float64 if isinstance(value, float) else None
            out.append(Parameter(self.prefix + name, value=value, type=hint))
        return out

    def set(self, client_id: int, parameters: list) -> list:
        """Set what the reference node accepts, the whole list in one update (atomically); every
        name asked for, with its value now."""
        from rclpy.parameter import Parameter as RosParameter

        log = self.node.get_logger()
        unknown = [p.name for p in parameters if p.name[len(self.prefix) :] not in self.types]
        if unknown:
            self.get(unknown)  # their types: a double may arrive as a whole number
        asked, ros = [], []
        for p in parameters:
            name = p.name[len(self.prefix) :] if p.name.startswith(self.prefix) else None
            if name not in CLIENT_PARAMETERS:
                self.node.refused += 1
                text = (
                    f"client {client_id}: parameter {p.name!r} refused: only the {PARAMETER_NODE} node's "
                    + ', '.join(CLIENT_PARAMETERS)
                )
                log.warning(text)
                self.node.status(text)
                continue
            value = p.get_value()
            if self.types.get(name) is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)  # a whole number on the wire
            asked.append(name)
            ros.append(RosParameter(name, value=value))
        if ros:
            try:
                # atomically: a client's list is one update (a switch of kind and its options
                # blends once, and is checked as a whole), all set or none
                result = self._wait(self.client.set_parameters_atomically(ros)).result
                asked_text = ', '.join(f'{p.name} = {p.value!r}' for p in ros)
                if result.successful:
                    log.info(f'client {client_id}: {PARAMETER_NODE} {asked_text}')
                else:
                    self.node.refused += 1
                    text = f'client {client_id}: {PARAMETER_NODE} refused {asked_text}: ' + result.reason
                    log.warning(text)
                    self.node.status(text)
            except (TimeoutError, TypeError, ValueError) as exc:
                log.warning(f'client {client_id}: setting parameters failed: {exc}')
                self.node.status(f'setting parameters failed: {exc}')
        return self.get([self.prefix + n for n in asked]) if asked else []


class ViewerNode(Node):
    """`own_process` False: the viewer is a companion in another node's process (the recorder's,
    ballplate_bringup.observers): it lowers only its own thread, the one it is made on, and the
    server's threads inherit that; the process's DDS threads, its host's, keep their priority.
    `node_kwargs` go to rclpy's Node (cli_args, use_global_arguments)."""

    def __init__(self, own_process: bool = True, **node_kwargs: Any) -> None:
        super().__init__('viewer', **node_kwargs)
        self.own_process = own_process
        host = declare(
            self,
            'host',
            '127.0.0.1',
            'Address the Foxglove WebSocket server binds: loopback unless set (0.0.0.0: every interface, '
            'reachable from other machines).',
            read_only=True,
        )
        port = declare(
            self, 'port', 8765, 'TCP port of the server (0: a free one, logged).', (0, 65535), read_only=True
        )
        topics = declare(
            self,
            'topics',
            list(DEFAULT_TOPICS),
            'Allow-list of the topics served (relative names, as the nodes name them); others are not seen.',
            read_only=True,
        )
        scene_rate = declare(
            self, 'scene_rate', 30.0, 'Rate of the 3D scene and the transforms, Hz.', (1.0, 120.0), read_only=True
        )
        trail_points = declare(
            self,
            'trail_points',
            300,
            "Length of the ball's trail and the reference path, samples (300: 3 s at 100 Hz).",
            (2, 100000),
            read_only=True,
        )
        self.plate_half_size = declare(
            self,
            'plate_half_size',
            DEFAULT_PLATE_HALF_SIZE_M,
            'Half the side of the square plate, m: the drawn plate and the bound on client goals.',
            (0.01, 1.0),
            read_only=True,
        )
        ball_radius = declare(
            self, 'ball_radius', PlantParams().r, 'Ball radius, m (drawn).', (0.001, 0.2), read_only=True
        )
        self.allow_publish = declare(
            self,
            'allow_client_publish',
            False,
            'Let clients publish goals on reference/goal (geometry_msgs/msg/PointStamped, CDR or JSON); '
            'off: the server offers no client publishing.',
            read_only=True,
        )
        self.allow_parameters = declare(
            self,
            'allow_client_parameters',
            False,
            "Let clients get and set the reference node's trajectory parameters (/reference.trajectory, "
            "/reference.target_x, ...; Foxglove's Parameters panel); off: the server offers no parameters.",
            read_only=True,
        )
        self.scheduling = declare(
            self,
            'scheduling',
            'idle',
            "How the viewer's threads yield the CPU to the control loop (an observer): idle: Linux's "
            'SCHED_IDLE, run only when a core has nothing else to run; nice: niceness +`nice`; none: as '
            'started.',
            read_only=True,
            choices=SCHEDULING,
        )
        self.niceness = declare(
            self,
            'nice',
            10,
            "Niceness the viewer adds to every thread of its process at start with scheduling 'nice' (os.setpriority).",
            (0, 19),
            read_only=True,
        )
        self.forward_period = declare(
            self,
            'forward_period',
            FORWARD_PERIOD_S,
            'Seconds between forwardings of what arrived, in one go: to the clients (each message with its '
            'arrival as log time) and into the scene. A client then wakes once a period, not per sample, and '
            "the viewer works out of the control loop's way (docs/viewer.md); 0: each message as it arrives.",
            (0.0, 0.1),
            read_only=True,
        )
        camera_config = declare(
            self,
            'camera_config',
            '',
            "Camera YAML (calibrate's output, the one the graph's camera uses): the frustum's pose and "
            'the projection of the detection; empty: the nominal 48 cm camera.',
            read_only=True,
        )
        self.allowed = {self.resolve_topic_name(t) for t in topics}
        self.goal_topic = self.resolve_topic_name(itf.TOPIC_REFERENCE_GOAL)
        self.scene = vs.SceneState(
            trail_points=trail_points,
            plate_half_size=self.plate_half_size,
            ball_radius=ball_radius,
            convert=vs.lifted_point3,  # each trail point's Point3 made once, not 30 times a second
        )
        self.camera_config = self._camera_config(camera_config)
        self.camera_model: Any = None  #: CameraModel once a camera runs (its image or camera_info served)
        self.camera_topics = {self.resolve_topic_name(t) for t in (itf.TOPIC_IMAGE, itf.TOPIC_CAMERA_INFO)}
        vision = self.resolve_topic_name(itf.TOPIC_VISION_ESTIMATE)
        # the vision node's estimate: vision/ball/state beside the truth (--camera-open-loop), else
        # ball/state itself (the camera closes the loop)
        self.ball_topic = self.resolve_topic_name(itf.TOPIC_BALL_STATE)
        self.estimate_topic = vision if vision in self.allowed else self.ball_topic
        self.estimate: tuple[int, float, float, float] | None = None  #: (stamp, x, y, z), plate frame
        self.drawn_estimate_ns = -1
        self.detection_channel: Any = None  #: foxglove ImageAnnotationsChannel once a camera runs
        self.scene_topics = {
            self.resolve_topic_name(itf.TOPIC_JOINT_STATES): self._on_joints,
            self.ball_topic: self._on_ball,
            **{self.resolve_topic_name(itf.TOPIC_REFERENCE.format(axis=a)): self._on_reference(a) for a in itf.AXES},
        }
        self.channels: dict[str, object] = {}  #: topic -> foxglove Channel
        self.types: dict[str, str] = {}
        self.subs: dict[str, Subscription] = {}
        self.scene_watched = False  #: a client watched the scene at the last _reconcile
        self.skipped: set[str] = set()
        #: (topic, channel's log, scene feed or None, data, arrival ns) not yet forwarded (forward_period > 0)
        self.pending: list[tuple[str, Any, Any, bytes, int]] = []
        self.refused = 0
        self.goals = 0
        self.goal_pub = (
            self.create_publisher(bytes_type('geometry_msgs/msg/PointStamped'), itf.TOPIC_REFERENCE_GOAL, stream_qos())
            if self.allow_publish
            else None
        )
        self.parameters = ParameterBridge(self) if self.allow_parameters else None
        self.target_nice = min(os.getpriority(os.PRIO_PROCESS, 0) + self.niceness, 19)
        self._lower_priority()  # before the server: the threads it starts inherit the scheduling
        self.server = self._start_server(host, port)
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

        self.scene_channel = SceneUpdateChannel(SCENE_CHANNEL, context=self.context_)
        self.tf_channel = FrameTransformsChannel(TRANSFORMS_CHANNEL, context=self.context_)
        steady = steady_clock()
        self.create_timer(DISCOVERY_PERIOD_S, self._discover, clock=steady)
        self.create_timer(RECONCILE_PERIOD_S, self._reconcile, clock=steady)
        self.create_timer(1.0 / scene_rate, self._draw, clock=steady)
        if self.forward_period > 0:
            self.create_timer(self.forward_period, self._forward, clock=steady)
        self._discover()
        self.url = f'ws://{host}:{self.server.port}'
        self.get_logger().info(
            URL_LOG.format(url=self.url)
            + ' (Foxglove: Open connection, Foxglove WebSocket, this URL; client publishing '
            + ('on' if self.allow_publish else 'off')
            + ', parameters '
            + ('on' if self.allow_parameters else 'off')
            + ')'
        )

    # ------------------------------------------------------------------ the server
    def _start_server(self, host: str, port: int):
        import foxglove
        from foxglove.websocket import Capability

        self.context_ = foxglove.Context()
        self.listener = _Listener(self)
        try:
            return foxglove.start_server(
                name='ballplate',
                host=host,
                port=port,
                context=self.context_,
                server_listener=self.listener,
                capabilities=([Capability.ClientPublish] if self.allow_publish else [])
                + ([Capability.Parameters] if self.allow_parameters else []),
                supported_encodings=list(vs.GOAL_ENCODINGS) if self.allow_publish else None,
            )
        except (RuntimeError, OSError, ValueError) as exc:
            raise RefusedToStart(
                f'viewer: error: cannot serve on {host}:{port}: {exc} (another viewer on that port? '
                'choose another with port:=N, or 0 for a free one)'
            ) from None

    def status(self, text: str) -> None:
        from foxglove import StatusLevel

        try:
            self.server.publish_status(text, StatusLevel.Warning)
        except Exception as exc:  # noqa: BLE001 - a status the client misses is not the node's end
            self.get_logger().warning(f'could not send a status to the clients: {exc}', throttle_duration_sec=5.0)

    def publish_goal(self, x: float, y: float) -> None:
        """A checked goal, to the reference node (runs on the server's thread: rclpy's publish is
        thread-safe)."""
        if self.goal_pub is None:
            return
        stamp = self.get_clock().now().nanoseconds
        self.goal_pub.publish(cdr.encode_point_stamped(stamp, itf.PLATE_FRAME, (x, y, 0.0)))
        self.goals += 1
        self.get_logger().info(f'goal ({x:g}, {y:g}) m from a client, published on {self.goal_topic}')

    def _lower_priority(self) -> None:
        """Each thread of the process at the viewer's `scheduling`: on Linux a niceness and a
        policy are a thread's (os.nice lowers the calling thread only), and DDS's, the executor's
        and the server's threads all carry samples to the client. A thread started by a lowered
        one inherits it and is left as it is. A companion (not `own_process`) lowers only the
        thread it runs on: the others are its host's."""
        if self.scheduling == 'none' or (self.scheduling == 'nice' and self.niceness <= 0):
            return
        try:
            tids = [int(t) for t in os.listdir('/proc/self/task')] if self.own_process else []
        except OSError:
            tids = []
        tids = tids or [threading.get_native_id()]
        for tid in tids:
            try:
                if self.scheduling == 'idle':
                    if os.sched_getscheduler(tid) != os.SCHED_IDLE:
                        os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
                elif os.getpriority(os.PRIO_PROCESS, tid) < self.target_nice:
                    os.setpriority(os.PRIO_PROCESS, tid, self.target_nice)
            except OSError as exc:  # gone already, or not permitted: the viewer still works
                self.get_logger().warning(f'could not lower the priority of thread {tid}: {exc}', once=True)

    # ------------------------------------------------------------------ the graph's topics
    def _discover(self) -> None:
        """Advertise each allowed topic the graph publishes (once, with its type's schema);
        threads started since (the server's spawn some on demand) get the viewer's niceness."""
        self._lower_priority()
        for topic, types in self.get_topic_names_and_types():
            if topic not in self.allowed or topic in self.channels or topic in self.skipped:
                continue
            if len(types) != 1:
                self.get_logger().warning(f'not serving {topic}: it has {len(types)} types {types}')
                self.skipped.add(topic)
                continue
            try:
                name, encoding, data = vs.ros2msg_schema(types[0])
            except vs.SchemaNotFound as exc:
                self.get_logger().warning(f'not serving {topic}: {exc}')
                self.skipped.add(topic)
                continue
            from foxglove import Channel, Schema

            self.channels[topic] = Channel(
                topic,
                schema=Schema(name=name, encoding=encoding, data=data),
                message_encoding=vs.MESSAGE_ENCODING,
                context=self.context_,
            )
            self.types[topic] = types[0]
            self.get_logger().info(f'serving {topic} ({types[0]})')
            if topic in self.camera_topics and self.camera_model is None:
                self._camera_started()
        self._reconcile()

    def _reconcile(self) -> None:
        """A subscription for each channel a client watches, and for the scene's topics while a
        client watches the scene, the transforms or the detection: with no client the viewer
        reads nothing (a reader costs each writer a send per sample)."""
        detection = self.detection_channel is not None and self.detection_channel.has_sinks()
        scene = detection or self.scene_channel.has_sinks() or self.tf_channel.has_sinks()
        if scene and not self.scene_watched:
            self.scene.forget_trails()
        self.scene_watched = scene
        for topic, channel in self.channels.items():
            wanted = (
                channel.has_sinks()  # type: ignore[attr-defined]
                or (scene and topic in self.scene_topics)
                or (detection and topic == self.estimate_topic)
            )
            if wanted and topic not in self.subs:
                self.subs[topic] = self._subscribe(topic, channel)
                self.get_logger().info(f'reading {topic} (a client watches it or what is drawn from it)')
            elif not wanted and topic in self.subs:
                self.destroy_subscription(self.subs.pop(topic))
                self.get_logger().info(f'no longer reading {topic} (no client watches it)')

    def _subscribe(self, topic: str, channel):
        feed = self.scene_topics.get(topic)
        if feed is None and topic == self.estimate_topic:
            feed = self._on_estimate
        log = channel.log
        pending = self.pending if self.forward_period > 0 else None

        def on_message(data: bytes) -> None:
            if pending is not None:
                pending.append((topic, log, feed, data, time.time_ns()))
            else:
                self._deliver(topic, log, feed, data, None)

        return self.create_subscription(bytes_type(self.types[topic]), topic, on_message, VIEWER_QOS, raw=True)

    def _deliver(self, topic: str, log, feed, data: bytes, log_time: int | None) -> None:
        log(data, log_time=log_time)
        if feed is not None:
            try:
                feed(data)
            except ValueError as exc:
                self.get_logger().warning(f'{topic}: {exc}', throttle_duration_sec=5.0)

    def _forward(self) -> None:
        """What arrived since the last call, in arrival order (forward_period > 0; the executor's
        thread, as the subscriptions' callbacks)."""
        if not self.pending:
            return
        batch = self.pending[:]
        del self.pending[:]  # the same list the callbacks append to
        for topic, log, feed, data, arrival in batch:
            self._deliver(topic, log, feed, data, arrival)

    # ------------------------------------------------------------------ the scene
    def _on_joints(self, data: bytes) -> None:
        msg = cdr.decode_joint_state(data)
        self.scene.on_joints(msg.stamp_ns, msg.name, msg.position)

    def _on_ball(self, data: bytes) -> None:
        msg = cdr.decode_odometry(data)
        self.scene.on_ball(msg.stamp_ns, msg.position[0], msg.position[1])
        if self.estimate_topic == self.ball_topic:
            self.estimate = (msg.stamp_ns, *msg.position)

    def _on_estimate(self, data: bytes) -> None:
        msg = cdr.decode_odometry(data)
        self.estimate = (msg.stamp_ns, *msg.position)

    def _camera_config(self, path: str):
        from ballplate_common.camera_model import CameraConfig

        if not path:
            return CameraConfig.looking_down()
        try:
            return CameraConfig.from_yaml(path)
        except (OSError, ValueError, KeyError) as exc:
            raise RefusedToStart(f'viewer: error: camera_config {path}: {exc}') from None

    def _camera_started(self) -> None:
        """The camera runs (its image or camera_info is served): its frustum and frame in the
        scene, and the detection channel."""
        from foxglove.channels import ImageAnnotationsChannel

        from ballplate_bringup import viewer_camera as vc
        from ballplate_common.camera_model import CameraModel

        self.camera_model = CameraModel(self.camera_config)
        self.scene.camera = (vc.frustum_entity(self.camera_config), vc.camera_transform(self.camera_config))
        self.detection_channel = ImageAnnotationsChannel(DETECTION_CHANNEL, context=self.context_)
        self.get_logger().info(
            f'a camera runs: its frustum in the scene, the detection from {self.estimate_topic} on {DETECTION_CHANNEL}'
        )

    def _on_reference(self, axis: str):
        def feed(data: bytes) -> None:
            msg = cdr.decode_joint_state(data)
            if msg.position:
                self.scene.on_reference(axis, msg.position[0])

        return feed

    def _draw(self) -> None:
        # the scene as of the last forwarding (at most forward_period behind): forwarding here too
        # would wake a client twice a period
        if self.scene_channel.has_sinks():
            self.scene_channel.log(vs.scene_update(self.scene))
        if self.tf_channel.has_sinks():
            self.tf_channel.log(vs.frame_transforms(self.scene))
        channel = self.detection_channel
        estimate = self.estimate
        if (
            channel is not None
            and estimate is not None
            and estimate[0] != self.drawn_estimate_ns
            and channel.has_sinks()
        ):
            from ballplate_bringup import viewer_camera as vc

            self.drawn_estimate_ns = estimate[0]
            marker = vc.detection_marker(self.camera_model, *estimate[1:], self.scene.theta)
            channel.log(vc.image_annotations(marker, estimate[0]), log_time=estimate[0])

    def destroy_node(self) -> None:
        server = getattr(self, 'server', None)
        if server is not None:
            # bounded: with a client connected that no longer reads (a lockstep run's flood queued
            # for it), stop() waited past sim.sh's 5 s grace and the viewer was killed (exit 137)
            stopper = threading.Thread(target=server.stop, name='viewer-stop', daemon=True)
            stopper.start()
            stopper.join(STOP_TIMEOUT_S)
            if stopper.is_alive():
                self.get_logger().warning(
                    f'the WebSocket server did not stop within {STOP_TIMEOUT_S:g} s (a client that no longer '
                    'reads?); its sockets close with the process'
                )
        super().destroy_node()


def bytes_type(type_name: str):
    """The generated class of 'pkg/msg/Type' (a raw subscription still names its type)."""
    from ballplate_record.recorder_node import message_class

    return message_class(type_name)


def main(args=None) -> int:
    return run_node(ViewerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
