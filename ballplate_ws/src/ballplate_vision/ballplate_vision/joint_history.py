"""Plate angles at a frame's stamp, from the joint states received so far (pure, no rclpy).

Eq. 2 needs the plate angles at the instant the frame was exposed. Joint states and frames
arrive on different topics and a vision node that has fallen behind its frames (a camera open-
loop run on a busy machine lagged 0.55 s) processes a frame long after newer joint states came
in. So the history is kept by time span, not by count (a count of 64 is 0.64 s at 100 Hz), and
each lookup says how old the joint state it used is: one older than the longest extrapolation
means the plate angles are not known (in a lagging node reading best effort, 20 joint states were
lost on the wire and its estimates erred up to 8 mm on a plate turning at 1.8 rad/s).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

#: Seconds of joint states kept (frames are dropped after 1 s of lag: the image queue is 120 deep).
DEFAULT_SPAN_S = 2.0
#: Longest carry of a joint state to a frame's stamp by its velocity, s (older: held).
DEFAULT_MAX_EXTRAPOLATION_S = 0.05


@dataclass(frozen=True)
class AnglesAt:
    angles: tuple[float, float]  # (theta_x, theta_y), rad
    age_s: float  # frame stamp - the joint state's (< 0: the frame is older than all kept)

    @property
    def covered(self) -> bool:
        return self.age_s >= 0.0


class AngleHistory:
    """Joint states (stamp, angles, rates) in stamp order over the last ``span_s`` seconds."""

    def __init__(
        self, span_s: float = DEFAULT_SPAN_S, max_extrapolation_s: float = DEFAULT_MAX_EXTRAPOLATION_S
    ) -> None:
        if not (span_s > 0 and max_extrapolation_s >= 0):
            raise ValueError('need span_s > 0 and max_extrapolation_s >= 0')
        self.span_s = float(span_s)
        self.max_extrapolation_s = float(max_extrapolation_s)
        self._stamps: list[float] = []
        self._states: list[tuple[tuple[float, float], tuple[float, float]]] = []

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def newest_stamp(self) -> float:
        return self._stamps[-1] if self._stamps else -math.inf

    def add(self, stamp: float, angles: tuple[float, float], rates: tuple[float, float] = (0.0, 0.0)) -> None:
        """Keep a joint state (non-finite rates count as zero). A stamp more than the span
        before the newest (the clock was reset: a new simulation) clears the history."""
        if not (math.isfinite(stamp) and all(math.isfinite(a) for a in angles)):
            raise ValueError(f'joint state must be finite, got stamp {stamp!r}, angles {angles!r}')
        if not all(math.isfinite(r) for r in rates):
            rates = (0.0, 0.0)
        if self._stamps and stamp < self._stamps[-1] - self.span_s:
            self._stamps.clear()
            self._states.clear()
        k = bisect.bisect_right(self._stamps, stamp)  # in order, re-sent states included
        self._stamps.insert(k, stamp)
        self._states.insert(k, ((angles[0], angles[1]), (rates[0], rates[1])))
        drop = bisect.bisect_left(self._stamps, self._stamps[-1] - self.span_s)
        if drop:
            del self._stamps[:drop]
            del self._states[:drop]

    def at(self, stamp: float, extrapolate: bool = True) -> AnglesAt | None:
        """Angles at ``stamp`` from the newest joint state stamped at or before it, carried
        forward by its rates (at most ``max_extrapolation_s``), with its age; None before any
        joint state. A frame older than the history gets the oldest state as it is (age < 0)."""
        if not self._stamps:
            return None
        k = bisect.bisect_right(self._stamps, stamp) - 1
        if k < 0:
            return AnglesAt(self._states[0][0], stamp - self._stamps[0])
        angles, rates = self._states[k]
        age = stamp - self._stamps[k]
        if not extrapolate:
            return AnglesAt(angles, age)
        lead = min(age, self.max_extrapolation_s)
        return AnglesAt((angles[0] + rates[0] * lead, angles[1] + rates[1] * lead), age)


class FrameAngleSync:
    """Frames wait (in order) for the joint state of their time before they are tracked.

    Frames and joint states come on two topics, and nothing orders one against the other: a node
    working through a backlog of frames (camera open loop on a busy machine) had the frames of
    the next 0.2 s before their joint states, whose delivery the reliability protocol had held
    back, and took angles 50-200 ms old for 418 of 961 frames. So a frame is released to the
    tracker when its angles are current (a joint state at most ``max_extrapolation_s`` before it),
    when a joint state newer than the frame shows that no closer one is coming, or after
    ``max_wait_s`` of wall time (then with what there is: the caller counts it). Before any joint
    state a frame is released at once (the node assumes a level plate and says so). Frames are
    released in arrival order, so the tracker sees time move forward only.
    """

    def __init__(self, history: AngleHistory, max_wait_s: float = 0.1, max_pending: int = 120) -> None:
        if not (max_wait_s >= 0 and max_pending >= 1):
            raise ValueError('need max_wait_s >= 0 and max_pending >= 1')
        self.history = history
        self.max_wait_s = float(max_wait_s)
        self.max_pending = int(max_pending)
        self._pending: list[tuple[object, float, float]] = []  # (item, stamp, arrival)
        self.waited = 0  # frames that had to wait

    @property
    def pending(self) -> int:
        return len(self._pending)

    def submit(self, item, stamp: float, now: float) -> list:
        """Queue a frame (arrival ``now``, wall seconds); the items of the frames ready to be
        tracked, oldest first."""
        self._pending.append((item, float(stamp), float(now)))
        ready = self._release(now)
        if self._pending and self._pending[-1][0] is item:
            self.waited += 1
        return ready

    def add_joint(self, stamp: float, angles: tuple[float, float], rates: tuple[float, float], now: float) -> list:
        self.history.add(stamp, angles, rates)
        return self._release(now)

    def expire(self, now: float) -> list:
        return self._release(now)

    def _release(self, now: float) -> list:
        out = []
        while self._pending:
            item, stamp, arrival = self._pending[0]
            found = self.history.at(stamp)
            ready = (
                found is None
                or 0.0 <= found.age_s <= self.history.max_extrapolation_s
                or self.history.newest_stamp > stamp
                or now - arrival >= self.max_wait_s
                or len(self._pending) > self.max_pending
            )
            if not ready:
                break
            out.append(item)
            self._pending.pop(0)
        return out
