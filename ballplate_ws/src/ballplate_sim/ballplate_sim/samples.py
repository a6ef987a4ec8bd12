"""What the simulator publishes, serialised (ballplate_common.cdr), without ROS.

rclpy's message conversion cost ~35 µs a step in the simulator (an Odometry ~26 µs), a third of
the step's integration: the node publishes these bytes as they are (``raw``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ballplate_common import cdr
from ballplate_common import interfaces as itf
from ballplate_sim.sensors import BallSensor

JOINTS = (itf.JOINT_X, itf.JOINT_Y)
CLOCK, BALL, TRUTH, JOINT_STATES = 'clock', 'ball', 'truth', 'joint_states'


def odometry(stamp_ns: int, pos: Sequence[float] | np.ndarray, vel: Sequence[float] | np.ndarray) -> bytes:
    """A ball state on the plate (frame plate, child ball; position m, twist.linear m/s)."""
    return cdr.encode_odometry(
        stamp_ns,
        itf.PLATE_FRAME,
        itf.BALL_FRAME,
        (float(pos[0]), float(pos[1]), 0.0),
        (0.0, 0.0, 0.0, 1.0),
        (float(vel[0]), float(vel[1]), 0.0),
    )


def make_samples(
    stamp_ns: int,
    q: np.ndarray,
    qd: np.ndarray,
    tau_applied: Sequence[float] | np.ndarray,
    *,
    clock: bool,
    sensor: BallSensor | None,
    truth: bool,
) -> list[tuple[str, bytes]]:
    """The samples of one step, in publishing order, as (stream, CDR) pairs.

    ``clock``: /clock (lockstep); ``sensor``: ball/state as the sensor measures it now (None: a
    vision node provides it); ``truth``: ground_truth/ball/state. joint_states come last: they
    trigger the controllers, whose other inputs are then (usually) in. The ball is measured here,
    once per step: a re-send repeats these bytes, noise draws included.
    """
    out = []
    if clock:
        out.append((CLOCK, cdr.encode_clock(stamp_ns)))
    if sensor is not None:
        t_meas, pos, vel = sensor.measure(stamp_ns * 1e-9, q[:2], qd[:2])
        out.append((BALL, odometry(int(round(t_meas * 1e9)), pos, vel)))
    if truth:
        out.append((TRUTH, odometry(stamp_ns, q[:2], qd[:2])))
    out.append(
        (
            JOINT_STATES,
            cdr.encode_joint_state(
                stamp_ns,
                itf.PLATE_FRAME,
                JOINTS,
                (float(q[2]), float(q[3])),
                (float(qd[2]), float(qd[3])),
                [float(v) for v in tau_applied],
            ),
        )
    )
    return out


class FrameSource:
    """The virtual camera's frames (bgr8 Image CDR) of the plant state, the ball hidden in the
    ``hidden`` intervals of simulated time ((start, end) s, start inclusive)."""

    def __init__(self, camera, rng: np.random.Generator, hidden: Sequence[tuple[float, float]] = ()) -> None:
        self.camera, self.rng, self.hidden = camera, rng, tuple(hidden)
        self.frame_id = camera.camera_info()['frame_id']

    def frame(self, stamp_ns: int, q: np.ndarray, qd: np.ndarray) -> bytes:
        t = stamp_ns * 1e-9
        visible = not any(start <= t < end for start, end in self.hidden)
        img = self.camera.render(q, qd, self.rng, ball_visible=visible)
        return cdr.encode_image(
            stamp_ns, self.frame_id, int(img.shape[0]), int(img.shape[1]), 'bgr8', int(img.shape[1] * 3), img.tobytes()
        )
