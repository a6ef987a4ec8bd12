"""The stale-command policy against hand computations."""

import math

import pytest

from ballplate_common.stale_policy import StaleCommandPolicy

JOINTS = ('plate_x', 'plate_y')
I_PX, I_PY = 4.315e-3, 5.0e-3  # kg m^2 (Table 2's corrected I_px; a different I_py)


def test_a_fresh_command_is_held_and_a_stale_one_levels_the_plate():
    policy = StaleCommandPolicy(
        JOINTS, timeout=0.3, policy='level', inertias=(I_PX, I_PY), bandwidth=30.0, load_time_constant=1.0
    )
    policy.accepted('plate_y', 0.02, wall=10.0)
    assert policy.torque(1, 10.29, angle=0.1, rate=1.0) == (0.02, False)  # 0.29 s old: held
    # stale: Kp = I w^2 = 5e-3 * 900 = 4.5, Kd = 2 I w = 0.3; load = the one command, 0.02
    torque, stale = policy.torque(1, 10.31, angle=0.01, rate=-0.1)
    assert stale and torque == pytest.approx(0.02 - 4.5 * 0.01 + 0.3 * 0.1)
    # a joint never commanded is stale from the start, with no load
    torque, stale = policy.torque(0, 10.31, angle=-0.02, rate=0.0)
    assert stale and torque == pytest.approx(I_PX * 900 * 0.02)


def test_the_load_is_the_running_mean_of_the_commands():
    policy = StaleCommandPolicy(JOINTS, timeout=0.1, policy='level', inertias=(I_PX, I_PY), load_time_constant=1.0)
    policy.accepted('plate_x', 0.0, wall=0.0)
    policy.accepted('plate_x', 0.01, wall=1.0)  # one time constant later: 1 - 1/e of the step
    assert policy.load('plate_x') == pytest.approx(0.01 * (1 - math.exp(-1.0)))
    # an oscillating command averages out: +-a alternating every 10 ms, mean ~ 0
    for k in range(2, 1000):
        policy.accepted('plate_x', 0.03 * (-1) ** k, wall=1.0 + 0.01 * k)
    assert abs(policy.load('plate_x')) < 0.03 * 0.01


def test_zero_policy_and_bad_configuration():
    policy = StaleCommandPolicy(JOINTS, timeout=0.1, policy='zero')
    policy.accepted('plate_x', 0.05, wall=0.0)
    assert policy.torque(0, 0.05, 0.1, 0.0) == (0.05, False)
    assert policy.torque(0, 0.2, 0.1, 0.0) == (0.0, True)
    with pytest.raises(ValueError):
        StaleCommandPolicy(JOINTS, 0.1, policy='hold')
    with pytest.raises(ValueError):
        StaleCommandPolicy(JOINTS, 0.1, policy='level', inertias=(I_PX,))
