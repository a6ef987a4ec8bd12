"""The node graphs of a run, each described once: its nodes, their parameters and remappings,
and which topics each node reads and writes. ``scripts/sim.sh`` and ``scripts/hw.sh`` start what
a graph lists (``python -m ballplate_bringup.graph_cli`` prints it for them; docs/graph.md).

======================  ===========================  ===========================================
graph                   started by                   nodes, in start order
======================  ===========================  ===========================================
``sim``                 sim.sh                       recorder, reference, controller_x, _y, sim
``sim-camera``          sim.sh --camera              ... vision before sim: the loop runs on
                                                     its estimates of the rendered frames
``camera-open-loop``    sim.sh --camera-open-loop    ... vision before sim, its estimates on
                                                     vision/ball/state (judged, steering nothing)
``emulated``            hw.sh --emulated             recorder, reference, controllers,
                                                     emulated_plant, driver
``hardware``            hw.sh                        recorder, reference, controllers,
                                                     vision (V4L2), driver
======================  ===========================  ===========================================

``sim.sh --view`` and ``hw.sh --view`` add the viewer (the Foxglove bridge,
ballplate_bringup.viewer_node) after the recorder to any graph, hosted in the recorder's process
(``Node.host``; the table's recorder line starts ballplate_bringup.observers); ``--view-steer``
lets its clients publish goals and set the reference's trajectory parameters as well.

What each node reads and writes is the one fact typed per node (as its code names the topics;
remappings applied here). From it are derived, never typed:

* the simulator's start condition (lockstep): every per-sample stream it writes (``STREAMS``)
  has as many readers as the graph has nodes reading it (but observers: the viewer, which reads
  best-effort and only what a client watches), and every topic it reads as many writers
  (``wait_for.readers``/``wait_for.writers``, ``"TOPIC:COUNT"``; while ``SIM_WAIT_LISTS`` is off,
  the older ``wait_for_subscribers``: the readers of ``plate/joint_states``);
* the recorder's topics: every topic a node of the graph reads or writes, the camera frames only
  with ``record_images`` (an explicit list is passed only when something is left out; otherwise
  the recorder records what it discovers, as before);
* the recorder's start gate (simulated graphs): it subscribes to ``GATE_TOPIC``, whose readers the
  simulator counts, only once it has heard every writer of each other recorded stream that has
  one (discovery is pairwise: the simulator seeing a node does not mean the recorder does);
* the recorder's census (``graph.expected_nodes``): the node names of the graph.

Pure: no rclpy; the parameter values are written as on a command line (``axis:='x'``: ROS parses
values as YAML, where a bare ``y`` is the boolean true).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ballplate_common import interfaces as itf
from ballplate_common.netguard import LOOP_PROFILE_PATH
from ballplate_common.params import PlantParams
from ballplate_common.scenarios import PROFILES, SCENARIOS, TRAJECTORY_OPTIONS, get_scenario
from ballplate_control.axis_controller import NODE_MODES

#: Emit the simulator's start condition as ``wait_for.readers``/``wait_for.writers`` (True, the
#: scripts' way) or as the older ``wait_for_subscribers`` count (False: what a hand-typed command
#: line may still use; ``sim_graph(wait_lists=False)`` shows it).
SIM_WAIT_LISTS = True

CLOCK = '/clock'
DIAGNOSTICS = '/diagnostics'
REFERENCES = tuple(itf.TOPIC_REFERENCE.format(axis=a) for a in itf.AXES)
INTERNALS = tuple(itf.TOPIC_INTERNALS.format(axis=a) for a in itf.AXES)

#: The per-sample streams a run is judged by: no reader may miss their first samples, so the
#: simulator waits for their readers and the recorder's gate for their writers. Not streams:
#: /diagnostics (1 Hz status), camera_info (constant), reference/goal (a user's retarget).
STREAMS = (
    CLOCK,
    itf.TOPIC_JOINT_STATES,
    itf.TOPIC_EFFORT_COMMAND,
    itf.TOPIC_BALL_STATE,
    itf.TOPIC_GROUND_TRUTH,
    itf.TOPIC_VISION_ESTIMATE,
    *REFERENCES,
    *INTERNALS,
    itf.TOPIC_IMAGE,
)
#: The order of the recorder's topic lists (the order the scripts typed them in); others follow, sorted.
TOPIC_ORDER = (
    CLOCK,
    itf.TOPIC_JOINT_STATES,
    itf.TOPIC_EFFORT_COMMAND,
    itf.TOPIC_BALL_STATE,
    itf.TOPIC_GROUND_TRUTH,
    itf.TOPIC_VISION_ESTIMATE,
    *REFERENCES,
    itf.TOPIC_REFERENCE_GOAL,
    *INTERNALS,
    itf.TOPIC_IMAGE,
    itf.TOPIC_CAMERA_INFO,
    DIAGNOSTICS,
)
#: The recorder subscribes to it last (its start gate); the simulator counts it among the
#: readers of plate/joint_states, so a lockstep run starts only once the recorder hears the graph.
GATE_TOPIC = itf.TOPIC_JOINT_STATES

GRAPHS = ('sim', 'sim-camera', 'camera-open-loop', 'emulated', 'hardware')
CAMERA_MODES = ('', 'loop', 'open-loop')  #: sim_graph(camera=...): none, --camera, --camera-open-loop
VIEW_MODES = ('', 'watch', 'steer')  #: sim_graph(view=...): none, --view, --view-steer
CONTROLLERS = tuple(NODE_MODES)  #: the node graph runs these (bound is headless only)
ADAPTIVE_LOCKSTEP_ONLY = (
    "controller 'adaptive' runs in lockstep only (sim.sh without --realtime): its fits hold the "
    'sample they are due at, and real time (sim.sh --realtime, hw.sh) is not built yet'
)
#: the simulator's command_timeout with controller adaptive: a fit and re-solve take ~1-3 s
ADAPTIVE_COMMAND_TIMEOUT_S = 60.0
#: files an emulated run writes in its directory
EMULATOR_PTY = 'ttyXM430'
EMULATOR_REGISTERS = 'emulator_registers.json'
DRIVER_PORT_FILE = 'driver_port.yaml'
DRIVER_NODE_NAME = 'ballplate_driver'

#: one command-line argument pair: ('-p', 'name:=value'), ('-r', 'from:=to') or ('--params-file', path)
Arg = tuple[str, str]


class GraphError(ValueError):
    """A choice that names no scenario, controller, profile or option combination (exit 2)."""


def absolute(topic: str) -> str:
    """The topic's name in the root namespace, where every node of these graphs runs."""
    return '/' + topic.strip().lstrip('/')


