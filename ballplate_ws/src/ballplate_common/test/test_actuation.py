"""Actuation chain against hand computations from Sect. 4.1 and eq. 53."""

import math

import pytest

from ballplate_common.actuation import CURRENT_UNIT_A, Actuation

ACT = Actuation()


def test_linkage_ratio_is_d_over_l():
    assert ACT.plate_angle(1.0) == pytest.approx(0.056 / 0.140)
    assert ACT.motor_angle(ACT.plate_angle(0.3)) == pytest.approx(0.3)


def test_torque_through_linkage_hand_case():
    # tau = (l/d) tau_m cos(theta_m) cos(theta_x) = 2.5 * 0.4 * cos(0.2) * cos(0.1)
    expected = 2.5 * 0.4 * math.cos(0.2) * math.cos(0.1)
    assert ACT.plate_torque(0.4, 0.2, 0.1) == pytest.approx(expected)
    assert ACT.motor_torque(expected, 0.2, 0.1) == pytest.approx(0.4)


def test_linkage_conserves_power():
    # tau * dtheta == tau_m * dtheta_m at zero cross angle and small motor angle
    tau_m, dtheta_m = 0.7, 1e-3
    tau = ACT.plate_torque(tau_m, 0.0, 0.0)
    assert tau * ACT.plate_angle(dtheta_m) == pytest.approx(tau_m * dtheta_m)


def test_eq53_inverse_per_sign():
    assert ACT.current_for_torque(0.0) == 0.0
    assert ACT.current_for_torque(0.98) == pytest.approx((0.98 + 0.32) / 1.3)  # 1.0 A
    assert ACT.current_for_torque(-0.98) == pytest.approx(-1.0)
    for tau in (-1.5, -0.01, 0.01, 2.0):
        assert ACT.torque_for_current(ACT.current_for_torque(tau)) == pytest.approx(tau)


def test_eq53_dead_band():
    assert ACT.torque_for_current(0.32 / 1.3 * 0.99) == 0.0
    assert ACT.torque_for_current(-0.1) == 0.0


def test_register_units_round_and_clamp():
    assert ACT.current_to_units(1.0) == round(1.0 / 2.69e-3) == 372
    assert ACT.current_to_units(100.0) == 1193
    assert ACT.current_to_units(-100.0) == -1193
    assert Actuation.units_to_current(372) == pytest.approx(372 * CURRENT_UNIT_A)


def test_bad_parameters_rejected():
    with pytest.raises(ValueError):
        Actuation(link_d=-1.0)
    with pytest.raises(ValueError):
        Actuation(torque_offset=float('nan'))
