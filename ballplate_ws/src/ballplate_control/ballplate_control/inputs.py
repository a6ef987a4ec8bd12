"""Which ball state and reference a controller uses for a joint sample (pure, no rclpy).

Two policies (docs/graph.md, "Time"):

* latest (real time, hardware): the newest ball state and reference; an input older than its
  timeout relative to the sample makes the sample *stale* (the node commands zero torque).
* synchronised (lockstep simulation): for the sample stamped t_k, wait until a ball state newer
  than the one used for the previous sample and a reference stamped >= t_k have arrived, then use
  the newest of each stamped <= t_k. Message arrival order across topics is not deterministic,
  stamps are, so this makes a lockstep graph run reproduce the headless runner exactly.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

READY, WAIT, STALE = 'ready', 'wait', 'stale'


@dataclass(frozen=True)
class BallSample:
    stamp_ns: int
    position: float
    velocity: float


@dataclass(frozen=True)
class Selection:
    status: str  #: READY, WAIT or STALE
    ball: BallSample | None = None
    reference: tuple[float, ...] | None = None
    reason: str = ''


class InputBuffer:
    def __init__(self, synchronised: bool, ball_timeout_s: float, reference_timeout_s: float, depth: int = 64) -> None:
        self.synchronised = synchronised
        self.ball_timeout_ns = int(ball_timeout_s * 1e9)
        self.reference_timeout_ns = int(reference_timeout_s * 1e9)
        self._balls: deque = deque(maxlen=depth)
        self._refs: deque = deque(maxlen=depth)
        self._last_ball_used: int | None = None

    # ---- inputs (validated at the boundary: the node logs the ValueError)
    def add_ball(self, stamp_ns: int, position: float, velocity: float) -> None:
        if not (math.isfinite(position) and math.isfinite(velocity)):
            raise ValueError(f'ball state not finite: position={position}, velocity={velocity}')
        self._balls.append(BallSample(int(stamp_ns), float(position), float(velocity)))

    def add_reference(self, stamp_ns: int, values: Sequence[float]) -> None:
        if len(values) != 5:
            raise ValueError(f"reference needs 5 values (x_d..x_d''''), got {len(values)}")
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f'reference not finite: {list(values)}')
        self._refs.append((int(stamp_ns), tuple(float(v) for v in values)))

    def reset(self) -> None:
        self._balls.clear()
        self._refs.clear()
        self._last_ball_used = None

    # ---- selection
    @staticmethod
    def _newest_at_or_before(items, stamp_ns, key):
        best = None
        for item in items:
            if key(item) <= stamp_ns and (best is None or key(item) >= key(best)):
                best = item
        return best

    def select(self, sample_ns: int) -> Selection:
        if self.synchronised:
            return self._select_synchronised(sample_ns)
        return self._select_latest(sample_ns)

    def _select_latest(self, sample_ns: int) -> Selection:
        if not self._balls:
            return Selection(STALE, reason='no ball state received yet')
        if not self._refs:
            return Selection(STALE, reason='no reference received yet')
        # newest reference not ahead of the sample (the reference node publishes one period ahead)
        ref_ns, ref = self._newest_at_or_before(self._refs, sample_ns, key=lambda r: r[0]) or self._refs[0]
        ball = self._balls[-1]
        if sample_ns - ball.stamp_ns > self.ball_timeout_ns:
            return Selection(STALE, reason=f'ball state {(sample_ns - ball.stamp_ns) * 1e-9:.3f} s old')
        if sample_ns - ref_ns > self.reference_timeout_ns:
            return Selection(STALE, reason=f'reference {(sample_ns - ref_ns) * 1e-9:.3f} s old')
        return Selection(READY, ball, ref)

    def _select_synchronised(self, sample_ns: int) -> Selection:
        if not any(stamp >= sample_ns for stamp, _ in self._refs):
            return Selection(WAIT, reason='waiting for the reference of this sample')
        ball = self._newest_at_or_before(self._balls, sample_ns, key=lambda b: b.stamp_ns)
        if ball is None or (self._last_ball_used is not None and ball.stamp_ns <= self._last_ball_used):
            return Selection(WAIT, reason='waiting for a new ball state')
        ref_entry = self._newest_at_or_before(self._refs, sample_ns, key=lambda r: r[0])
        if ref_entry is None:
            return Selection(STALE, reason='no reference at or before this sample')
        ref = ref_entry[1]
        if sample_ns - ball.stamp_ns > self.ball_timeout_ns:
            return Selection(STALE, reason=f'ball state {(sample_ns - ball.stamp_ns) * 1e-9:.3f} s old')
        self._last_ball_used = ball.stamp_ns
        return Selection(READY, ball, ref)
