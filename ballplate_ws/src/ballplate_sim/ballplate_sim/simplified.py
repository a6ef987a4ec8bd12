"""The simplified, decoupled model of eqs. 17/18: two ball-on-beam systems (the AFL design model).

It drops from the full model (plant.py) all cross-axis terms, the x''-theta'' coupling
(mass-matrix entry I_b/r + m_b r) and the ball's m_b r^2 share of the plate inertia.

y-axis sign: with R = Rx(theta_x) Ry(theta_y) (eq. 2) a positive theta_x rolls the ball to -y (the
derived potential is V = m_b g (-x cos(theta_x) sin(theta_y) + y sin(theta_x) + r cos(theta_x) cos(theta_y))).
Eq. 18 as printed has the signs of the x-axis equation 17, which holds for the mirrored coordinate
-y (equivalently for the angle -theta_x with torque -tau_x). Implemented here is the version
consistent with the full model:

    (m_b + I_b/r^2) y'' - m_b y theta_x'^2 + m_b g sin(theta_x) = 0                    (18a, corrected)
    (m_b y^2 + I_b + I_px) theta_x'' + 2 m_b y y' theta_x'
        + m_b g y cos(theta_x) - m_b g r sin(theta_x) = tau_x                            (18b, corrected)

and, as printed,

    (m_b + I_b/r^2) x'' - m_b x theta_y'^2 - m_b g sin(theta_y) = 0                    (17a)
    (m_b x^2 + I_b + I_py) theta_y'' + 2 m_b x x' theta_y'
        - m_b g x cos(theta_y) - m_b g r sin(theta_y) = tau_y                            (17b)

The paper's I_p = I_px = I_py; each axis uses its own value here. Only the rigid-body fields of
params are used (no friction, offset or actuator effects).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ballplate_common.dynamics import _vector
from ballplate_common.params import PlantParams

__all__ = ['simplified_accelerations']


def simplified_accelerations(q: Any, qd: Any, tau: Any, params: PlantParams) -> np.ndarray:
    """q'' = (x'', y'', theta_x'', theta_y'') of eqs. 17 and 18 (corrected y sign), np.ndarray of 4."""
    if not isinstance(params, PlantParams):
        raise TypeError(f'params must be a PlantParams, got {type(params).__name__}')
    x, y, tx, ty = _vector(q, 4, 'q')
    dx, dy, dtx, dty = _vector(qd, 4, 'qd')
    tau_x, tau_y = _vector(tau, 2, 'tau')
    m, r, I_b, g = params.m_b, params.r, params.I_b, params.g
    ball = m + I_b / r**2
    ddx = (m * x * dty**2 + m * g * math.sin(ty)) / ball  # 17a
    ddty = (tau_y - 2 * m * x * dx * dty + m * g * x * math.cos(ty) + m * g * r * math.sin(ty)) / (
        m * x**2 + I_b + params.I_py
    )  # 17b
    ddy = (m * y * dtx**2 - m * g * math.sin(tx)) / ball  # 18a, corrected
    ddtx = (tau_x - 2 * m * y * dy * dtx - m * g * y * math.cos(tx) + m * g * r * math.sin(tx)) / (
        m * y**2 + I_b + params.I_px
    )  # 18b, corrected
    return np.array([ddx, ddy, ddtx, ddty])
