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
    jerk_psd: float = 300.0  # q, m^2/s^5 (a 6 rad/s, 0.06 m circle has jerk 13 m/s^3)
    initial_velocity_std: float = 0.5  # m/s, at (re)initialisation
    initial_acceleration_std: float = 5.0  # m/s^2
    gate_chi2: float = DEFAULT_GATE_CHI2
    max_dt: float = 0.5  # s, longer predictions are refused (reinitialise instead)

    def __post_init__(self) -> None:
        for name in ('jerk_psd', 'initial_velocity_std', 'initial_acceleration_std', 'gate_chi2', 'max_dt'):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'filter parameter {name!r} must be finite and > 0, got {value!r}')


def _axis_matrices(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q = q * np.array(
        [[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2], [dt**3 / 6, dt**2 / 2, dt]]
    )
    return F, Q


def _transition(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """The 6-state F and Q for a step dt: the per-axis matrices on the block diagonal."""
    F3, Q3 = _axis_matrices(dt, q)
    F = np.zeros((6, 6))
    Q = np.zeros((6, 6))
    F[:3, :3] = F[3:, 3:] = F3
    Q[:3, :3] = Q[3:, 3:] = Q3
    return F, Q


_EYE6 = np.eye(6)
#: Distinct step lengths whose F and Q are kept (frames on a fixed grid repeat a handful of them).
_TRANSITION_CACHE_SIZE = 32


class BallKalmanFilter:
    """Constant-acceleration Kalman filter on the ball's plate-frame position (see module doc).

    Per frame it does a few 6x6 products and scalar 2x2 algebra: at ~1 us per small numpy call
    the call count, not the arithmetic, is the cost, so F and Q are cached per step length, a
    prediction is cached for its time (the tracker predicts for its search window, then updates
    at the same time), and the 2x2 innovation covariance is inverted in closed form.
    """

    def __init__(self, config: FilterConfig | None = None) -> None:
        self.config = config if config is not None else FilterConfig()
        self.x = np.zeros(6)
        self.P = np.eye(6)
        self.t: float | None = None
        self.rejected_in_a_row = 0
        self._transitions: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._prediction: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, x, P)

    @property
    def initialised(self) -> bool:
        return self.t is not None

    def reset(self) -> None:
        self.t = None
        self.rejected_in_a_row = 0
        self._prediction = None

    def initialise(self, t: float, z: np.ndarray, R: np.ndarray) -> None:
        z = _check_measurement(z, R)
        c = self.config
        self.x = np.array([z[0], 0.0, 0.0, z[1], 0.0, 0.0])
        self.P = np.diag(
            [
                R[0, 0],
                c.initial_velocity_std**2,
                c.initial_acceleration_std**2,
                R[1, 1],
                c.initial_velocity_std**2,
                c.initial_acceleration_std**2,
            ]
        )
        self.P[0, 3] = self.P[3, 0] = R[0, 1]
        self.t = float(t)
        self.rejected_in_a_row = 0
        self._prediction = None

    def predicted(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """State and covariance predicted to time t (the filter is not changed; do not modify
        the arrays returned)."""
        if self.t is None:
            raise RuntimeError('filter not initialised')
        t = float(t)
        cached = self._prediction
        if cached is not None and cached[0] == t:
            return cached[1], cached[2]
        dt = t - self.t
        if not math.isfinite(dt) or dt < 0:
            raise ValueError(f'time went backwards or is not finite (dt = {dt!r})')
        if dt > self.config.max_dt:
            raise ValueError(f'prediction over {dt:.3f} s exceeds max_dt = {self.config.max_dt} s')
        if dt == 0.0:
            x, P = self.x.copy(), self.P.copy()
        else:
            F, Q = self._transition(dt)
            x, P = F @ self.x, F @ self.P @ F.T + Q
        self._prediction = (t, x, P)
        return x, P

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        found = self._transitions.get(dt)
        if found is None:
            if len(self._transitions) >= _TRANSITION_CACHE_SIZE:
                self._transitions.clear()
            found = self._transitions[dt] = _transition(dt, self.config.jerk_psd)
        return found

    def predict(self, t: float) -> None:
        x, P = self.predicted(t)
        self.x, self.P = x.copy(), P.copy()
        self.t = float(t)
        self._prediction = None

    def update(self, t: float, z: np.ndarray, R: np.ndarray) -> bool:
        """Predict to t and fuse z (plate-frame [x, y], m) with covariance R. False if gated out
        (the filter is then predicted to t and the rejection counted)."""
        z = _check_measurement(z, R)
        self.predict(t)
        nu, S_inv, d2 = _innovation(self.x, self.P, z, R)
        if d2 > self.config.gate_chi2:
            self.rejected_in_a_row += 1
            return False
        PHt = self.P[:, 0::3]  # P H' (H picks x and y)
        K = PHt @ S_inv
        I_KH = _EYE6.copy()
        I_KH[:, 0::3] -= K
        self.x = self.x + K @ nu
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T  # Joseph form: stays symmetric PSD
        self.rejected_in_a_row = 0
        return True

    # plate-frame views ------------------------------------------------------------
    @property
    def position(self) -> np.ndarray:
        return self.x[0::3].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.x[1::3].copy()

    @property
    def position_covariance(self) -> np.ndarray:
        return self.P[0::3, 0::3].copy()

    @property
    def velocity_covariance(self) -> np.ndarray:
        return self.P[1::3, 1::3].copy()


def _innovation(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray):
    """nu = z - H x, S^-1 with S = H P H' + R (closed form), and nu' S^-1 nu."""
    nu = np.array([z[0] - x[0], z[1] - x[3]])
    a, b, c, d = P[0, 0] + R[0, 0], P[0, 3] + R[0, 1], P[3, 0] + R[1, 0], P[3, 3] + R[1, 1]
    det = a * d - b * c
    if not det > 0.0:
        raise ValueError(f'innovation covariance is not positive definite (det {det!r})')
    S_inv = np.array([[d / det, -b / det], [-c / det, a / det]])
    d2 = (d * nu[0] * nu[0] - (b + c) * nu[0] * nu[1] + a * nu[1] * nu[1]) / det
    return nu, S_inv, float(d2)


def _check_measurement(z: np.ndarray, R: np.ndarray) -> np.ndarray:
    z = np.asarray(z, dtype=float).reshape(-1)
    R = np.asarray(R, dtype=float)
    if z.shape != (2,) or R.shape != (2, 2):
        raise ValueError(f'measurement must be [x, y] with a 2x2 covariance, got {z.shape}, {R.shape}')
    if not all(map(math.isfinite, (z[0], z[1], R[0, 0], R[0, 1], R[1, 0], R[1, 1]))):
        raise ValueError('measurement and its covariance must be finite')
    return z
