"""What a plant applies to a joint whose command has gone stale (a stalled controller), without ROS.

While a joint's last accepted command is at most ``timeout`` s old it is held (zero-order hold).
After that the policy applies:

* ``zero``: no torque (the plate falls with the ball);
* ``level``: a PD on the joint's angle and rate that levels the plate, critically damped at
  ``bandwidth`` rad/s about the joint's plate inertia I (Kp = I w^2, Kd = 2 I w: the closed loop
  I theta'' = -Kp theta - Kd theta' has the double pole -w), plus as feed-forward the running mean
  of the joint's accepted commands over ``load_time_constant`` s (on a ball at rest that mean is the
  torque that holds its weight; on a circle the oscillating part averages out).

docs/graph.md, "Stalls" gives the measurements behind the default (hold 0.3 s, then level). The
simulator uses it; a driver can use it as it is (angles and rates from its joint state).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

POLICIES = ('zero', 'level')


class StaleCommandPolicy:
    """Per joint: the last accepted command, its receive time and the running mean of commands."""

    def __init__(
        self,
        joints: Sequence[str],
        timeout: float,
        policy: str = 'level',
        inertias: Sequence[float] = (),
        bandwidth: float = 30.0,
        load_time_constant: float = 1.0,
    ) -> None:
        if policy not in POLICIES:
            raise ValueError(f'stale policy must be one of {POLICIES}, got {policy!r}')
        if policy == 'level' and len(inertias) != len(joints):
            raise ValueError('the level policy needs one plate inertia per joint')
        self.joints = tuple(joints)
        self.timeout = float(timeout)
        self.policy = policy
        self.gains = [(inertia * bandwidth**2, 2.0 * inertia * bandwidth) for inertia in inertias]
        self.load_time_constant = float(load_time_constant)
        self._latest: dict[str, tuple[float, float]] = {}  # joint -> (effort, wall time)
        self._load: dict[str, tuple[float, float]] = {}  # joint -> (running mean, wall time)

    def accepted(self, joint: str, effort: float, wall: float) -> None:
        """Record a command the plant accepted at wall time ``wall`` (s)."""
        mean, last = self._load.get(joint, (effort, wall))
        if self.load_time_constant > 0:
            mean += (effort - mean) * (1.0 - math.exp(-(wall - last) / self.load_time_constant))
        self._load[joint] = (mean, wall)
        self._latest[joint] = (effort, wall)

    def age(self, joint: str, wall: float) -> float:
        """Seconds since the joint's last accepted command (inf before the first)."""
        return wall - self._latest.get(joint, (0.0, -math.inf))[1]

    def load(self, joint: str) -> float:
        return self._load.get(joint, (0.0, 0.0))[0] if self.load_time_constant > 0 else 0.0

    def torque(self, index: int, wall: float, angle: float, rate: float) -> tuple[float, bool]:
        """(torque to apply to joint ``index`` now, whether its command is stale)."""
        joint = self.joints[index]
        if self.age(joint, wall) <= self.timeout:
            return self._latest[joint][0], False
        if self.policy == 'level':
            kp, kd = self.gains[index]
            return self.load(joint) - kp * angle - kd * rate, True
        return 0.0, True
