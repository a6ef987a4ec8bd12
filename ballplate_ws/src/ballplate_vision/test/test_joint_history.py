"""The plate-angle history the vision node looks a frame's angles up in."""

import math

import pytest

from ballplate_vision.joint_history import AngleHistory, FrameAngleSync


def test_newest_state_at_or_before_the_frame_carried_by_its_rate():
    h = AngleHistory(span_s=2.0, max_extrapolation_s=0.05)
    assert h.at(1.0) is None
    for k in range(100):  # 100 Hz, theta_x = 0.1 t, theta_y = -0.2 t
        t = k / 100
        h.add(t, (0.1 * t, -0.2 * t), (0.1, -0.2))
    found = h.at(0.505)  # from the state at 0.50, carried 5 ms
    assert found.covered and found.age_s == pytest.approx(0.005)
    assert found.angles == pytest.approx((0.1 * 0.505, -0.2 * 0.505), abs=1e-12)
    assert h.at(0.505, extrapolate=False).angles == pytest.approx((0.05, -0.1))
    # beyond the newest state the carry stops at max_extrapolation_s, and the age says so
    late = h.at(5.0)
    assert late.angles == pytest.approx((0.1 * (0.99 + 0.05), -0.2 * (0.99 + 0.05)))
    assert late.age_s == pytest.approx(4.01)


def test_out_of_order_arrivals_are_kept_in_stamp_order():
    h = AngleHistory()
    for t in (0.00, 0.02, 0.01, 0.03):
        h.add(t, (t, 0.0))
    assert h.at(0.015).angles == (0.01, 0.0)


def test_a_frame_lagging_by_more_than_the_count_of_64_states_still_finds_its_angles():
    # the old history kept 64 states: a node 0.7 s behind at 100 Hz took one from after the frame
    h = AngleHistory(span_s=2.0)
    for k in range(300):
        h.add(k / 100, (math.sin(k / 100), 0.0))
    found = h.at(2.99 - 0.7)
    assert found.covered and found.angles[0] == pytest.approx(math.sin(2.29))


def test_states_older_than_the_span_are_dropped_and_such_a_frame_is_marked():
    h = AngleHistory(span_s=1.005)  # (off the 10 ms grid: no float tie)
    for k in range(300):
        h.add(k / 100, (k / 100, 0.0))
    assert len(h) == 101  # 1.99 .. 2.99
    found = h.at(1.0)
    assert not found.covered and found.angles == (1.99, 0.0) and found.age_s == pytest.approx(-0.99)


def test_a_clock_reset_clears_the_history_and_bad_values_are_refused():
    h = AngleHistory(span_s=1.0)
    h.add(10.0, (0.3, 0.3))
    h.add(0.0, (0.1, 0.1))  # a new simulation from t = 0
    assert len(h) == 1 and h.at(0.0).angles == (0.1, 0.1)
    with pytest.raises(ValueError):
        h.add(float('nan'), (0.0, 0.0))
    with pytest.raises(ValueError):
        h.add(1.0, (float('inf'), 0.0))
    h.add(0.5, (0.2, 0.2), (float('nan'), 1.0))  # a non-finite rate counts as zero
    assert h.at(0.52).angles == (0.2, 0.2)


def _sync(wait=0.1):
    return FrameAngleSync(AngleHistory(span_s=2.0, max_extrapolation_s=0.05), max_wait_s=wait)


def test_a_frame_ahead_of_its_joint_states_waits_for_them_and_frames_stay_in_order():
    sync = _sync()
    assert sync.submit('f0', 0.0, now=0.0) == ['f0']  # before any joint state: at once
    assert sync.add_joint(0.00, (0.0, 0.0), (0.0, 0.0), now=0.0) == []
    assert sync.submit('f1', 0.008, now=0.001) == ['f1']  # 8 ms after a joint state: current
    # the node is behind: frames of the next 0.2 s before their joint states (the CI failure)
    assert sync.submit('f2', 0.108, now=0.002) == []
    assert sync.submit('f3', 0.117, now=0.003) == []  # behind f2, whatever it has
    assert sync.pending == 2 and sync.waited == 2
    assert sync.add_joint(0.05, (0.1, 0.0), (0.0, 0.0), now=0.004) == []  # 58 ms before f2: not yet
    assert sync.add_joint(0.10, (0.2, 0.0), (0.0, 0.0), now=0.005) == ['f2', 'f3']
    assert sync.history.at(0.108).angles == (0.2, 0.0)


def test_a_joint_state_after_the_frame_releases_it_when_the_ones_between_were_lost():
    sync = _sync()
    sync.add_joint(0.00, (0.0, 0.0), (0.0, 0.0), now=0.0)
    assert sync.submit('f', 0.1, now=0.0) == []
    assert sync.add_joint(0.2, (0.1, 0.0), (0.0, 0.0), now=0.01) == ['f']  # nothing closer will come


def test_a_frame_waits_at_most_max_wait():
    sync = _sync(wait=0.1)
    sync.add_joint(0.00, (0.0, 0.0), (0.0, 0.0), now=0.0)
    assert sync.submit('f', 0.5, now=1.0) == []
    assert sync.expire(now=1.05) == []
    assert sync.expire(now=1.1) == ['f'] and sync.pending == 0
    never = _sync(wait=0.0)
    never.add_joint(0.00, (0.0, 0.0), (0.0, 0.0), now=0.0)
    assert never.submit('g', 0.5, now=0.0) == ['g']  # 0: never waits
