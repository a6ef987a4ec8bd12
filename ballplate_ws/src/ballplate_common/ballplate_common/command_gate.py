"""Which effort commands a plant (the simulator; the driver can adopt the same rule) may apply.

A command on ``plate/effort_command`` must answer a sample the plant published: controllers copy
the stamp of the joint state they answer into their command (ballplate_control.controller_node).
So a command is accepted only when

* its effort is finite (a NaN or inf is rejected; the last good command stays in force), and
* its stamp is the stamp of one of the last ``window`` samples this plant published: in real time
  ``window = 2`` (the current period or the one before; an answer later than that is stale, and
  a stamp from 1970 or from the future answers nothing), in lockstep ``window = 1`` (exactly the
  step being waited for).

Issue 11 item 3: a rogue publisher with a 1 ns stamp and 0.5 N m diverged the plant in 0.36 s,
NaN at 200 Hz in 0.72 s, because any stamp was accepted and NaN was stored as zero torque.
Pure Python, no rclpy: the simulator node and its tests use it alone.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

#: Rejection reasons (also the suffixes of the counters ``rejected_<reason>``).
NON_FINITE = 'non_finite'
UNKNOWN_JOINT = 'unknown_joint'
STALE = 'stale'  # older than the oldest sample in the window
FUTURE = 'future'  # newer than the newest sample published
UNMATCHED = 'unmatched'  # inside the window but no sample has that stamp
NO_SAMPLE = 'no_sample'  # nothing published yet
REASONS = (NON_FINITE, UNKNOWN_JOINT, STALE, FUTURE, UNMATCHED, NO_SAMPLE)


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str = ''  # one of REASONS when rejected

    def __bool__(self) -> bool:
        return self.accepted


ACCEPT = Verdict(True)


def _seconds(ns: int) -> str:
    """A stamp in seconds, exactly (a float loses the nanoseconds of a 2026 stamp)."""
    sign = '-' if ns < 0 else ''
    return f'{sign}{abs(ns) // 1_000_000_000}.{abs(ns) % 1_000_000_000:09d}'


class CommandGate:
    """Remembers the stamps of the last ``window`` samples and judges commands against them."""

    def __init__(self, joints: Iterable[str], window: int = 2) -> None:
        if window < 1:
            raise ValueError(f'window must be >= 1, got {window}')
        self.joints = frozenset(joints)
        self.window = int(window)
        self._stamps: deque[int] = deque(maxlen=self.window)
        self.counts = {f'rejected_{reason}': 0 for reason in REASONS}

    def sample_published(self, stamp_ns: int) -> None:
        """Record a sample stamp (a re-send of the newest one changes nothing). A stamp older than
        the newest (the system clock stepped back) restarts the window: answers to the samples
        before the step are then stale, and the plant never stops over a clock step."""
        stamp_ns = int(stamp_ns)
        if self._stamps and self._stamps[-1] == stamp_ns:
            return
        if self._stamps and stamp_ns < self._stamps[-1]:
            self._stamps.clear()
        self._stamps.append(stamp_ns)

    def bounds(self) -> tuple[int, int] | None:
        """(oldest, newest) sample stamp a command may carry, or None before the first sample."""
        return (self._stamps[0], self._stamps[-1]) if self._stamps else None

    def judge(self, joint: str, effort: float, stamp_ns: int) -> Verdict:
        """Accept or reject one joint's command (counted when rejected)."""
        verdict = self._judge(joint, effort, int(stamp_ns))
        if not verdict.accepted:
            self.counts[f'rejected_{verdict.reason}'] += 1
        return verdict

    def _judge(self, joint: str, effort: float, stamp_ns: int) -> Verdict:
        if joint not in self.joints:
            return Verdict(False, UNKNOWN_JOINT)
        if not math.isfinite(effort):
            return Verdict(False, NON_FINITE)
        if not self._stamps:
            return Verdict(False, NO_SAMPLE)
        if stamp_ns in self._stamps:
            return ACCEPT
        if stamp_ns < self._stamps[0]:
            return Verdict(False, STALE)
        if stamp_ns > self._stamps[-1]:
            return Verdict(False, FUTURE)
        return Verdict(False, UNMATCHED)

    def describe(self, joint: str, effort: float, stamp_ns: int, verdict: Verdict) -> str:
        """One line for the log: what was rejected, why, and the window it had to fall in."""
        what = f'command {joint}={effort!r} stamped {_seconds(stamp_ns)} s'
        if verdict.reason == NON_FINITE:
            return f'rejected {what}: effort not finite (the last good command stays)'
        if verdict.reason == UNKNOWN_JOINT:
            return f'rejected {what}: unknown joint (known: {", ".join(sorted(self.joints))})'
        if verdict.reason == NO_SAMPLE:
            return f'rejected {what}: no sample published yet'
        bounds = self.bounds()
        if bounds is None:  # a stamp verdict (stale/future/unmatched) needs a sample to compare with
            raise ValueError(f'verdict {verdict.reason!r} for {what} but no sample published yet')
        lo, hi = bounds
        return (
            f'rejected {what}: {verdict.reason.replace("_", " ")}, not the stamp of one of the last '
            f'{self.window} samples [{_seconds(lo)}, {_seconds(hi)}] s'
        )

    @property
    def rejected(self) -> int:
        return sum(self.counts.values())
