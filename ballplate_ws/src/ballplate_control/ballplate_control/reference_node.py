"""Reference node: each ball axis's x_d and its first four derivatives on ``reference/<axis>``.

Selectable by scenario or trajectory kind; retargetable while running by a parameter change
(``ros2 param set /reference target_x 0.05``) or by a goal on ``reference/goal``
(geometry_msgs/PointStamped), always through the smooth blend of ballplate_control.reference.
It publishes on a timer of the node clock and, with ``use_sim_time``, on every ``/clock`` message
as well (a lockstep simulator waits for the controllers, which wait for this node's reference: a
sim-time timer that missed its wake-up stalled that loop for the controllers' 2 s sync timeout,
and they answered with zero torque); it also publishes once at start-up so the first sample
(t = 0) has its reference.
"""

from __future__ import annotations

import math

from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ballplate_common import cdr
from ballplate_common import interfaces as itf
from ballplate_common.rosutil import declare, run_node, stamp_to_ns, stream_qos
from ballplate_common.scenarios import SCENARIOS, TRAJECTORY_OPTIONS, Scenario, get_scenario
from ballplate_control.reference import ReferenceGenerator, apply_update
from ballplate_control.trajectories import KINDS, make_trajectory

REFERENCE_QOS = stream_qos(transient=True)  # transient-local: a late controller still gets the t = 0 reference
TRAJECTORY_KINDS = KINDS
#: At most this many grid stamps are published at once after a stall (real time).
MAX_CATCH_UP = 100
#: Parameters that shape the trajectory; changing any of them at run time retargets.
SHAPE_PARAMS = (
    'trajectory',
    'target_x',
    'target_y',
    'radius',
    'omega',
    'size',
    'side',
    'period',
    'transition_s',
    'path_seed',
    'amplitude',
    'bandwidth',
)
#: The node parameters of each kind, as make_trajectory's keywords (target: target_x, target_y).
KIND_PARAMS = {
    'fixed': ('target', 'transition_s'),
    'circle': ('radius', 'omega'),
    'figure8': ('size', 'omega'),
    'square': ('side', 'period'),
    'wander': ('path_seed', 'amplitude', 'bandwidth'),
}


def trajectory_from_values(values: dict):
    """Build a trajectory from the node's shape parameters (raises ValueError on bad values)."""
    kind = values['trajectory']
    if kind not in KIND_PARAMS:
        raise ValueError(f'unknown trajectory {kind!r}; known: {", ".join(TRAJECTORY_KINDS)}')
    params = {
        key: (values['target_x'], values['target_y']) if key == 'target' else values[key] for key in KIND_PARAMS[kind]
    }
    return make_trajectory(kind, **params)


def default_values(scenario: Scenario) -> dict:
    """The shape parameters' defaults: the scenario's own, else the first scenario's that has
    the parameter (so that switching `trajectory` at run time starts from a scenario's path),
    but the target: the plate's centre."""
    out: dict = {'trajectory': scenario.trajectory}
    for key in TRAJECTORY_OPTIONS:
        if key == 'target':
            out['target_x'], out['target_y'] = (float(v) for v in scenario.trajectory_params.get(key, (0.0, 0.0)))
            continue
        owner = next(sc for sc in (scenario, *SCENARIOS.values()) if key in sc.trajectory_params)
        out[key] = float(owner.trajectory_params[key])
    return out


def declare_trajectory(node) -> tuple[str, dict]:
    """Declare `scenario` and the trajectory's shape parameters on `node` (the reference node's,
    and the adaptive controller's, which builds its table along the same path): (scenario name,
    the values trajectory_from_values takes)."""
    scenario_name = declare(
        node,
        'scenario',
        'circle',
        'Scenario whose trajectory is the default.',
        choices=tuple(SCENARIOS),
        read_only=True,
    )
    defaults = default_values(get_scenario(scenario_name))
    # the ranges are the runner's and the scripts' (ballplate_common.scenarios.TRAJECTORY_OPTIONS)
    target = TRAJECTORY_OPTIONS['target']
    described = {
        'target_x': ('Fixed point x, m.', target),
        'target_y': ('Fixed point y, m.', target),
        'radius': ('Circle radius, m.', TRAJECTORY_OPTIONS['radius']),
        'omega': ('Angular rate of the circle and the figure eight, rad/s.', TRAJECTORY_OPTIONS['omega']),
        'size': (
            'Figure eight: x half-extent, m (x = size sin wt, y = size/2 sin 2wt).',
            TRAJECTORY_OPTIONS['size'],
        ),
        'side': ('Square: side, m.', TRAJECTORY_OPTIONS['side']),
        'period': ('Square: time for all four sides, s (it rests at each corner).', TRAJECTORY_OPTIONS['period']),
        'transition_s': (
            'Fixed point: smooth transition time from the start, s (0: a step).',
            TRAJECTORY_OPTIONS['transition_s'],
        ),
        'path_seed': ('Wander: seed of the random path (a whole number).', TRAJECTORY_OPTIONS['path_seed']),
        'amplitude': (
            'Wander: bound on |x| and |y|, m (the amplitudes of its components sum to it).',
            TRAJECTORY_OPTIONS['amplitude'],
        ),
        'bandwidth': ('Wander: highest component frequency, Hz.', TRAJECTORY_OPTIONS['bandwidth']),
    }
    values = {
        'trajectory': declare(node, 'trajectory', defaults['trajectory'], 'Trajectory kind.', choices=KINDS),
        **{
            name: declare(node, name, defaults[name], text, (option.low, option.high))
            for name, (text, option) in described.items()
        },
    }
    return scenario_name, values


