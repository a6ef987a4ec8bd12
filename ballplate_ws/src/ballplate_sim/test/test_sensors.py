"""The simulated ball measurement: delay in whole samples, seeded noise."""

import numpy as np
import pytest

from ballplate_sim.sensors import BallSensor


def test_no_noise_no_delay_is_truth():
    s = BallSensor(0.01)
    t, p, v = s.measure(0.5, [0.1, -0.1], [0.0, 1.0])
    assert t == 0.5 and p.tolist() == [0.1, -0.1] and v.tolist() == [0.0, 1.0]


def test_delay_rounds_to_samples():
    s = BallSensor(0.01, delay_s=0.021)  # 2 samples
    out = [s.measure(k * 0.01, [k, 0], [0, 0]) for k in range(5)]
    assert [o[0] for o in out] == pytest.approx([0.0, 0.0, 0.0, 0.01, 0.02])
    assert out[4][1][0] == 2


def test_noise_is_seeded_with_the_stated_spread():
    a = BallSensor(0.01, position_noise_std=1e-3, rng=np.random.default_rng(7))
    b = BallSensor(0.01, position_noise_std=1e-3, rng=np.random.default_rng(7))
    xs = np.array([a.measure(k * 0.01, [0, 0], [0, 0])[1] for k in range(4000)])
    ys = np.array([b.measure(k * 0.01, [0, 0], [0, 0])[1] for k in range(4000)])
    assert np.array_equal(xs, ys)
    assert xs.std() == pytest.approx(1e-3, rel=0.05)


def test_bad_arguments():
    with pytest.raises(ValueError):
        BallSensor(0.0)
    with pytest.raises(ValueError):
        BallSensor(0.01, delay_s=-1)