def p(name: str, value) -> Arg:
    return ('-p', f'{name}:={value}')


@dataclass(frozen=True)
class Node:
    """One process of a graph. ``reads``/``writes`` name the topics as the node's code does; the
    graph applies the node's remappings and its ``use_sim_time`` (a /clock reader)."""

    name: str  #: the run's name for it: DIR/logs/NAME.log, bp_start's NAME
    package: str
    executable: str
    args: tuple[Arg, ...] = ()  #: its own arguments, in command-line order (after the graph's common ones)
    reads: tuple[str, ...] = ()
    writes: tuple[str, ...] = ()
    ros_name: str = ''  #: the ROS node name when it is neither a __node remap nor `name`
    common: bool = True  #: takes the graph's common arguments (use_sim_time, the user's --params)
    #: a real-time loop (the plant or the motors' bus): its DDS participant uses UDP on loopback only,
    #: never shared memory, where a stalled reader blocks a writer (config/fastdds_loopback_loop.xml)
    loop: bool = False
    #: reads best-effort and on demand (the viewer): not among the readers the simulator waits for;
    #: in a process of its own, off shared memory too (dds_profile): it runs at idle priority, and a
    #: reader descheduled while it holds its shared-memory port's lock blocks every writer pushing
    #: to that port
    observer: bool = False
    #: the node whose process it runs in ('' its own): the viewer in the recorder's
    #: (ballplate_bringup.observers), whose DDS participant already reads every topic
    host: str = ''

    @property
    def params(self) -> dict[str, str]:
        """{name: value as on the command line}, the last one of a name winning (as in ROS)."""
        return dict(value.split(':=', 1) for flag, value in self.args if flag == '-p')

    @property
    def remaps(self) -> dict[str, str]:
        """Topic remappings {from: to} (not the node-name remap __node)."""
        pairs = (value.split(':=', 1) for flag, value in self.args if flag == '-r')
        return {a: b for a, b in pairs if not a.startswith('__')}

    @property
    def node_name(self) -> str:
        for flag, value in self.args:
            if flag == '-r' and value.startswith('__node:='):
                return value.split(':=', 1)[1]
        return self.ros_name or self.name

    @property
    def params_files(self) -> tuple[str, ...]:
        return tuple(value for flag, value in self.args if flag == '--params-file')

    def with_args(self, *args: Arg, at: int | None = None) -> Node:
        at = len(self.args) if at is None else at
        return replace(self, args=self.args[:at] + tuple(args) + self.args[at:])


