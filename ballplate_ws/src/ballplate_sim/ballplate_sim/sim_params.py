"""The simulator node's parameters: declared with descriptors (rosutil.declare) and checked.

``declare_sim_params(node)`` declares every parameter of the ``sim`` node (docs/parameters.md is
generated from them) and returns a ``SimConfig``; what a range cannot say is checked here
(control_period a whole number of plant steps, the frame rate within the step rate, the
hidden-ball intervals). The wait lists are parsed by the node (readiness.parse_needs), whose
resolver their topics need (its own names and remappings).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ballplate_common.params import PlantParams
from ballplate_common.rosutil import declare, declare_plant_params
from ballplate_sim.readiness import READERS, WRITERS

INITIAL_STATE = ('x', 'y', 'theta_x', 'theta_y', 'x_dot', 'y_dot', 'theta_x_dot', 'theta_y_dot')


@dataclass(frozen=True)
class SimConfig:
    plant: PlantParams
    time_mode: str
    dt: float
    period: float
    n_sub: int  # plant steps per control period
    duration: float
    command_timeout: float
    on_missing: str
    resend_period: float
    realtime_timeout: float
    stale_policy: str
    level_bandwidth: float
    load_time_constant: float
    wait_subscribers: int
    wait_publishers: int
    wait_readers: tuple  # "TOPIC:COUNT" entries, unparsed
    wait_writers: tuple
    wait_observers: tuple  # node names whose endpoints are not counted
    startup_timeout: float
    publish_ball_state: bool
    seed: int
    latency_report: str
    camera_enable: bool
    camera_rate: float
    camera_config: str
    estimate_timeout: float
    pace_with_vision: bool
    hidden: tuple  # ((start, end), ...) s: the ball hidden from the camera
    initial: tuple  # INITIAL_STATE values
    max_catchup_steps: int

    @property
    def lockstep(self) -> bool:
        return self.time_mode == 'lockstep'

    @property
    def period_ns(self) -> int:
        return int(round(self.period * 1e9))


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


def steps_per_period(period: float, dt: float) -> int:
    """Plant steps in one control period; the period must be a whole number of them."""
    n_sub = int(round(period / dt))
    if abs(n_sub * dt - period) > 1e-9:
        raise ValueError(f'control_period {period} is not a multiple of dt {dt}')
    return n_sub


def check_camera_rate(rate_hz: float, dt: float) -> None:
    """Every frame on a plant step of its own (scheduler.frame_steps)."""
    if rate_hz * dt > 1.0 + 1e-12:
        raise ValueError(f'camera.rate {rate_hz} Hz exceeds the plant step rate 1/dt = {1 / dt:g} Hz')


def declare_sim_params(node) -> SimConfig:
    """Declare the ``sim`` node's parameters on node; the checked values."""
    plant = declare_plant_params(node)
    time_mode = declare(
        node,
        'time_mode',
        'lockstep',
        'lockstep (publishes /clock, waits for commands) or realtime (wall timer, zero-order hold).',
        choices=('lockstep', 'realtime'),
        read_only=True,
    )
    dt = declare(node, 'dt', 1e-3, 'Plant integration step, s.', (1e-5, 0.01), read_only=True)
    period = declare(node, 'control_period', 0.01, 'Sampling/control period, s.', (1e-3, 0.1), read_only=True)
    duration = declare(node, 'duration', 0.0, 'Simulated seconds to run; 0 runs until stopped.', (0.0, 1e6))
    command_timeout = declare(
        node,
        'command_timeout',
        3.0,
        'Wall seconds a lockstep sample may wait for its commands before it is reported.',
        (0.01, 600.0),
    )
    on_missing = declare(
        node,
        'on_missing_command',
        'abort',
        'After command_timeout in lockstep: abort (exit 2), or zero (step with zero torque for the missing joint).',
        choices=('abort', 'zero'),
    )
    resend_period = declare(
        node, 'resend_period', 0.2, 'Wall seconds between re-sends of an unanswered lockstep sample.', (0.005, 10.0)
    )
    # 0.3 s hold, then level: the best of bench/bench_stall.py (docs/graph.md, "Stalls"): holding
    # a ball at rest is exact and the circle's plate swings on small torques, which levelling
    # stops (ball lost); beyond the hold the levelled plate lets a resting ball stay ~1 s
    realtime_timeout = declare(
        node,
        'realtime_command_timeout',
        0.3,
        'Realtime: the last command is held this long (s); an older one is stale and realtime_stale_policy applies.',
        (0.001, 10.0),
    )
    stale_policy = declare(
        node,
        'realtime_stale_policy',
        'level',
        'Realtime, a joint whose command '
        'is stale: zero (no torque: the plate falls with the ball) or level (a PD '
        'on the joint state levels the plate, as a driver could; the ball coasts). '
        'docs/graph.md, "Stalls".',
        choices=('zero', 'level'),
    )
    level_bandwidth = declare(
        node,
        'level.bandwidth',
        30.0,
        'Realtime, stale policy level: natural '
        'frequency (rad/s, critically damped) of the levelling PD; its gains come '
        'from the plate inertias, kp = I w^2, kd = 2 I w.',
        (1.0, 200.0),
    )
    load_tc = declare(
        node,
        'level.load_time_constant',
        1.0,
        'Realtime, stale policy level: time '
        "constant (s) of the running mean of each joint's accepted commands, held as "
        "the levelling PD's feed-forward (the static load: the ball's weight "
        'where it rests); 0: none.',
        (0.0, 60.0),
    )
    wait_subscribers = declare(
        node,
        'wait_for_subscribers',
        2,
        'With wait_for.readers and '
        'wait_for.writers empty: start once this many readers subscribe to '
        'plate/joint_states (and the streams the run is judged by, docs/graph.md).',
        (0, 64),
    )
    wait_publishers = declare(
        node,
        'wait_for_command_publishers',
        2,
        'With wait_for.readers and wait_for.writers empty: start once this many writers publish plate/effort_command.',
        (0, 64),
    )
    lists = (
        'Start once every listed topic has at least COUNT {}: entries "TOPIC:COUNT" (names '
        "resolve as the node's own topics). With wait_for.readers and wait_for.writers both "
        'empty, wait_for_subscribers and wait_for_command_publishers give the rule (docs/graph.md, "Time").'
    )
    # `-p name:=[]` gives None (an empty YAML list has no type): no entries, like ['']
    wait_readers = [
        e
        for e in declare(
            node, 'wait_for.readers', [''], lists.format(READERS) + ' E.g. "plate/joint_states:3".', read_only=True
        )
        or ()
        if e
    ]
    wait_writers = [
        e
        for e in declare(
            node, 'wait_for.writers', [''], lists.format(WRITERS) + ' E.g. "plate/effort_command:2".', read_only=True
        )
        or ()
        if e
    ]
    # an observer (the viewer) reads the streams too, and best-effort: counted, it could stand in
    # for a controller that has not subscribed yet, and the run would start without it
    wait_observers = [
        e
        for e in declare(
            node,
            'wait_for.observers',
            [''],
            'Nodes whose readers and writers the start condition does not count (names, e.g. "viewer"): '
            'they observe the run, and one of them must not stand in for a node the run waits for.',
            read_only=True,
        )
        or ()
        if e
    ]
    startup_timeout = declare(
        node, 'startup_timeout', 60.0, 'Wall seconds to wait for the graph before giving up.', (0.1, 3600.0)
    )
    publish_ball_state = declare(
        node,
        'publish_ball_state',
        True,
        'Publish the measured ball state on ball/state (false when a vision node provides it).',
    )
    seed = declare(node, 'seed', 0, 'Seed of the sensor noise.', (0, 2**31 - 1))
    latency_report = declare(
        node,
        'latency_report',
        '',
        'Realtime: write command latency percentiles (JSON) to this file on exit, and the series '
        '(each sample stamp and its latency).',
    )
    camera_enable = declare(
        node,
        'camera.enable',
        False,
        'Render the virtual camera and publish camera/image_raw and camera/camera_info.',
        read_only=True,
    )
    camera_rate = declare(
        node, 'camera.rate', 120.0, 'Frame rate, Hz of simulated time.', (1.0, 1000.0), read_only=True
    )
    camera_config = declare(
        node,
        'camera.config',
        '',
        'Camera YAML (the schema calibrate writes); empty: the nominal camera 0.48 m above the plate.',
        read_only=True,
    )
    estimate_timeout = declare(
        node,
        'camera.estimate_timeout',
        0.5,
        'Lockstep: wall seconds to wait '
        "for the vision estimate of a period's last frame before the next "
        'sample goes out anyway (the ball may be lost).',
        (0.0, 600.0),
    )
    pace_with_vision = declare(
        node,
        'camera.pace_with_vision',
        False,
        'Lockstep with publish_ball_state '
        "(camera open loop): wait for each period's vision estimate on "
        "vision/ball/state as if it were the loop's, so the vision node "
        'keeps up (it steers nothing).',
        read_only=True,
    )
    hide_ball = declare(
        node,
        'camera.hide_ball',
        '',
        "Simulated intervals 'start:end,...' (s) in which the ball is hidden from the camera (a hand over it).",
        read_only=True,
    )
    initial = tuple(
        declare(node, f'initial.{n}', 0.0, f'Initial {n} (m, rad, m/s, rad/s).', (-1.0, 1.0)) for n in INITIAL_STATE
    )
    n_sub = steps_per_period(period, dt)
    max_catchup = declare(
        node,
        'realtime_max_catchup',
        0.05,
        'Real time: the most wall time (s) one '
        'tick integrates after a stall; beyond it simulated time lags the wall clock.',
        (0.001, 10.0),
        read_only=True,
    )
    hidden: tuple[tuple[float, float], ...] = ()
    if camera_enable:
        check_camera_rate(camera_rate, dt)
        hidden = tuple(parse_intervals(hide_ball, 'camera.hide_ball'))
    return SimConfig(
        plant=plant,
        time_mode=time_mode,
        dt=dt,
        period=period,
        n_sub=n_sub,
        duration=duration,
        command_timeout=command_timeout,
        on_missing=on_missing,
        resend_period=resend_period,
        realtime_timeout=realtime_timeout,
        stale_policy=stale_policy,
        level_bandwidth=level_bandwidth,
        load_time_constant=load_tc,
        wait_subscribers=wait_subscribers,
        wait_publishers=wait_publishers,
        wait_readers=tuple(wait_readers),
        wait_writers=tuple(wait_writers),
        wait_observers=tuple(wait_observers),
        startup_timeout=startup_timeout,
        publish_ball_state=publish_ball_state,
        seed=seed,
        latency_report=latency_report,
        camera_enable=camera_enable,
        camera_rate=camera_rate,
        camera_config=camera_config,
        estimate_timeout=estimate_timeout,
        pace_with_vision=pace_with_vision,
        hidden=hidden,
        initial=initial,
        max_catchup_steps=int(round(max_catchup / dt)),
    )
