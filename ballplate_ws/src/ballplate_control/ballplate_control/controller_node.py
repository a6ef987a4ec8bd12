"""Controller node: one ball axis's AFL (+ NN-PID) law, one process per axis (``axis`` parameter).

Event-driven on ``plate/joint_states``, read in real time from the first valid reference on (a
simulator waits for its readers, so a run starts with every controller holding its reference;
synchronised inputs wait for each sample's reference instead): for each sample it
takes the ball state and reference that ballplate_control.inputs selects, calls the pure
AxisController, and publishes the command on ``plate/effort_command`` stamped with the sample it
answers, plus its internals on ``controller/<axis>/internals``. Any bad input -- stale or missing,
NaN/inf, a state out of range, an exception in the law -- gives zero torque for that sample, a
rate-limited error and an ERROR diagnostic; the node keeps running. A repeated sample stamp (the
lockstep simulator re-sends an unanswered sample) is answered with the cached command without
running the law again.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.subscription import Subscription
from sensor_msgs.msg import JointState

from ballplate_common import cdr
from ballplate_common import interfaces as itf
from ballplate_common.dynamics import model_accelerations
from ballplate_common.rosutil import declare, declare_plant_params, run_node, steady_clock, stream_qos
from ballplate_common.scenarios import axis_seed
from ballplate_control.adaptive import AdaptiveFeedforward, refit
from ballplate_control.axis_controller import NODE_MODES, AxisConfig, AxisController
from ballplate_control.inputs import STALE, WAIT, InputBuffer
from ballplate_control.reference_node import declare_trajectory, trajectory_from_values

COMMAND_QOS = stream_qos()
REFERENCE_QOS = stream_qos(transient=True)  # transient-local: a late controller still gets the t = 0 reference


def flatten(mapping, prefix=''):
    out = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(flatten(value, name + '.'))
        else:
            out[name] = value
    return out


def ros_value(value):
    """A declarable parameter default (ROS has no tuples or None)."""
    if isinstance(value, tuple):
        value = list(value)
    if (
        isinstance(value, list)
        and value
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    ):
        return [float(v) for v in value]
    return value


class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__('controller')
        self.axis = declare(
            self,
            'axis',
            'x',
            'Ball axis this process controls (x tilts plate_y, y tilts plate_x).',
            choices=itf.AXES,
            read_only=True,
        )
        self.mode = declare(
            self,
            'mode',
            'aflnn',
            'afl (base controller alone), aflnn (with the NN-PID compensator, eq. 33) or adaptive (AFL + '
            'the inverse dynamics of a model refitted online; lockstep only); bound (the inverse-dynamics '
            'yardstick) is headless only: python -m ballplate_bringup.experiment.',
            choices=NODE_MODES,
            read_only=True,
        )
        seed = declare(
            self, 'seed', 0, 'Run seed; the axis derives its NN weight seed from it.', (0, 2**31 - 1), read_only=True
        )
        self.joint = itf.JOINT_FOR_AXIS[self.axis]
        self.axis_index = itf.AXES.index(self.axis)
        sync = declare(
            self,
            'sync_inputs',
            'auto',
            'Input policy: synchronised (lockstep stamps), latest, or auto (synchronised when use_sim_time).',
            choices=('auto', 'synchronised', 'latest'),
            read_only=True,
        )
        use_sim_time = self.get_parameter('use_sim_time').value
        synchronised = sync == 'synchronised' or (sync == 'auto' and use_sim_time)
        ball_timeout = declare(
            self,
            'ball_timeout',
            0.1,
            'Ball state older than this (s) vs the joint sample is stale: zero torque.',
            (0.001, 10.0),
        )
        ref_timeout = declare(self, 'reference_timeout', 0.5, 'Reference older than this (s) is stale.', (0.001, 60.0))
        self.wait_timeout = declare(
            self,
            'sync_timeout',
            2.0,
            "Synchronised policy: wall seconds to wait for a sample's inputs before answering it with zero torque.",
            (0.001, 600.0),
        )
        self.position_limit = declare(
            self,
            'position_limit',
            0.2,
            'A ball beyond this (m) from the centre is out of range: zero torque.',
            (0.0, 10.0),
        )
        self.angle_limit = declare(
            self, 'angle_limit', 0.35, 'A plate angle beyond this (rad) is out of range: zero torque.', (0.0, 3.2)
        )
        design = declare_plant_params(self)
        config_defaults = flatten(dataclasses.asdict(AxisConfig()))
        config_values = {
            name: declare(
                self,
                f'controller.{name}',
                ros_value(default),
                f'AxisConfig.{name} (docs/controller.md).',
                read_only=True,
            )
            for name, default in config_defaults.items()
            if ros_value(default) is not None
        }
        config = AxisConfig.from_mapping(config_values)
        self.learner: AdaptiveFeedforward | None = None
        if self.mode == 'adaptive':
            self.learner = self._adaptive_learner(config, design, synchronised)
        self.law = AxisController(
            axis=self.axis,
            mode=self.mode,
            config=config,
            design=design,
            seed=axis_seed(seed, self.axis),
            feedforward=None if self.learner is None else self.learner.table,
        )
        self.inputs = InputBuffer(synchronised, ball_timeout, ref_timeout)

        self.pub_cmd = self.create_publisher(JointState, itf.TOPIC_EFFORT_COMMAND, COMMAND_QOS)
        self.pub_internals = self.create_publisher(JointState, itf.TOPIC_INTERNALS.format(axis=self.axis), COMMAND_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(Odometry, itf.TOPIC_BALL_STATE, self._on_ball, qos_profile_sensor_data, raw=True)
        self.create_subscription(
            JointState, itf.TOPIC_REFERENCE.format(axis=self.axis), self._on_reference, REFERENCE_QOS, raw=True
        )
        # In real time (latest inputs) plate/joint_states is read from the first reference on: a
        # simulator starts once the controllers read its samples, and a sample before the
        # reference had matched was answered with zero torque (1.4 s of them in a --view run: a
        # slower discovery). Synchronised inputs wait for each sample's reference already, and a
        # lockstep replay sends nothing, references included, before the samples have readers.
        self.sub_joints: Subscription | None = None
        if synchronised:
            self._read_joints()
        # Wall-clock timers: in lockstep, sim time stands still while a sample waits for inputs.
        steady = steady_clock()
        self.create_timer(0.005, self._retry_pending, clock=steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)

        #: (stamp_ns, angle, rate, first wall time) awaiting inputs
        self.pending: tuple[int, float, float, float] | None = None
        self.pending_joints: tuple | None = None  # mode adaptive: both joints' (angles), (rates), (efforts)
        self.last_answer: tuple[int, float] | None = None  # (stamp_ns, tau)
        self.status = (DiagnosticStatus.OK, 'waiting for samples')
        self.counts = {
            'samples': 0,
            'zero_torque': 0,
            'rejected_inputs': 0,
            'repeats': 0,
            'waited_ball': 0,
            'waited_reference': 0,
        }
        self.get_logger().info(
            f'controller axis={self.axis} mode={self.mode} joint={self.joint} '
            f'inputs={"synchronised" if synchronised else "latest"}'
        )

    # ------------------------------------------------------------------ adaptive
    def _adaptive_learner(self, config: AxisConfig, design, synchronised: bool) -> AdaptiveFeedforward:
        """Mode adaptive: the table along the reference node's trajectory (the same scenario and
        shape parameters, declared here too), over `duration` s at `control_period`."""
        if not (synchronised and self.get_parameter('use_sim_time').value):
            raise ValueError(
                'mode adaptive runs in lockstep only (use_sim_time, synchronised inputs): its table is '
                'indexed by simulated time and a fit holds the sample it is due at (real time: not built)'
            )
        _, values = declare_trajectory(self)
        duration = declare(
            self, 'duration', 0.0, "Mode adaptive: the run length its table covers, s (the simulator's).", (0.0, 1e5)
        )
        period = declare(self, 'control_period', 0.01, "Mode adaptive: the simulator's control period, s.", (1e-3, 0.1))
        if duration <= 0.0:
            raise ValueError('mode adaptive needs the run length: set duration (s) > 0')
        self.period_ns = int(round(period * 1e9))
        n = int(round(duration / period)) + 1
        #: stamp -> (x, y, theta_x, theta_y), (rates): what this controller saw at each answered sample
        self.fit_states: dict[int, tuple] = {}
        #: stamp of a hold's start -> (tau_x, tau_y) the plate got over it: the next sample's
        #: joint_states effort (the simulator's applied torque, the driver's measured current)
        self.fit_commands: dict[int, tuple[float, float]] = {}
        self.balls: dict[int, tuple[float, float, float, float]] = {}
        return AdaptiveFeedforward(
            trajectory_from_values(values), design, config.adaptive, period, n, model_accelerations
        )

    def _adapt(self, stamp_ns: int, ball_stamp_ns: int, joints: tuple) -> None:
        """Record sample stamp_ns's state and run the fit due at it."""
        learner = self.learner
        assert learner is not None
        ball = self.balls.get(ball_stamp_ns)
        angles, rates, efforts = joints
        if efforts is not None:
            self.fit_commands[stamp_ns - self.period_ns] = efforts
        if ball is None:
            return  # no full ball state for it: this sample cannot enter the fit's data
        self.fit_states[stamp_ns] = ((ball[0], ball[1], angles[0], angles[1]), (ball[2], ball[3], rates[0], rates[1]))
        k, off = divmod(stamp_ns, self.period_ns)
        if off or not learner.due(k):
            return
        n = min(learner.window_holds(), k)
        stamps = [(k - n + i) * self.period_ns for i in range(n + 1)]
        missing = [s for s in stamps[:-1] if s not in self.fit_commands] + [
            s for s in stamps if s not in self.fit_states
        ]
        if missing:  # samples answered without their inputs (zero torque): not data of this plant
            learner.next_fit += learner.section.every
            self.get_logger().warning(
                f'adaptive: the fit at t={stamp_ns * 1e-9:.2f}s skipped: {len(missing)} of its samples lack data'
            )
            return
        states = np.array([self.fit_states[s][0] for s in stamps])
        rates_ = np.array([self.fit_states[s][1] for s in stamps])
        commands = np.array([self.fit_commands[s] for s in stamps[:-1]])
        job = learner.begin(k, states, rates_, commands)
        if job is not None:
            started = time.monotonic()
            table = learner.finish(refit(job))
            record = learner.history[-1]
            self.get_logger().info(
                f'adaptive: fit at t={record.t:.2f}s {record.outcome} in {time.monotonic() - started:.2f} s '
                f'(factors {", ".join(f"{n} {v:.4g}" for n, v in record.factors.items())})'
            )
            if table is not None:
                self.law.set_feedforward(table)
        # keep the data a later window can need
        horizon = stamp_ns - (learner.window_holds() + 2) * self.period_ns
        for store in (self.fit_states, self.fit_commands, self.balls):
            for old in [s for s in store if s < horizon]:
                del store[old]

    # ------------------------------------------------------------------ inputs
    def _error(self, text: str) -> None:
        self.get_logger().error(text, throttle_duration_sec=2.0)
        self.status = (DiagnosticStatus.ERROR, text)

    # The subscriptions are raw and ballplate_common.cdr reads them: rclpy's conversion of an
    # Odometry (two 36-element covariances into numpy arrays) cost more than the control law.
    def _on_ball(self, data: bytes) -> None:
        try:
            msg = cdr.decode_odometry(data)
            self.inputs.add_ball(msg.stamp_ns, msg.position[self.axis_index], msg.linear[self.axis_index])
            if self.learner is not None:
                self.balls[msg.stamp_ns] = (msg.position[0], msg.position[1], msg.linear[0], msg.linear[1])
        except ValueError as exc:
            self.counts['rejected_inputs'] += 1
            self._error(f'ball state rejected: {exc}')
            return
        self._retry_pending()

    def _on_reference(self, data: bytes) -> None:
        try:
            msg = cdr.decode_joint_state(data)
            if msg.name != itf.REFERENCE_NAMES:
                raise ValueError(f'reference names {list(msg.name)} != {list(itf.REFERENCE_NAMES)}')
            self.inputs.add_reference(msg.stamp_ns, list(msg.position))
        except ValueError as exc:
            self.counts['rejected_inputs'] += 1
            self._error(f'reference rejected: {exc}')
            return
        if self.sub_joints is None:
            self._read_joints()
            self.get_logger().info(f'first reference (t={msg.stamp_ns * 1e-9:.3f}s): reading {itf.TOPIC_JOINT_STATES}')
        self._retry_pending()

    def _read_joints(self) -> None:
        self.sub_joints = self.create_subscription(
            JointState, itf.TOPIC_JOINT_STATES, self._on_joints, qos_profile_sensor_data, raw=True
        )

    def _on_joints(self, data: bytes) -> None:
        try:
            msg = cdr.decode_joint_state(data)
        except ValueError as exc:
            self.counts['rejected_inputs'] += 1
            self._error(f'joint_states rejected: {exc}')
            return
        stamp_ns = msg.stamp_ns
        if self.last_answer is not None and self.last_answer[0] == stamp_ns:
            self.counts['repeats'] += 1
            self._publish_command(stamp_ns, self.last_answer[1])
            return
        if self.pending is not None and self.pending[0] == stamp_ns:
            return
        try:
            index = msg.name.index(self.joint)
            angle, rate = float(msg.position[index]), float(msg.velocity[index])
        except (ValueError, IndexError):
            self.pending = None
            self._answer_zero(stamp_ns, f'joint_states lacks position/velocity of {self.joint}')
            return
        if self.learner is not None:
            try:
                ix, iy = msg.name.index(itf.JOINT_X), msg.name.index(itf.JOINT_Y)
                efforts = (float(msg.effort[ix]), float(msg.effort[iy])) if len(msg.effort) == len(msg.name) else None
                self.pending_joints = (
                    (float(msg.position[ix]), float(msg.position[iy])),
                    (float(msg.velocity[ix]), float(msg.velocity[iy])),
                    efforts,
                )
            except (ValueError, IndexError):
                self.pending_joints = None
        self.pending = (stamp_ns, angle, rate, time.monotonic())
        self.pending_counted = False
        self._try_answer()

    def _retry_pending(self) -> None:
        if self.pending is not None:
            self._try_answer()

    # ------------------------------------------------------------------ the law
    def _try_answer(self) -> None:
        if self.pending is None:
            return
        stamp_ns, angle, rate, since = self.pending
        selection = self.inputs.select(stamp_ns)
        if selection.status == WAIT:
            if not self.pending_counted:
                self.pending_counted = True
                self.counts['waited_' + ('reference' if 'reference' in selection.reason else 'ball')] += 1
            if time.monotonic() - since > self.wait_timeout:
                self.pending = None
                self._answer_zero(stamp_ns, f'{selection.reason} for {self.wait_timeout} s')
            return
        self.pending = None
        if selection.status == STALE:
            self._answer_zero(stamp_ns, selection.reason)
            return
        ball, reference = selection.ball, selection.reference
        assert ball is not None and reference is not None  # a READY selection carries both
        problem = None
        if not (math.isfinite(angle) and math.isfinite(rate)):
            problem = f'joint {self.joint} not finite: angle={angle}, rate={rate}'
        elif abs(angle) > self.angle_limit:
            problem = f'plate angle {angle:.3f} rad beyond {self.angle_limit} rad'
        elif abs(ball.position) > self.position_limit:
            problem = f'ball at {ball.position:.3f} m beyond {self.position_limit} m'
        if problem:
            self._answer_zero(stamp_ns, problem)
            return
        if self.learner is not None and self.pending_joints is not None:
            self._adapt(stamp_ns, ball.stamp_ns, self.pending_joints)
        try:
            out = self.law.update(stamp_ns * 1e-9, ball.position, ball.velocity, angle, rate, reference)
        except Exception as exc:  # noqa: BLE001 - any failure of the law is a zero-torque sample
            self._answer_zero(stamp_ns, f'control law failed: {type(exc).__name__}: {exc}')
            return
        if not math.isfinite(out.tau):
            self._answer_zero(stamp_ns, f'control law gave a non-finite torque {out.tau}')
            return
        if out.message:
            self.get_logger().warning(out.message, throttle_duration_sec=5.0)
        level = DiagnosticStatus.WARN if (out.diverged or out.saturated or out.beta_guarded) else DiagnosticStatus.OK
        self.status = (level, out.message or ('saturated' if out.saturated else 'running'))
        self.last_answer = (stamp_ns, out.tau)
        self.counts['samples'] += 1
        self._publish_command(stamp_ns, out.tau)
        self.pub_internals.publish(
            cdr.encode_joint_state(
                stamp_ns,
                itf.PLATE_FRAME,
                itf.INTERNALS_NAMES,
                (
                    float(out.tau),
                    float(out.tau_afl),
                    float(out.tau_nn),
                    float(out.kp),
                    float(out.ki),
                    float(out.kd),
                    1.0 if out.nn_active else 0.0,
                ),
            )
        )

    def _answer_zero(self, stamp_ns: int, reason: str) -> None:
        self.counts['zero_torque'] += 1
        self._error(f'zero torque at t={stamp_ns * 1e-9:.3f}s: {reason}')
        self.last_answer = (stamp_ns, 0.0)
        self._publish_command(stamp_ns, 0.0)

    def _publish_command(self, stamp_ns: int, tau: float) -> None:
        self.pub_cmd.publish(cdr.encode_joint_state(stamp_ns, itf.PLATE_FRAME, (self.joint,), effort=(float(tau),)))

    def _publish_diagnostics(self) -> None:
        level, text = self.status
        status = DiagnosticStatus(
            level=level, name=f'ballplate/controller_{self.axis}', message=text, hardware_id=f'controller_{self.axis}'
        )
        status.values = [KeyValue(key=k, value=str(v)) for k, v in self.counts.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(array)


def zero_on_exit(node: ControllerNode) -> None:
    """Leave a zero command behind, so a driver holding the last command holds nothing."""
    print(f'{node.get_name()}: {node.counts}', flush=True)
    if node.last_answer is not None and node.context.ok():
        node._publish_command(node.last_answer[0], 0.0)


def main(args=None) -> int:
    return run_node(ControllerNode, args, on_exit=zero_on_exit)


if __name__ == '__main__':
    raise SystemExit(main())
