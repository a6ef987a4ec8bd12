"""The full ball-on-plate plant, eq. 16: M(q) q'' + C(q, q') q' + G(q) = Q + F_friction.

Public API (other packages rely on it)::

    from ballplate_common.dynamics import PlantParams, accelerations, energy, mass_matrix
    qdd = accelerations(q, qd, tau, params)   # q = (x, y, theta_x, theta_y) m, rad; tau = (tau_x, tau_y) N m

M and C q' + G come from ``_dynamics_generated.py`` (written by ``python -m ballplate_sim.derive``).
The 4x4 solve is a hand-unrolled Cholesky (M is symmetric positive definite). Kernels are compiled
with numba (``cache=True``) unless numba is missing or ``BALLPLATE_NO_NUMBA=1``; then the same
scalar code runs as plain Python and ``accelerations`` solves with numpy.

Non-ideal effects of ``params`` that act inside the dynamics (all zero in ``PlantParams.paper()``):

- levelling offset: q holds the plate angles as *read*; the physics sees theta + level_offset.
- rolling resistance of the ball: generalised force -mu N v/sqrt(|v|^2 + v_s^2) on (x, y),
  N = m_b g cos(theta_x) cos(theta_y) (static normal force), v = (x', y').
- plate joint friction: -b theta' - tau_c theta'/sqrt(theta'^2 + w_s^2) on each plate axis.

The actuator chain (lag, saturation, motor current, angle stops) belongs to the integrator.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from ballplate_common import _dynamics_generated as _gen
from ballplate_common.params import PlantParams

__all__ = [
    'PlantParams',
    'accelerations',
    'energy',
    'mass_matrix',
    'model_accelerations',
    'NUMBA_ENABLED',
    'param_vector',
]

# ----------------------------------------------------------------------------- numba or not
NUMBA_ENABLED = False
_numba: Any = None  # the numba module when enabled
if os.environ.get('BALLPLATE_NO_NUMBA', '') not in ('1', 'true', 'yes'):
    try:
        import numba as _numba

        NUMBA_ENABLED = True
    except ImportError:  # pragma: no cover - numba is in the venv
        pass


def jit(func):
    """numba.njit(cache=True) when numba is enabled, else the plain Python function."""
    if NUMBA_ENABLED:
        return _numba.njit(cache=True)(func)
    return func


# Layout of the parameter vector the kernels take (PlantParams -> float64 array).
P_M_B, P_R, P_I_B, P_I_PX, P_I_PY, P_I_PZ, P_G = range(7)
P_ROLL, P_ROLL_SPEED, P_JOINT_VISC, P_JOINT_COUL, P_JOINT_SPEED, P_OFF_X, P_OFF_Y = range(7, 14)
N_PARAMS = 14

_mass_and_bias = jit(_gen.mass_and_bias)
_mass_entries = jit(_gen.mass_matrix_entries)
_total_energy = jit(_gen.total_energy)


def param_vector(params: PlantParams) -> np.ndarray:
    """The float64 parameter vector of the kernels (layout P_*)."""
    if not isinstance(params, PlantParams):
        raise TypeError(f'params must be a PlantParams, got {type(params).__name__}')
    return np.array(
        [
            params.m_b,
            params.r,
            params.I_b,
            params.I_px,
            params.I_py,
            params.I_pz,
            params.g,
            params.rolling_resistance,
            params.rolling_resistance_speed,
            params.joint_viscous_friction,
            params.joint_coulomb_friction,
            params.joint_friction_speed,
            params.level_offset_x,
            params.level_offset_y,
        ],
        dtype=np.float64,
    )


# ----------------------------------------------------------------------------- kernels
@jit
def _generalised_forces(tx_true, ty_true, dx, dy, dtx, dty, tau_x, tau_y, P):
    """Q of eq. 1 plus the dissipative forces: (Q_x, Q_y, Q_theta_x, Q_theta_y)."""
    f0 = 0.0
    f1 = 0.0
    mu = P[P_ROLL]
    if mu > 0.0:
        normal = P[P_M_B] * P[P_G] * math.cos(tx_true) * math.cos(ty_true)
        vs = P[P_ROLL_SPEED]
        scale = -mu * normal / math.sqrt(dx * dx + dy * dy + vs * vs)
        f0 = scale * dx
        f1 = scale * dy
    b = P[P_JOINT_VISC]
    tc = P[P_JOINT_COUL]
    ws = P[P_JOINT_SPEED]
    f2 = tau_x - b * dtx - tc * dtx / math.sqrt(dtx * dtx + ws * ws)
    f3 = tau_y - b * dty - tc * dty / math.sqrt(dty * dty + ws * ws)
    return f0, f1, f2, f3


@jit
def _solve_spd4(m00, m01, m02, m03, m11, m12, m13, m22, m23, m33, b0, b1, b2, b3):
    """Solve M a = b for symmetric positive definite 4x4 M (upper triangle given): Cholesky M = L L^T."""
    l00 = math.sqrt(m00)
    l10 = m01 / l00
    l20 = m02 / l00
    l30 = m03 / l00
    l11 = math.sqrt(m11 - l10 * l10)
    l21 = (m12 - l20 * l10) / l11
    l31 = (m13 - l30 * l10) / l11
    l22 = math.sqrt(m22 - l20 * l20 - l21 * l21)
    l32 = (m23 - l30 * l20 - l31 * l21) / l22
    l33 = math.sqrt(m33 - l30 * l30 - l31 * l31 - l32 * l32)
    # forward: L z = b
    z0 = b0 / l00
    z1 = (b1 - l10 * z0) / l11
    z2 = (b2 - l20 * z0 - l21 * z1) / l22
    z3 = (b3 - l30 * z0 - l31 * z1 - l32 * z2) / l33
    # backward: L^T a = z
    a3 = z3 / l33
    a2 = (z2 - l32 * a3) / l22
    a1 = (z1 - l21 * a2 - l31 * a3) / l11
    a0 = (z0 - l10 * a1 - l20 * a2 - l30 * a3) / l00
    return a0, a1, a2, a3


@jit
def accel_kernel(x, y, tx, ty, dx, dy, dtx, dty, tau_x, tau_y, P):
    """q'' as a 4-tuple of floats (scalar core of ``accelerations``)."""
    txt = tx + P[P_OFF_X]
    tyt = ty + P[P_OFF_Y]
    (m00, m01, m02, m03, m11, m12, m13, m22, m23, m33, h0, h1, h2, h3) = _mass_and_bias(
        x, y, txt, tyt, dx, dy, dtx, dty, P[0], P[1], P[2], P[3], P[4], P[5], P[6]
    )
    f0, f1, f2, f3 = _generalised_forces(txt, tyt, dx, dy, dtx, dty, tau_x, tau_y, P)
    return _solve_spd4(m00, m01, m02, m03, m11, m12, m13, m22, m23, m33, f0 - h0, f1 - h1, f2 - h2, f3 - h3)


@jit
def _batched_accelerations(q, qd, tau, P):
    n = q.shape[0]
    out = np.empty((n, 4))
    for i in range(n):
        a0, a1, a2, a3 = accel_kernel(
            q[i, 0], q[i, 1], q[i, 2], q[i, 3], qd[i, 0], qd[i, 1], qd[i, 2], qd[i, 3], tau[i, 0], tau[i, 1], P
        )
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = a0, a1, a2, a3
    return out


def model_accelerations(params: PlantParams):
    """Eq. 16 with `params` (friction and levelling offset included; the actuator chain is not)
    as a function of N states at once, (q (N, 4), qd (N, 4), tau (N, 2)) -> q'' (N, 4): the model
    the bound and adaptive controllers invert (ballplate_control.inverse_dynamics.Accelerations)."""
    P = param_vector(params)

    def batched(q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        c = np.ascontiguousarray
        return _batched_accelerations(c(q, dtype=float), c(qd, dtype=float), c(tau, dtype=float), P)

    return batched


def accelerations_numpy(q, qd, tau, P) -> np.ndarray:
    """Reference path without the Cholesky kernel: numpy.linalg.solve on M (uncompiled code)."""
    txt, tyt = q[2] + P[P_OFF_X], q[3] + P[P_OFF_Y]
    out = _gen.mass_and_bias(q[0], q[1], txt, tyt, *qd, *P[:7])
    M = _full_matrix(out[:10])
    forces = _generalised_forces.py_func if NUMBA_ENABLED else _generalised_forces
    f = np.array(forces(txt, tyt, qd[0], qd[1], qd[2], qd[3], tau[0], tau[1], P))
    return np.linalg.solve(M, f - np.array(out[10:]))


def _full_matrix(entries) -> np.ndarray:
    M = np.empty((4, 4))
    for value, (i, j) in zip(entries, _gen.MASS_INDEX, strict=True):
        M[i, j] = M[j, i] = value
    return M


# ----------------------------------------------------------------------------- public API
def accelerations(q: Any, qd: Any, tau: Any, params: PlantParams) -> np.ndarray:
    """q'' (np.ndarray of 4) of the full model eq. 16 at state (q, qd) under plate torques tau.

    q = (x, y, theta_x, theta_y) in m and rad (plate angles as read, see level_offset_*), qd its
    rates, tau = (tau_x, tau_y) in N m. Includes the rolling resistance and joint friction of
    ``params`` (zero in ``PlantParams.paper()``).
    """
    q = _vector(q, 4, 'q')
    qd = _vector(qd, 4, 'qd')
    tau = _vector(tau, 2, 'tau')
    P = _cached_vector(params)
    if NUMBA_ENABLED:
        return np.array(accel_kernel(q[0], q[1], q[2], q[3], qd[0], qd[1], qd[2], qd[3], tau[0], tau[1], P))
    return accelerations_numpy(q, qd, tau, P)


def mass_matrix(q: Any, params: PlantParams) -> np.ndarray:
    """M(q) of eq. 16 (4x4, symmetric), at the true plate angles q + level offset."""
    q = _vector(q, 4, 'q')
    P = _cached_vector(params)
    return _full_matrix(
        _mass_entries(q[0], q[1], q[2] + P[P_OFF_X], q[3] + P[P_OFF_Y], P[0], P[1], P[2], P[3], P[4], P[5], P[6])
    )


def energy(q: Any, qd: Any, params: PlantParams) -> float:
    """T + V (eqs. 9-14), J, at the true plate angles q + level offset."""
    q = _vector(q, 4, 'q')
    qd = _vector(qd, 4, 'qd')
    P = _cached_vector(params)
    return float(
        _total_energy(
            q[0],
            q[1],
            q[2] + P[P_OFF_X],
            q[3] + P[P_OFF_Y],
            qd[0],
            qd[1],
            qd[2],
            qd[3],
            P[0],
            P[1],
            P[2],
            P[3],
            P[4],
            P[5],
            P[6],
        )
    )


# ----------------------------------------------------------------------------- validation
def _vector(value: Any, n: int, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f'{name} must be {n} numbers, got {value!r}') from exc
    if arr.shape != (n,):
        raise ValueError(f'{name} must have shape ({n},), got shape {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be finite, got {arr.tolist()}')
    return arr


_VECTOR_CACHE: dict[PlantParams, np.ndarray] = {}


def _cached_vector(params: PlantParams) -> np.ndarray:
    P = _VECTOR_CACHE.get(params) if isinstance(params, PlantParams) else None
    if P is None:
        P = param_vector(params)
        if len(_VECTOR_CACHE) > 64:
            _VECTOR_CACHE.clear()
        _VECTOR_CACHE[params] = P
    return P
