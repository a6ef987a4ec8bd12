"""Kalman filter for the ball in the plate frame: constant acceleration, white jerk, per axis.

State X = [x, vx, ax, y, vy, ay]; the two axes share no dynamics but the measurement noise of
(x, y) may be correlated (it comes through the camera geometry), so one 6-state filter is used.
For a step dt the discretised white-jerk model (jerk spectral density q, m^2/s^5) is

    F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]
    Q = q [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]

(Bar-Shalom, Estimation with Applications to Tracking and Navigation, 6.2.3). dt varies per
frame; a missed frame is a longer prediction. A measurement whose squared Mahalanobis distance
nu' S^-1 nu exceeds ``gate_chi2`` (chi-square, 2 dof) is rejected and counted.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: chi-square 2-dof quantile 0.9999: -2 ln(1e-4)
DEFAULT_GATE_CHI2 = -2.0 * math.log(1e-4)


@dataclass(frozen=True)
class FilterConfig:
    jerk_psd: float = 300.0             # q, m^2/s^5 (a 6 rad/s, 0.06 m circle has jerk 13 m/s^3)
    initial_velocity_std: float = 0.5   # m/s, at (re)initialisation
    initial_acceleration_std: float = 5.0  # m/s^2
    gate_chi2: float = DEFAULT_GATE_CHI2
    max_dt: float = 0.5                 # s, longer predictions are refused (reinitialise instead)

    def __post_init__(self) -> None:
        for name in ('jerk_psd', 'initial_velocity_std', 'initial_acceleration_std', 'gate_chi2', 'max_dt'):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'filter parameter {name!r} must be finite and > 0, got {value!r}')


def _axis_matrices(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q = q * np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6],
                      [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                      [dt ** 3 / 6, dt ** 2 / 2, dt]])
    return F, Q


class BallKalmanFilter:
    """Constant-acceleration Kalman filter on the ball's plate-frame position (see module doc)."""

    H = np.array([[1.0, 0, 0, 0, 0, 0], [0, 0, 0, 1.0, 0, 0]])

    def __init__(self, config: FilterConfig | None = None) -> None:
        self.config = config if config is not None else FilterConfig()
        self.x = np.zeros(6)
        self.P = np.eye(6)
        self.t: float | None = None
        self.rejected_in_a_row = 0

    @property
    def initialised(self) -> bool:
        return self.t is not None

    def reset(self) -> None:
        self.t = None
        self.rejected_in_a_row = 0

    def initialise(self, t: float, z: np.ndarray, R: np.ndarray) -> None:
        z = _check_measurement(z, R)
        c = self.config
        self.x = np.array([z[0], 0.0, 0.0, z[1], 0.0, 0.0])
        self.P = np.diag([R[0, 0], c.initial_velocity_std ** 2, c.initial_acceleration_std ** 2,
                          R[1, 1], c.initial_velocity_std ** 2, c.initial_acceleration_std ** 2])
        self.P[0, 3] = self.P[3, 0] = R[0, 1]
        self.t = float(t)
        self.rejected_in_a_row = 0

    def predicted(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """State and covariance predicted to time t (the filter is not changed)."""
        if self.t is None:
            raise RuntimeError('filter not initialised')
        dt = float(t) - self.t
        if not math.isfinite(dt) or dt < 0:
            raise ValueError(f'time went backwards or is not finite (dt = {dt!r})')
        if dt > self.config.max_dt:
            raise ValueError(f'prediction over {dt:.3f} s exceeds max_dt = {self.config.max_dt} s')
        if dt == 0.0:
            return self.x.copy(), self.P.copy()
        F3, Q3 = _axis_matrices(dt, self.config.jerk_psd)
        F = np.zeros((6, 6))
        Q = np.zeros((6, 6))
        F[:3, :3] = F[3:, 3:] = F3
        Q[:3, :3] = Q[3:, 3:] = Q3
        return F @ self.x, F @ self.P @ F.T + Q

    def predict(self, t: float) -> None:
        self.x, self.P = self.predicted(t)
        self.t = float(t)

    def mahalanobis2(self, z: np.ndarray, R: np.ndarray) -> float:
        nu = z - self.H @ self.x
        S = self.H @ self.P @ self.H.T + R
        return float(nu @ np.linalg.solve(S, nu))

    def update(self, t: float, z: np.ndarray, R: np.ndarray) -> bool:
        """Predict to t and fuse z (plate-frame [x, y], m) with covariance R. False if gated out."""
        z = _check_measurement(z, R)
        self.predict(t)
        nu = z - self.H @ self.x
        S = self.H @ self.P @ self.H.T + R
        d2 = float(nu @ np.linalg.solve(S, nu))
        if d2 > self.config.gate_chi2:
            self.rejected_in_a_row += 1
            return False
        K = np.linalg.solve(S, self.H @ self.P).T
        I_KH = np.eye(6) - K @ self.H
        self.x = self.x + K @ nu
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T   # Joseph form: stays symmetric PSD
        self.rejected_in_a_row = 0
        return True

    # plate-frame views ------------------------------------------------------------
    @property
    def position(self) -> np.ndarray:
        return self.x[[0, 3]]

    @property
    def velocity(self) -> np.ndarray:
        return self.x[[1, 4]]

    @property
    def position_covariance(self) -> np.ndarray:
        return self.P[np.ix_([0, 3], [0, 3])]

    @property
    def velocity_covariance(self) -> np.ndarray:
        return self.P[np.ix_([1, 4], [1, 4])]


def _check_measurement(z: np.ndarray, R: np.ndarray) -> np.ndarray:
    z = np.asarray(z, dtype=float).reshape(-1)
    R = np.asarray(R, dtype=float)
    if z.shape != (2,) or R.shape != (2, 2):
        raise ValueError(f'measurement must be [x, y] with a 2x2 covariance, got {z.shape}, {R.shape}')
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(R))):
        raise ValueError('measurement and its covariance must be finite')
    return z
