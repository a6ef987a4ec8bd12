"""A headless run (ballplate_bringup.experiment) written as the node graph records it: the same
topics, message types and stamps as ``scripts/sim.sh``'s ``run.mcap`` (docs/recording.md), so
that whatever reads a graph's bag (analyze.sh, identify.sh, replay) reads this one alike.

    experiment excite --controller afl --plant-params plant.yaml --bag excite.mcap
    record_run('excite.mcap', plant, 'excite', seed=1)      # the same from Python

Stamps are the graph's: a control instant t_k = k T on plate/joint_states (position, velocity
and the torque the plate got over the last plant step, as the simulator publishes it), the
command of each joint stamped with the sample it answers, ball/state stamped with its sample time
(the profile's delay repeats the first sample's stamp, as the simulator's sensor does), the
truth on ground_truth/ball/state, and the reference stacks. No /clock and no internals: nothing
that reads a run needs them.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from pathlib import Path

import numpy as np

from ballplate_common import cdr
from ballplate_common import interfaces as itf
from ballplate_record.mcap_rosbag import BagWriter, full_message_definition
from ballplate_sim.samples import odometry

ODOMETRY, JOINT_STATE = 'nav_msgs/msg/Odometry', 'sensor_msgs/msg/JointState'
#: topic -> type, as the graph's recorder names them
TOPICS = {
    '/' + itf.TOPIC_BALL_STATE: ODOMETRY,
    '/' + itf.TOPIC_GROUND_TRUTH: ODOMETRY,
    '/' + itf.TOPIC_JOINT_STATES: JOINT_STATE,
    '/' + itf.TOPIC_EFFORT_COMMAND: JOINT_STATE,
    **{'/' + itf.TOPIC_REFERENCE.format(axis=a): JOINT_STATE for a in itf.AXES},
}


def write_bag(
    path: str | Path, series: Mapping[str, np.ndarray], metadata: Mapping[str, str], leave_out: Collection[str] = ()
) -> int:
    """Write a run's series (experiment.RunResult.series) to an MCAP bag at `path`; returns the
    number of messages. `metadata`: the 'ballplate' record (scenario, controller, profile, seed,
    trajectory options), as the graph's recorder writes it; `leave_out`: topics not to write (a
    test's incomplete bag)."""
    writer = BagWriter(path)
    channels = {
        topic: writer.add_topic(topic, type_name, full_message_definition(type_name))
        for topic, type_name in TOPICS.items()
        if topic not in leave_out
    }
    writer.add_metadata('ballplate', dict(metadata))
    joints = (itf.JOINT_X, itf.JOINT_Y)
    # the command of joint theta_x comes from the y-ball law and the other way round (experiment.Q_INDEX)
    n = int(series['t'].size)
    count = 0

    def put(topic: str, data: bytes, stamp_ns: int) -> None:
        nonlocal count
        if topic not in leave_out:
            writer.write(channels[topic], data, stamp_ns)
            count += 1

    try:
        for k in range(n):
            stamp = int(round(series['t'][k] * 1e9))
            ball_stamp = int(round(series['ball_stamp'][k] * 1e9))
            for a, axis in enumerate(itf.AXES):
                put(
                    '/' + itf.TOPIC_REFERENCE.format(axis=axis),
                    cdr.encode_joint_state(
                        stamp, itf.PLATE_FRAME, itf.REFERENCE_NAMES, [float(v) for v in series['reference_stack'][k, a]]
                    ),
                    stamp,
                )
            if np.all(np.isfinite(series['ball_position'][k])):
                put(
                    '/' + itf.TOPIC_BALL_STATE,
                    odometry(ball_stamp, series['ball_position'][k], series['ball_velocity'][k]),
                    stamp,
                )
            put('/' + itf.TOPIC_GROUND_TRUTH, odometry(stamp, series['position'][k], series['velocity'][k]), stamp)
            put(
                '/' + itf.TOPIC_JOINT_STATES,
                cdr.encode_joint_state(
                    stamp,
                    itf.PLATE_FRAME,
                    joints,
                    [float(v) for v in series['plate_angle'][k]],
                    [float(v) for v in series['plate_rate'][k]],
                    [float(v) for v in series['effort_applied'][k]],
                ),
                stamp,
            )
            for j, joint in enumerate(joints):
                put(
                    '/' + itf.TOPIC_EFFORT_COMMAND,
                    cdr.encode_joint_state(stamp, itf.PLATE_FRAME, (joint,), effort=(float(series['tau'][k, j]),)),
                    stamp + 1,  # after the sample it answers
                )
    finally:
        writer.finish()
    return count


def record_run(path: str | Path, plant, scenario: str, seed: int = 0, controller: str = 'afl') -> str:
    """A headless run of `scenario` on `plant` (PlantParams) written as the graph's bag; its path."""
    from ballplate_bringup.experiment import run
    from ballplate_common.scenarios import get_scenario

    result = run(get_scenario(scenario), controller, seed=seed, plant=plant)
    write_bag(path, result.series, {'scenario': scenario, 'controller': controller, 'seed': str(seed)})
    return str(path)
