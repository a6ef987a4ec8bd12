"""The replay's start gate measures time from its start, and only once there is one (pure)."""

import pytest

from ballplate_record.replay_plan import StartGate


def test_elapsed_counts_from_the_start_and_not_before_it():
    gate = StartGate(settle_s=0.25, timeout_s=60.0, t0=100.0)
    assert gate.update(100.25, ready=True) == StartGate.WAIT
    with pytest.raises(RuntimeError, match='not started'):
        gate.elapsed(100.25)
    assert gate.update(100.5, ready=True) == StartGate.START  # ready for 0.25 s since 100.25
    assert gate.elapsed(102.75) == 2.25  # exact in binary: 102.75 - 100.5