@dataclass(frozen=True)
class Graph:
    name: str  #: one of GRAPHS
    nodes: tuple[Node, ...]  #: in start order
    common: tuple[Arg, ...] = ()  #: the arguments every node with `common` takes first
    lead: str = ''  #: the node whose end is the run's end ('': the run's duration)
    duration: str = ''  #: the run's length, s (a ROS float: with a decimal point)
    files: tuple[tuple[str, str], ...] = ()  #: (path, text): written before any node starts

    def node(self, name: str) -> Node:
        for node in self.nodes:
            if node.name == name:
                return node
        raise KeyError(name)

    @property
    def names(self) -> tuple[str, ...]:
        """The ROS nodes, in start order (a hosted one right after its host)."""
        return tuple(node.name for node in self.nodes)

    @property
    def processes(self) -> tuple[Node, ...]:
        """The nodes that have a process of their own (table's lines; the others are hosted)."""
        return tuple(node for node in self.nodes if not node.host)

    def guests(self, host: Node) -> tuple[Node, ...]:
        return tuple(node for node in self.nodes if node.host == host.name)

    def arguments(self, node: Node) -> tuple[Arg, ...]:
        return (self.common if node.common else ()) + node.args

    def argv(self, node: Node) -> list[str]:
        """The node's ROS arguments: ``--ros-args`` and the pairs, flattened."""
        return ['--ros-args'] + [word for pair in self.arguments(node) for word in pair]

    def sim_time(self, node: Node) -> bool:
        values = [v.split(':=', 1)[1] for f, v in self.arguments(node) if f == '-p' and v.startswith('use_sim_time:=')]
        return bool(values) and values[-1] == 'true'

    def _resolve(self, node: Node, topics: Iterable[str]) -> list[str]:
        remaps = {absolute(a): b for a, b in node.remaps.items()}
        return [remaps.get(absolute(t), t) for t in topics]

    def reads(self, node: Node) -> list[str]:
        """What the node subscribes to, remapped; a use_sim_time node reads /clock (rclpy's
        time source subscribes to it)."""
        out = self._resolve(node, node.reads)
        if self.sim_time(node) and CLOCK not in out:
            out.append(CLOCK)
        return out

    def writes(self, node: Node) -> list[str]:
        return self._resolve(node, node.writes)

    def readers(self, topic: str) -> list[str]:
        return [n.name for n in self.nodes if absolute(topic) in map(absolute, self.reads(n))]

    def writers(self, topic: str) -> list[str]:
        return [n.name for n in self.nodes if absolute(topic) in map(absolute, self.writes(n))]

    def topics(self, exclude: Sequence[str] = ()) -> list[str]:
        """Every topic a node reads or writes (absolute, in TOPIC_ORDER), but `exclude`."""
        found = {absolute(t) for n in self.nodes for t in self.reads(n) + self.writes(n)} - set(map(absolute, exclude))
        order = [absolute(t) for t in TOPIC_ORDER]
        return [t for t in order if t in found] + sorted(found - set(order))


# ----------------------------------------------------------------------------- derived facts
def sim_wait_lists(graph: Graph, sim: str = 'sim') -> tuple[list[str], list[str]]:
    """The simulator's start condition: (readers, writers), entries ``"TOPIC:COUNT"`` with the
    topic as the simulator names it: each stream it writes with the number of nodes reading
    it, each topic it reads with the number writing it (topics nobody else has are left out)."""
    node = graph.node(sim)
    others = Graph(graph.name, tuple(n for n in graph.nodes if n.name != sim and not n.observer), graph.common)
    writes = [t for t in graph.writes(node) if absolute(t) in map(absolute, STREAMS)]
    order = [absolute(t) for t in STREAMS]
    writes.sort(key=lambda t: order.index(absolute(t)))
    readers = [f'{t}:{len(others.readers(t))}' for t in writes if others.readers(t)]
    writers = [f'{t}:{len(others.writers(t))}' for t in graph.reads(node) if others.writers(t)]
    return readers, writers


