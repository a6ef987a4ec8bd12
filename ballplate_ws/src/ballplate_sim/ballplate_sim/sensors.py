"""What the simulator reports of the ball: truth plus the profile's noise and delay.

Shared by the headless runner and the simulator node so a lockstep graph run and a headless run
see the same measurements for the same seed. The delay is a whole number of samples (rounded
from seconds at the sampling period): the simulator only measures once per control period.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class BallSensor:
    def __init__(
        self,
        period_s: float,
        position_noise_std: float = 0.0,
        velocity_noise_std: float = 0.0,
        delay_s: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f'sampling period must be > 0, got {period_s!r}')
        for name, value in (
            ('position_noise_std', position_noise_std),
            ('velocity_noise_std', velocity_noise_std),
            ('delay_s', delay_s),
        ):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f'{name} must be finite and >= 0, got {value!r}')
        self.position_noise_std = float(position_noise_std)
        self.velocity_noise_std = float(velocity_noise_std)
        self.delay_samples = int(round(delay_s / period_s))
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._history: deque = deque(maxlen=self.delay_samples + 1)

    @classmethod
    def from_params(cls, params, period_s: float, rng=None) -> BallSensor:
        return cls(
            period_s,
            getattr(params, 'ball_position_noise_std', 0.0),
            getattr(params, 'ball_velocity_noise_std', 0.0),
            getattr(params, 'measurement_delay', 0.0),
            rng,
        )

    def measure(self, t: float, position, velocity) -> tuple[float, np.ndarray, np.ndarray]:
        """Record the true state at ``t``; return (stamp, position, velocity) as measured now."""
        self._history.append((t, np.array(position, float), np.array(velocity, float)))
        t_meas, pos, vel = self._history[0]
        if self.position_noise_std:
            pos = pos + self.rng.normal(0.0, self.position_noise_std, 2)
        if self.velocity_noise_std:
            vel = vel + self.rng.normal(0.0, self.velocity_noise_std, 2)
        return t_meas, pos, vel
