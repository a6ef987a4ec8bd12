"""Approximate input-output feedback linearization of one ball-on-beam axis (Sect. 3.1, Appendix).

The law is written for the x axis of the simplified model, eq. 17, with X = [x, x', theta, theta']
(theta = theta_y) and torque tau = tau_y:

    (m_b + I_b/r^2) x'' - m_b x theta'^2 - m_b g sin(theta) = 0                      (17a)
    (m_b x^2 + I_b + I_p) theta'' + 2 m_b x x' theta' - m_b g x cos(theta)
                                  - m_b g r sin(theta) = tau                           (17b)

The y axis reuses it through a sign mapping done by the caller (``axis_controller``): position y,
angle -theta_x, rate -theta_x', torque tau_x = -tau_law.

Readings chosen (see docs/controller.md):

* zeta_1..zeta_4 are eqs. 21-24; zeta_4 drops 2 m_b x theta' theta''/(m_b + I_b/r^2) as the paper
  does (that is what makes the approximation).
* alpha(X) is the Appendix expression with the missing x' restored in the last factor:
  (-2 m_b x x' theta' + m_b g x cos(theta) + m_b g r sin(theta)).
* eq. 27 is read as v = x_d'''' + K4 e''' + K3 e'' + K2 e' + K1 e with e = x_d - zeta_1,
  e' = x_d' - zeta_2, e'' = x_d'' - zeta_3, e''' = x_d''' - zeta_4, so the error obeys
  s^4 + K4 s^3 + K3 s^2 + K2 s + K1 = 0 whose roots are the chosen poles.
* tau = (v - alpha)/beta (eq. 26 solved for tau), with |beta| held at or above a minimum.

Scalar ``math`` code on purpose: one evaluation is a few dozen flops and runs every 10 ms.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def gains_from_poles(poles: Sequence[complex]) -> tuple[float, float, float, float]:
    """[K1, K2, K3, K4] such that s^4 + K4 s^3 + K3 s^2 + K2 s + K1 has the given roots.

    ``numpy.poly`` gives the monic characteristic polynomial [1, c3, c2, c1, c0]; K4 = c3, ...,
    K1 = c0. All poles at -7 give (s + 7)^4 = s^4 + 28 s^3 + 294 s^2 + 1372 s + 2401 (Sect. 5).
    Complex poles must come in conjugate pairs so that the gains are real; every pole must lie in
    the open left half-plane.
    """
    roots = np.asarray(list(poles), dtype=complex)
    if roots.shape != (4,):
        raise ValueError(f'the AFL needs exactly 4 poles (a 4th-order error system), got {roots.size}')
    if not np.all(np.isfinite(roots)):
        raise ValueError(f'AFL poles must be finite, got {roots.tolist()}')
    if np.any(roots.real >= 0.0):
        raise ValueError(f'AFL poles must have negative real parts (stable error dynamics), got {roots.tolist()}')
    coeffs = np.poly(roots)
    if np.max(np.abs(coeffs.imag)) > 1e-9 * max(1.0, float(np.max(np.abs(coeffs.real)))):
        raise ValueError(f'complex AFL poles must come in conjugate pairs, got {roots.tolist()}')
    c = coeffs.real
    return float(c[4]), float(c[3]), float(c[2]), float(c[1])


def closed_loop_matrix(gains: Sequence[float]) -> np.ndarray:
    """The error system of eqs. 25 + 27: d/dt [e, e', e'', e'''] = A_cl [e, e', e'', e''']."""
    k1, k2, k3, k4 = gains
    return np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0], [-k1, -k2, -k3, -k4]])


@dataclass(frozen=True)
class AflOutput:
    tau: float  #: law torque (v - alpha)/beta, unsaturated, law coordinates
    zeta: tuple  #: (zeta_1, zeta_2, zeta_3, zeta_4), eqs. 21-24
    v: float  #: the linear input of eq. 27
    alpha: float
    beta: float  #: beta as used (after the guard)
    beta_guarded: bool  #: True when |beta| was raised to the minimum


class AflLaw:
    """The AFL torque law of one axis for a given design model (m_b, r, I_b, I_p, g).

    ``I_p`` is the plate inertia about the joint this axis drives: I_py for the x axis law, I_px
    for the y axis law (``for_axis``). The design model may differ from the plant on purpose.
    """

    def __init__(
        self,
        m_b: float,
        r: float,
        I_b: float,
        I_p: float,
        g: float,
        poles: Sequence[complex] = (-7.0, -7.0, -7.0, -7.0),
        beta_min_fraction: float = 0.1,
    ) -> None:
        for name, value in (('m_b', m_b), ('r', r), ('I_b', I_b), ('I_p', I_p), ('g', g)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'AFL design parameter {name} must be finite and > 0, got {value!r}')
        if not (math.isfinite(beta_min_fraction) and 0.0 < beta_min_fraction < 1.0):
            raise ValueError(f'beta_min_fraction must be in (0, 1), got {beta_min_fraction!r}')
        self.m_b, self.r, self.I_b, self.I_p, self.g = float(m_b), float(r), float(I_b), float(I_p), float(g)
        self.poles = tuple(complex(p) for p in poles)
        self.gains = gains_from_poles(self.poles)
        self.A = 1.0 / (self.m_b + self.I_b / self.r**2)  # A_x of the Appendix
        #: beta at rest at the plate centre, A m_b g/(I_b + I_p): the scale of the guard.
        self.beta_rest = self.A * self.m_b * self.g / (self.I_b + self.I_p)
        self.beta_min = beta_min_fraction * self.beta_rest

    @classmethod
    def for_axis(
        cls, design, axis: str, poles: Sequence[complex] = (-7.0, -7.0, -7.0, -7.0), beta_min_fraction: float = 0.1
    ) -> AflLaw:
        """Law for the 'x' axis (I_p = I_py, joint theta_y) or the 'y' axis (I_p = I_px, joint theta_x)."""
        if axis == 'x':
            I_p = design.I_py
        elif axis == 'y':
            I_p = design.I_px
        else:
            raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
        return cls(design.m_b, design.r, design.I_b, I_p, design.g, poles, beta_min_fraction)

    # ------------------------------------------------------------------ pieces
    def zeta(self, x: float, xdot: float, th: float, thdot: float) -> tuple:
        """eqs. 21-24 (zeta_4 without the 2 m_b x theta' theta''/(m_b + I_b/r^2) term)."""
        m, g, A = self.m_b, self.g, self.A
        w2 = thdot * thdot
        return (x, xdot, A * (m * x * w2 + m * g * math.sin(th)), A * (m * xdot * w2 + m * g * thdot * math.cos(th)))

    def alpha_beta_raw(self, x: float, xdot: float, th: float, thdot: float) -> tuple:
        """(alpha, beta) of the Appendix, beta unguarded; d zeta_4/dt = alpha + beta tau on eq. 17."""
        m, g, A, r = self.m_b, self.g, self.A, self.r
        s, c = math.sin(th), math.cos(th)
        w2 = thdot * thdot
        B = 1.0 / (m * x * x + self.I_b + self.I_p)
        coupling = 2.0 * m * xdot * thdot + m * g * c
        beta = A * B * coupling
        alpha = (
            A * A * m * w2 * (m * x * w2 + m * g * s)
            - A * m * g * w2 * s
            + beta * (-2.0 * m * x * xdot * thdot + m * g * x * c + m * g * r * s)
        )
        return alpha, beta

    # ------------------------------------------------------------------ law
    def compute(self, x: float, xdot: float, th: float, thdot: float, ref: Sequence[float]) -> AflOutput:
        """tau = (v - alpha)/beta with v of eq. 27; ref = (x_d, x_d', x_d'', x_d''', x_d'''')."""
        z1, z2, z3, z4 = z = self.zeta(x, xdot, th, thdot)
        k1, k2, k3, k4 = self.gains
        v = ref[4] + k4 * (ref[3] - z4) + k3 * (ref[2] - z3) + k2 * (ref[1] - z2) + k1 * (ref[0] - z1)
        alpha, beta = self.alpha_beta_raw(x, xdot, th, thdot)
        guarded = False
        if abs(beta) < self.beta_min:
            # keep beta's sign (at rest it is positive; exactly 0 counts as positive)
            beta = -self.beta_min if beta < 0.0 else self.beta_min
            guarded = True
        return AflOutput((v - alpha) / beta, z, v, alpha, beta, guarded)
