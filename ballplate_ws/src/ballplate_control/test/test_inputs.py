"""Input selection: deterministic in lockstep, stale detection in real time."""

import pytest

from ballplate_control.inputs import READY, STALE, WAIT, InputBuffer

MS = 1_000_000
REF = (0.1, 0.0, 0.0, 0.0, 0.0)


def test_synchronised_waits_for_reference_of_the_sample_and_a_new_ball_state():
    buf = InputBuffer(synchronised=True, ball_timeout_s=0.1, reference_timeout_s=0.5)
    buf.add_ball(0, 0.0, 0.0)
    assert buf.select(0).status == WAIT  # no reference for t=0 yet
    buf.add_reference(0, REF)
    sel = buf.select(0)
    assert sel.status == READY and sel.ball.stamp_ns == 0 and sel.reference == REF
    buf.add_reference(10 * MS, (0.2, 0, 0, 0, 0))
    assert buf.select(10 * MS).status == WAIT  # ball for step 1 not in yet
    buf.add_ball(10 * MS, 0.01, 0.0)
    buf.add_reference(20 * MS, (0.3, 0, 0, 0, 0))  # arrives early: must not be used for step 1
    sel = buf.select(10 * MS)
    assert sel.status == READY and sel.ball.position == 0.01 and sel.reference[0] == 0.2


def test_synchronised_uses_delayed_ball_states_by_stamp():
    buf = InputBuffer(synchronised=True, ball_timeout_s=0.1, reference_timeout_s=0.5)
    for k in range(3):
        buf.add_reference(k * 10 * MS, REF)
    buf.add_ball(-20 * MS, 0.5, 0.0)  # measured 20 ms before the sample
    assert buf.select(0).ball.position == 0.5


def test_latest_policy_detects_stale_inputs():
    buf = InputBuffer(synchronised=False, ball_timeout_s=0.05, reference_timeout_s=0.5)
    assert buf.select(0).status == STALE
    buf.add_ball(0, 0.0, 0.0)
    buf.add_reference(0, REF)
    assert buf.select(40 * MS).status == READY
    sel = buf.select(60 * MS)
    assert sel.status == STALE and 'ball state' in sel.reason


@pytest.mark.parametrize('pos, vel', [(float('nan'), 0.0), (0.0, float('inf'))])
def test_non_finite_ball_state_rejected(pos, vel):
    buf = InputBuffer(synchronised=False, ball_timeout_s=0.05, reference_timeout_s=0.5)
    with pytest.raises(ValueError):
        buf.add_ball(0, pos, vel)


def test_bad_reference_rejected():
    buf = InputBuffer(synchronised=False, ball_timeout_s=0.05, reference_timeout_s=0.5)
    with pytest.raises(ValueError):
        buf.add_reference(0, (0.0, 0.0))
    with pytest.raises(ValueError):
        buf.add_reference(0, (0.0, float('nan'), 0, 0, 0))