def gate_topics(graph: Graph, recorded: Sequence[str]) -> list[str]:
    """The recorder's start_gate.after: every recorded stream with a writer, but the gate's own."""
    streams = set(map(absolute, STREAMS)) - {absolute(GATE_TOPIC)}
    return [t for t in recorded if t in streams and graph.writers(t)]


def ros_list(items: Iterable[str], quoted: bool = False) -> str:
    """A string array parameter's value; `quoted` items (YAML double quotes) for those with a
    colon: rcl's parser refuses a bare ``a:3`` inside ``[...]``."""
    return '[' + ','.join(f'"{item}"' if quoted else item for item in items) + ']'


# ----------------------------------------------------------------------------- choices
def choose(kind: str, name: str, choices: Sequence[str]) -> str:
    if name not in choices:
        raise GraphError(f"unknown {kind} '{name}' ({', '.join(choices)})")
    return name


def plant_set(profile: str) -> str:
    """The PlantParams set (the nodes' ``profile`` parameter) of a run's --profile."""
    return PROFILES[choose('profile', profile, tuple(PROFILES))]


def ros_float(value) -> str:
    """Seconds as a ROS double on a command line (it needs a decimal point: 3 -> 3.0)."""
    text = str(value).strip()
    if not re.fullmatch(r'[0-9]+([.][0-9]+)?', text):
        raise GraphError('--duration must be a number of seconds')
    return text if '.' in text else text + '.0'


def _duration(scenario: str, duration) -> str:
    return ros_float(get_scenario(scenario).duration_s if duration in (None, '') else duration)


def _truth_differs(profile_set: str) -> bool:
    """Whether a plant's ball sensor differs from the truth (noise or delay): then the emulated
    plant publishes ground_truth/ball/state too."""
    params = PlantParams.named(profile_set)
    return bool(params.ball_position_noise_std or params.ball_velocity_noise_std or params.measurement_delay)


# ----------------------------------------------------------------------------- the nodes
def ros_double(value: float) -> str:
    """A number as a ROS double parameter value: always a decimal point and no exponent (ROS
    reads 3 as an integer, which a double parameter refuses, and YAML may read 1e-05 as text)."""
    return np.format_float_positional(float(value), trim='0')


