"""The command acceptance rule (ballplate_common.command_gate), against stamps worked by hand."""

import math

import pytest

from ballplate_common.command_gate import FUTURE, NO_SAMPLE, NON_FINITE, STALE, UNKNOWN_JOINT, UNMATCHED, CommandGate

MS = 1_000_000
# 100 Hz samples in real time, stamped on the wall clock of 2026 (1.8e18 ns)
T0 = 1_800_000_000_000_000_000


def realtime_gate(samples=3) -> CommandGate:
    gate = CommandGate(('plate_x', 'plate_y'), window=2)
    for k in range(samples):
        gate.sample_published(T0 + 10 * MS * k)
    return gate


def test_an_answer_to_the_current_or_the_previous_sample_is_accepted():
    gate = realtime_gate()  # samples at T0, T0+10 ms, T0+20 ms: window {T0+10, T0+20}
    assert gate.judge('plate_x', 0.1, T0 + 20 * MS)
    assert gate.judge('plate_y', -0.1, T0 + 10 * MS)
    assert gate.rejected == 0
    assert gate.bounds() == (T0 + 10 * MS, T0 + 20 * MS)


def test_an_answer_two_periods_old_is_stale():
    gate = realtime_gate()
    verdict = gate.judge('plate_x', 0.1, T0)
    assert not verdict and verdict.reason == STALE
    assert gate.counts['rejected_stale'] == 1


def test_the_1970_stamp_of_the_issue_is_rejected_as_stale():
    gate = realtime_gate()
    verdict = gate.judge('plate_x', 0.5, 1)  # 1 ns after the epoch, 0.5 N m
    assert verdict.reason == STALE
    assert '[1800000000.010000000, 1800000000.020000000]' in gate.describe('plate_x', 0.5, 1, verdict)


def test_a_stamp_ahead_of_the_newest_sample_or_between_samples_is_rejected():
    gate = realtime_gate()
    assert gate.judge('plate_x', 0.1, T0 + 21 * MS).reason == FUTURE
    assert gate.judge('plate_x', 0.1, T0 + 15 * MS).reason == UNMATCHED
    assert gate.counts['rejected_future'] == 1 and gate.counts['rejected_unmatched'] == 1


@pytest.mark.parametrize('effort', [math.nan, math.inf, -math.inf])
def test_a_non_finite_effort_is_rejected_even_with_a_good_stamp(effort):
    gate = realtime_gate()
    verdict = gate.judge('plate_y', effort, T0 + 20 * MS)
    assert verdict.reason == NON_FINITE
    assert 'last good command stays' in gate.describe('plate_y', effort, T0 + 20 * MS, verdict)


def test_unknown_joint_and_nothing_published_yet():
    gate = CommandGate(('plate_x', 'plate_y'))
    assert gate.judge('plate_x', 0.0, T0).reason == NO_SAMPLE
    gate.sample_published(T0)
    assert gate.judge('elbow', 0.0, T0).reason == UNKNOWN_JOINT
    assert gate.rejected == 2


def test_lockstep_window_one_is_the_exact_stamp_rule():
    gate = CommandGate(('plate_x', 'plate_y'), window=1)
    gate.sample_published(0)
    gate.sample_published(10 * MS)
    assert gate.judge('plate_x', 0.0, 10 * MS)
    assert gate.judge('plate_x', 0.0, 0).reason == STALE
    gate.sample_published(10 * MS)  # a re-send of the same sample keeps the window
    assert gate.bounds() == (10 * MS, 10 * MS)


def test_a_clock_step_back_restarts_the_window():
    gate = realtime_gate()
    gate.sample_published(T0 - 1000 * MS)  # the system clock stepped back 1 s
    assert gate.bounds() == (T0 - 1000 * MS, T0 - 1000 * MS)
    assert gate.judge('plate_x', 0.1, T0 + 20 * MS).reason == FUTURE
    assert gate.judge('plate_x', 0.1, T0 - 1000 * MS)
    with pytest.raises(ValueError):
        CommandGate(('plate_x',), window=0)
