"""The simulator's serialised samples and frames, read back with the CDR decoders."""

import numpy as np

from ballplate_common import cdr
from ballplate_sim.samples import BALL, CLOCK, JOINT_STATES, TRUTH, FrameSource, make_samples
from ballplate_sim.sensors import BallSensor

MS = 1_000_000


def test_samples_in_order_with_the_ball_measured_one_sample_late():
    sensor = BallSensor(0.01, delay_s=0.01)  # one sample of delay
    q1, qd1 = np.array([0.01, -0.02, 0.003, -0.004]), np.array([0.1, -0.2, 0.03, -0.04])
    q2, qd2 = np.array([0.02, -0.03, 0.005, -0.006]), np.array([0.2, -0.3, 0.05, -0.06])
    make_samples(10 * MS, q1, qd1, (0.0, 0.0), clock=True, sensor=sensor, truth=True)
    out = make_samples(20 * MS, q2, qd2, (0.25, -0.5), clock=True, sensor=sensor, truth=True)
    assert [stream for stream, _ in out] == [CLOCK, BALL, TRUTH, JOINT_STATES]  # joint states last
    data = dict(out)
    # /clock: a builtin_interfaces/Time after the 4-byte CDR header
    assert int.from_bytes(data[CLOCK][4:8], 'little') == 0 and int.from_bytes(data[CLOCK][8:12], 'little') == 20 * MS
    ball = cdr.decode_odometry(data[BALL])
    assert ball.stamp_ns == 10 * MS and ball.position == (0.01, -0.02, 0.0) and ball.linear == (0.1, -0.2, 0.0)
    assert (ball.frame_id, ball.child_frame_id) == ('plate', 'ball')
    truth = cdr.decode_odometry(data[TRUTH])
    assert truth.stamp_ns == 20 * MS and truth.position == (0.02, -0.03, 0.0) and truth.linear == (0.2, -0.3, 0.0)
    joints = cdr.decode_joint_state(data[JOINT_STATES])
    assert joints == (20 * MS, 'plate', ('plate_x', 'plate_y'), (0.005, -0.006), (0.05, -0.06), (0.25, -0.5))


def test_streams_left_out():
    out = make_samples(0, np.zeros(4), np.zeros(4), (0.0, 0.0), clock=False, sensor=None, truth=False)
    assert [stream for stream, _ in out] == [JOINT_STATES]


class StubCamera:
    """Records what it was asked to render; a 2 x 3 image whose pixels say whether the ball shows."""

    def __init__(self):
        self.calls = []

    def camera_info(self):
        return {'frame_id': 'camera'}

    def render(self, q, qd, rng, ball_visible=True):
        self.calls.append((list(q), ball_visible))
        return np.full((2, 3, 3), 255 if ball_visible else 0, np.uint8)


def test_frames_hide_the_ball_in_the_given_intervals_start_inclusive():
    camera = StubCamera()
    frames = FrameSource(camera, np.random.default_rng(0), hidden=[(0.5, 1.0)])
    q = np.array([0.1, 0.0, 0.0, 0.0])
    for stamp_ns in (499 * MS, 500 * MS, 999 * MS, 1000 * MS):
        image = cdr.decode_image(frames.frame(stamp_ns, q, np.zeros(4)))
        assert (image.stamp_ns, image.frame_id, image.height, image.width, image.encoding, image.step) == (
            stamp_ns,
            'camera',
            2,
            3,
            'bgr8',
            9,
        )
    assert [visible for _, visible in camera.calls] == [True, False, False, True]
    assert camera.calls[0][0] == [0.1, 0.0, 0.0, 0.0]