class ReferenceNode(Node):
    def __init__(self) -> None:
        super().__init__('reference')
        scenario_name, self.values = declare_trajectory(self)
        self.blend_s = declare(self, 'blend_s', 1.0, 'Blend time when retargeting at run time, s.', (0.0, 60.0))
        rate = declare(self, 'rate', 100.0, 'Publishing rate, Hz (node clock).', (1.0, 2000.0), read_only=True)
        self.lookahead_ns = int(
            round(
                1e9
                * declare(
                    self,
                    'lookahead',
                    0.01,
                    'Publish the reference for now + lookahead (s), one control period '
                    'by default, so a controller never waits for it (it uses the newest stamped <= its sample).',
                    (0.0, 1.0),
                    read_only=True,
                )
            )
        )
        # Trajectory time starts when this node does: t = 0 under a lockstep /clock (which starts at
        # 0), the node's start in real time (so a circle starts at its t = 0 point, not at a phase
        # set by the wall clock's epoch).
        self.generator = ReferenceGenerator(
            trajectory_from_values(self.values), t0=self.get_clock().now().nanoseconds * 1e-9
        )
        self.publishers_ = {
            axis: self.create_publisher(JointState, itf.TOPIC_REFERENCE.format(axis=axis), REFERENCE_QOS)
            for axis in itf.AXES
        }
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_subscription(PointStamped, itf.TOPIC_REFERENCE_GOAL, self._on_goal, 10)
        self.period_ns = int(round(1e9 / rate))
        now_ns = self.get_clock().now().nanoseconds
        self.next_stamp_ns = now_ns - now_ns % self.period_ns  # the grid point at or before now
        self.create_timer(1.0 / rate, self._publish)
        if self.get_parameter('use_sim_time').value:
            # the time itself, not the node clock: this callback may run before the time source's
            self.create_subscription(Clock, '/clock', self._on_clock, stream_qos())
        self._publish()  # the first sample (t = 0 in simulation) has its reference
        self.get_logger().info(f'reference: scenario {scenario_name}, {self.values}')

    def _on_clock(self, msg: Clock) -> None:
        self._publish(stamp_to_ns(msg.clock))

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _publish(self, now_ns: int | None = None) -> None:
        """Publish every grid stamp up to now + lookahead that has not been published yet.

        A timer on a simulated clock fires once however far /clock jumped, and a busy machine
        delays it: catching up on the grid (k / rate) means every control sample's reference is
        on the wire, in order, whatever the timer did, so a lockstep run stays deterministic.
        """
        if now_ns is None:
            now_ns = self.get_clock().now().nanoseconds
        horizon_ns = now_ns + self.lookahead_ns
        burst = 0
        while self.next_stamp_ns <= horizon_ns and burst < MAX_CATCH_UP:
            self._publish_at(self.next_stamp_ns)
            self.next_stamp_ns += self.period_ns
            burst += 1
        if self.next_stamp_ns <= horizon_ns:  # after a long stall: skip ahead, don't flood
            self.next_stamp_ns = horizon_ns - horizon_ns % self.period_ns + self.period_ns

    def _publish_at(self, stamp_ns: int) -> None:
        ref = self.generator.sample(stamp_ns * 1e-9)
        for row, axis in enumerate(itf.AXES):
            self.publishers_[axis].publish(
                cdr.encode_joint_state(stamp_ns, itf.PLATE_FRAME, itf.REFERENCE_NAMES, [float(v) for v in ref[row]])
            )

    def _retarget(self, values: dict, trajectory) -> None:
        self.generator.retarget(trajectory, self._now(), self.blend_s)
        self.values = values
        self.get_logger().info(f'retargeted to {values} (blend {self.blend_s} s)')

    def _on_set_parameters(self, params) -> SetParametersResult:
        """One update (set_parameters_atomically: all of a client's list; set_parameters: one at a
        time) is one retarget: kind and options switched together blend once."""
        values, blend_s = apply_update(self.values, self.blend_s, ((p.name, p.value) for p in params), SHAPE_PARAMS)
        if values == self.values:
            self.blend_s = blend_s
            return SetParametersResult(successful=True)
        try:
            trajectory = trajectory_from_values(values)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.blend_s = blend_s
        self._retarget(values, trajectory)
        return SetParametersResult(successful=True)

    def _on_goal(self, msg: PointStamped) -> None:
        x, y = msg.point.x, msg.point.y
        if not (math.isfinite(x) and math.isfinite(y)):
            self.get_logger().error(f'goal ({x}, {y}) rejected: not finite', throttle_duration_sec=2.0)
            return
        values = dict(self.values, trajectory='fixed', target_x=float(x), target_y=float(y), transition_s=0.0)
        try:
            trajectory = trajectory_from_values(values)
        except ValueError as exc:
            self.get_logger().error(f'goal ({x}, {y}) rejected: {exc}', throttle_duration_sec=2.0)
            return
        self._retarget(values, trajectory)
        # the parameters read the goal (a client's parameter panel shows it); the same values as
        # self.values now, so _on_set_parameters does not retarget again
        names = ('trajectory', 'target_x', 'target_y', 'transition_s')
        result = self.set_parameters_atomically([Parameter(n, value=values[n]) for n in names])
        if not result.successful:
            self.get_logger().warning(f'goal ({x}, {y}): the parameters still read the last set: {result.reason}')


def main(args=None) -> int:
    return run_node(ReferenceNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