def _options(trajectory: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """The trajectory options in TRAJECTORY_OPTIONS' order (one command line however given)."""
    unknown = set(trajectory) - set(TRAJECTORY_OPTIONS)
    if unknown:
        raise GraphError(f"unknown trajectory option '{sorted(unknown)[0]}' ({', '.join(TRAJECTORY_OPTIONS)})")
    return [(key, trajectory[key]) for key in TRAJECTORY_OPTIONS if key in trajectory]


def trajectory_params(trajectory: Mapping[str, Any]) -> tuple[Arg, ...]:
    """The reference node's parameters for a scenario's trajectory options (Scenario.options
    keys, as graph_cli checked them): target=(x, y) is target_x, target_y; the rest keep their name."""
    args: list[Arg] = []
    for key, value in _options(trajectory):
        if key == 'target':
            args += [p('target_x', ros_double(value[0])), p('target_y', ros_double(value[1]))]
        else:
            args.append(p(key, ros_double(value)))
    return tuple(args)


def trajectory_metadata(trajectory: Mapping[str, Any]) -> list[str]:
    """run_metadata items of the trajectory options (target as 'x y', which analyze reads)."""
    return [
        f'{key}=' + (' '.join(ros_double(v) for v in value) if key == 'target' else ros_double(value))
        for key, value in _options(trajectory)
    ]


def reference_node(scenario: str, trajectory: Mapping[str, Any] | None = None) -> Node:
    """The reference node of `scenario`; `trajectory`: its options set on the command line."""
    return Node(
        'reference',
        'ballplate_control',
        'reference',
        (p('scenario', scenario),) + trajectory_params(trajectory or {}),
        reads=(itf.TOPIC_REFERENCE_GOAL,),
        writes=REFERENCES,
    )


def controller_node(
    axis: str,
    mode: str,
    seed: int,
    scenario: str = '',
    trajectory: Mapping[str, Any] | None = None,
    duration: str = '',
    design_params: str = '',
) -> Node:
    """One axis's controller (`design_params`: a plant YAML, its design model). Mode adaptive
    also takes the reference node's scenario and shape parameters and the run's duration (its
    table is built along that trajectory)."""
    # the axis quoted: a bare y is YAML's true
    args: tuple[Arg, ...] = (
        ('-r', f'__node:=controller_{axis}'),
        p('axis', f"'{axis}'"),
        p('mode', mode),
        p('seed', seed),
    )
    reads: tuple[str, ...] = (itf.TOPIC_BALL_STATE, itf.TOPIC_REFERENCE.format(axis=axis), itf.TOPIC_JOINT_STATES)
    if mode == 'adaptive':
        args += (p('scenario', scenario),) + trajectory_params(trajectory or {}) + (p('duration', duration),)
    if design_params:  # its own file after the user's --params: the design model's plant.* win
        args += (('--params-file', design_params),)
    return Node(
        f'controller_{axis}',
        'ballplate_control',
        'controller',
        args,
        reads=reads,
        writes=(itf.TOPIC_EFFORT_COMMAND, itf.TOPIC_INTERNALS.format(axis=axis), DIAGNOSTICS),
    )


def viewer_node(topics: Sequence[str], steer: bool, camera_config: str = '') -> Node:
    """The viewer (docs/viewer.md): serves `topics` (the graph's, relative) over Foxglove's
    WebSocket protocol; `steer`: its clients may publish goals on reference/goal and set the
    reference node's trajectory parameters. Its own wall
    clock (steady timers, the samples' stamps) whatever the graph's time. It runs in the
    recorder's process (ballplate_bringup.observers): a process of its own was one more DDS
    participant reading the samples, one more datagram per write before the controllers'
    trigger."""
    relative = [t.lstrip('/') for t in topics]
    return Node(
        'viewer',
        'ballplate_bringup',
        'viewer',
        (
            p('use_sim_time', 'false'),
            p('topics', ros_list(relative)),
            p('allow_client_publish', 'true' if steer else 'false'),
            p('allow_client_parameters', 'true' if steer else 'false'),
            # the camera's pose for its frustum and the detection (the nominal one without)
            *((p('camera_config', camera_config),) if camera_config else ()),
        ),
        reads=tuple(relative),
        writes=(itf.TOPIC_REFERENCE_GOAL,) if steer else (),
        observer=True,
        host='recorder',
    )


def vision_node(args: Sequence[Arg], frames: bool) -> Node:
    """The tracker; `frames`: it reads camera/image_raw (input topic), else a V4L2 device."""
    return Node(
        'vision',
        'ballplate_vision',
        'vision',
        tuple(args),
        reads=(itf.TOPIC_JOINT_STATES,) + ((itf.TOPIC_IMAGE,) if frames else ()),
        writes=(itf.TOPIC_BALL_STATE, DIAGNOSTICS),
    )


def _metadata(
    scenario: str,
    controller: str,
    profile: str,
    seed: int,
    extra: str = '',
    trajectory: Mapping[str, Any] | None = None,
    plant_params: str = '',
    design_params: str = '',
) -> Arg:
    return p(
        'run_metadata',
        ros_list(
            [f'scenario={scenario}', f'controller={controller}', f'profile={profile}', f'seed={seed}']
            + ([extra] if extra else [])
            + trajectory_metadata(trajectory or {})
            + ([f'plant_params={plant_params}'] if plant_params else [])
            + ([f'design_params={design_params}'] if design_params else [])
        ),
    )


def _with_recorder(
    name: str,
    nodes: Sequence[Node],
    common: tuple[Arg, ...],
    out: str,
    metadata: Arg,
    record_images: bool,
    gate: bool,
    census: bool,
    **graph,
) -> Graph:
    """The graph of `nodes` with the recorder first: its topics, start gate and census derived."""
    others = Graph(name, tuple(nodes), common, **graph)
    excluded = [] if record_images else [itf.TOPIC_IMAGE]
    recorded = others.topics(exclude=excluded)
    args = [p('output', f'{out}/run.mcap'), metadata]
    if len(recorded) < len(others.topics()):
        args.append(p('topics', ros_list(recorded)))  # else it records what it discovers
    if gate:
        args += [
            p('start_gate.topic', absolute(GATE_TOPIC)),
            p('start_gate.after', ros_list(gate_topics(others, recorded))),
        ]
    if census:
        args.append(p('graph.expected_nodes', ros_list(['recorder'] + [n.node_name for n in nodes])))
    recorder = Node('recorder', 'ballplate_record', 'recorder', tuple(args), reads=tuple(recorded))
    return Graph(name, (recorder,) + tuple(nodes), common, **graph)


# ----------------------------------------------------------------------------- the graphs
def sim_graph(
    out: str,
    scenario: str = 'circle',
    controller: str = 'aflnn',
    profile: str = 'ideal',
    seed: int = 0,
    duration=None,
    realtime: bool = False,
    camera: str = '',
    camera_config: str = '',
    record_images: bool = False,
    params: str = '',
    census: bool = True,
    wait_lists: bool | None = None,
    trajectory: Mapping[str, Any] | None = None,
    view: str = '',
    plant_params: str = '',
    design_params: str = '',
) -> Graph:
    """The simulated graph of sim.sh (`plant_params`: a plant YAML for the simulator over its
    profile, `design_params`: one for the controllers' design model): `camera` '' (sim), 'loop'
    (sim-camera) or 'open-loop'; `trajectory`: the scenario's trajectory options for the reference
    node (checked by graph_cli); `view` '' (none), 'watch' (--view: the viewer) or 'steer'
    (--view-steer: its clients may publish goals)."""
    choose('viewer mode', view, VIEW_MODES)
    choose('scenario', scenario, tuple(SCENARIOS))
    choose('controller', controller, CONTROLLERS)
    plant = plant_set(profile)
    choose('camera mode', camera, CAMERA_MODES)
    if camera_config and not camera:
        raise GraphError('--camera-config needs --camera')
    if record_images and not camera:
        raise GraphError('--record-images needs --camera')
    duration = _duration(scenario, duration)
    lockstep = not realtime
    if controller == 'adaptive' and not lockstep:
        raise GraphError(ADAPTIVE_LOCKSTEP_ONLY)
    wait_lists = SIM_WAIT_LISTS if wait_lists is None else wait_lists
    common = (p('use_sim_time', 'true' if lockstep else 'false'),) + ((('--params-file', params),) if params else ())

    nodes = [reference_node(scenario, trajectory)] + [
        controller_node(axis, controller, seed, scenario, trajectory, duration, design_params) for axis in itf.AXES
    ]
    # the simulator: its own wall clock; the truth on ground_truth/ball/state (published only where
    # ball/state is not the truth, but its writer is always there)
    head = (p('use_sim_time', 'false'), p('profile', plant), p('duration', duration), p('seed', seed))
    tail: tuple[Arg, ...] = ()
    writes = [itf.TOPIC_JOINT_STATES, itf.TOPIC_BALL_STATE, itf.TOPIC_GROUND_TRUTH, DIAGNOSTICS]
    reads = [itf.TOPIC_EFFORT_COMMAND]
    if lockstep:
        writes.append(CLOCK)
    metadata_extra = ''
    if camera:
        writes += [itf.TOPIC_IMAGE, itf.TOPIC_CAMERA_INFO]
        # lockstep: no frame may be lost (the loop waits for its estimate); real time: newest frames win
        vision_args = [p('image_qos', 'reliable' if lockstep else 'sensor_data')]
        if camera == 'loop':
            # the vision node provides ball/state; the simulator's truth goes to ground truth only
            tail = (p('camera.enable', 'true'), p('publish_ball_state', 'false'))
            writes.remove(itf.TOPIC_BALL_STATE)
            estimates = itf.TOPIC_BALL_STATE
            metadata_extra = 'camera=virtual'
        else:
            # the simulator keeps publishing ball/state; in lockstep it waits for each period's
            # estimate (steering nothing) so that the vision node keeps up with the frames
            tail = (p('camera.enable', 'true'),) + ((p('camera.pace_with_vision', 'true'),) if lockstep else ())
            vision_args.append(('-r', f'{itf.TOPIC_BALL_STATE}:={itf.TOPIC_VISION_ESTIMATE}'))
            estimates = itf.TOPIC_VISION_ESTIMATE
            metadata_extra = 'camera=virtual-open-loop'
        if lockstep:
            reads.append(estimates)  # each period's estimate releases the next sample
        if camera_config:
            tail += (p('camera.config', camera_config),)
            vision_args.append(p('camera_config', camera_config))
        nodes.append(vision_node(vision_args, frames=True))
    tail += (p('time_mode', 'lockstep' if lockstep else 'realtime'),)
    if plant_params:  # after the user's --params (common): the plant file's plant.* win
        tail += (('--params-file', plant_params),)
    if controller == 'adaptive':
        # a fit holds the sample it is due at for its fit and re-solve (about a second, docs/controller.md)
        tail += (p('command_timeout', ADAPTIVE_COMMAND_TIMEOUT_S),)
    # the simulator last: its end is the run's end. In real time it is the plant's loop and keeps off
    # shared memory (Node.loop), except when it renders frames: 320x240 frames over UDP lost a third
    # of them at the receive buffer (644 of 960 in 8 s, tracking 22 against 16 mm), docs/reliability.md
    sim = Node(
        'sim',
        'ballplate_sim',
        'sim',
        head + tail,
        reads=tuple(reads),
        writes=tuple(writes),
        loop=realtime and not camera,
    )
    nodes.append(sim)
    if view:  # after the recorder, before the others: it serves every topic they have
        topics = Graph('', tuple(nodes), common).topics()
        nodes.insert(0, viewer_node(topics, steer=view == 'steer', camera_config=camera_config))
    name = {'': 'sim', 'loop': 'sim-camera', 'open-loop': 'camera-open-loop'}[camera]
    graph = _with_recorder(
        name,
        nodes,
        common,
        out,
        _metadata(scenario, controller, profile, seed, metadata_extra, trajectory, plant_params, design_params),
        record_images,
        gate=True,
        census=census,
        lead='sim',
        duration=duration,
    )
    readers, writers = sim_wait_lists(graph)
    wait: tuple[Arg, ...]
    if wait_lists:
        wait = (p('wait_for.readers', ros_list(readers, True)), p('wait_for.writers', ros_list(writers, True)))
    else:  # the older rule: the number of joint_states readers
        waited = [n for n in graph.readers(itf.TOPIC_JOINT_STATES) if not graph.node(n).observer]
        wait = (p('wait_for_subscribers', len(waited)),)
    observers = [n.name for n in graph.nodes if n.observer]
    if observers:  # the viewer reads joint_states and ball/state: not one of the readers waited for
        wait += (p('wait_for.observers', ros_list(observers)),)
    sim = sim.with_args(*wait, at=len(head))
    return replace(graph, nodes=tuple(sim if n.name == 'sim' else n for n in graph.nodes))


def hw_graph(
    out: str,
    scenario: str = 'circle',
    controller: str = 'aflnn',
    seed: int = 0,
    duration=None,
    emulated: bool = False,
    profile: str | None = None,
    port: str = '/dev/ttyUSB0',
    camera_device: str = '/dev/video0',
    params: str = '',
    driver_config: str = '',
    census: bool = True,
    trajectory: Mapping[str, Any] | None = None,
    view: str = '',
    plant_params: str = '',
    design_params: str = '',
) -> Graph:
    """The hardware graph of hw.sh (`plant_params`: the emulated plate's plant YAML, --emulated
    only; `design_params`: the controllers' design model) (`emulated`: the XM430 emulator and a simulated plate on a pty
    instead of the motors and the camera). The driver starts last and stops first. `view` as
    sim_graph's (hw.sh --view, --view-steer)."""
    choose('viewer mode', view, VIEW_MODES)
    choose('scenario', scenario, tuple(SCENARIOS))
    choose('controller', controller, CONTROLLERS)
    if controller == 'adaptive':
        raise GraphError(ADAPTIVE_LOCKSTEP_ONLY)
    duration = _duration(scenario, duration)
    common = (p('use_sim_time', 'false'),) + ((('--params-file', params),) if params else ())
    nodes = [reference_node(scenario, trajectory)] + [
        controller_node(axis, controller, seed, design_params=design_params) for axis in itf.AXES
    ]
    if plant_params and not emulated:
        raise GraphError('--plant-params sets the simulated plate of --emulated; a hardware run has the real one')
    if emulated:
        plant = plant_set(profile or 'ideal')
        run_profile = f'emulated-{profile or "ideal"}'
        port = f'{out}/{EMULATOR_PTY}'
        # the plate and its motors (and the camera: ball/state) instead of the hardware
        nodes.append(
            Node(
                'emulated_plant',
                'ballplate_bringup',
                'emulated_plant',
                (
                    p('port_link', port),
                    p('register_report', f'{out}/{EMULATOR_REGISTERS}'),
                    p('profile', plant),
                    p('seed', seed),
                )
                + ((('--params-file', plant_params),) if plant_params else ()),
                writes=(itf.TOPIC_BALL_STATE,)
                + ((itf.TOPIC_GROUND_TRUTH,) if plant_params or _truth_differs(plant) else ()),
                loop=True,
            )
        )
    else:
        if profile:
            raise GraphError('--profile chooses the simulated plate of --emulated; a hardware run has the real one')
        run_profile = 'hardware'
        nodes.append(vision_node([p('input', 'v4l2'), p('device', camera_device)], frames=False))
    # The driver's parameter files (the torque_off tool reads the same ones): the installed
    # driver.yaml, the rig's calibration over it, the port last. A `-p port:=` would apply to
    # every node name, and a file's node-specific `ballplate_driver: port:` would beat it.
    port_file = f'{out}/{DRIVER_PORT_FILE}'
    text = f'{DRIVER_NODE_NAME}:\n  ros__parameters:\n    port: {json.dumps(port)}\n'
    if emulated:
        # The emulator shares a process with the plate simulation and stalls up to ~70 ms on a loaded
        # machine: a U2D2's 4 ms reply allowance and 3 errors would end the run in standby (torque off).
        text += '    usb_latency_ms: 16.0\n    max_consecutive_errors: 10\n'
    files = tuple(('--params-file', f) for f in (driver_config, params, port_file) if f)
    nodes.append(
        Node(
            'driver',
            'ballplate_driver',
            'driver',
            (p('use_sim_time', 'false'),) + files,
            reads=(itf.TOPIC_EFFORT_COMMAND,),
            writes=(itf.TOPIC_JOINT_STATES, DIAGNOSTICS),
            ros_name=DRIVER_NODE_NAME,
            common=False,
            loop=True,
        )
    )
    if view:  # after the recorder, before the others (the driver stays last)
        nodes.insert(0, viewer_node(Graph('', tuple(nodes), common).topics(), steer=view == 'steer'))
    return _with_recorder(
        'emulated' if emulated else 'hardware',
        nodes,
        common,
        out,
        _metadata(
            scenario,
            controller,
            run_profile,
            seed,
            trajectory=trajectory,
            plant_params=plant_params,
            design_params=design_params,
        ),
        record_images=True,
        gate=False,
        census=census,
        duration=duration,
        files=((port_file, text),),
    )


# ----------------------------------------------------------------------------- for bash
def dds_profile(node: Node) -> str:
    """The file name of the node's Fast DDS profile in ballplate_common/config ('' for the
    default); a hosted node takes its host's process, and so its profile."""
    return LOOP_PROFILE_PATH.name if node.loop or (node.observer and not node.host) else ''


#: The process that hosts the viewer beside the recorder (ballplate_bringup.observers), and the
#: word after which its command line has the viewer's own arguments
OBSERVERS = ('ballplate_bringup', 'observers')
GUEST_ARGS = '--viewer'


def command(graph: Graph, node: Node) -> tuple[str, str, list[str]]:
    """(package, executable, argv) of a node's process: its own, or, hosting the viewer, the
    observers' process with the viewer's arguments after GUEST_ARGS."""
    guests = graph.guests(node)
    if not guests:
        return node.package, node.executable, graph.argv(node)
    if (node.package, node.executable) != ('ballplate_record', 'recorder') or [g.name for g in guests] != ['viewer']:
        raise GraphError(f'only the recorder hosts a node, the viewer: not {node.name} {[g.name for g in guests]}')
    return (*OBSERVERS, graph.argv(node) + [GUEST_ARGS] + graph.argv(guests[0]))


def table(graph: Graph, quote) -> list[str]:
    """One line per process, ``name|package|executable|dds_profile|args``, args quoted by `quote`
    (shlex.quote) so that bash rebuilds the very words: ``eval "argv=($args)"``."""
    lines = []
    for n in graph.processes:
        package, executable, argv = command(graph, n)
        lines.append(f'{n.name}|{package}|{executable}|{dds_profile(n)}|' + ' '.join(quote(w) for w in argv))
    return lines


if __name__ == '__main__':  # python -m ballplate_bringup.graphs sim|hw OPTION...: the CLI
    from ballplate_bringup.graph_cli import main

    raise SystemExit(main())
