"""The coupling of the emulated motors to the simulated plate (no pty, no ROS: a manual clock)."""

import math

import numpy as np
import pytest

from ballplate_bringup.plate_coupling import PlateCoupling
from ballplate_common.params import PlantParams
from ballplate_driver import control_table as ct
from ballplate_driver.emulator import EmulatedBus

TICK = 2 * math.pi / 4096


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def drive(motor, units):
    """What the driver's start-up does, straight into the table: current mode, goal, torque on."""

    def w(name, value):
        reg = ct.REGISTERS[name]
        return motor.write(reg.address, ct.to_unsigned(value, reg.size).to_bytes(reg.size, 'little'))

    if motor.get('torque_enable'):
        assert w('torque_enable', 0) == 0
    assert w('operating_mode', ct.OPERATING_MODE_CURRENT) == 0
    assert w('goal_current', units) == 0
    assert w('torque_enable', 1) == 0


def make(signs=(1, 1), zeros=(2048, 2048), **kwargs):
    clock = Clock()
    bus = EmulatedBus((1, 2), clock=clock)
    coupling = PlateCoupling(bus, PlantParams.paper(), (1, 2), signs, zeros, clock=clock, **kwargs)
    coupling.attach()
    return clock, bus, coupling


def test_goal_current_gives_the_plate_torque_of_eq53_through_the_linkage():
    clock, bus, c = make(signs=(1, -1))
    drive(bus.motor(1), 186)  # 186 x 2.69 mA = 0.50034 A
    drive(bus.motor(2), 186)
    # eq. 53: 1.3 x 0.50034 - 0.32 = 0.33044 N m at the shaft; level plate: x l/d = 2.5
    expected = (1.3 * 186 * 2.69e-3 - 0.32) * 0.140 / 0.056
    assert expected == pytest.approx(0.8261, abs=1e-4)
    tau_x, tau_y = c.plate_torques(np.zeros(4))
    assert tau_x == pytest.approx(expected, rel=1e-12)
    assert tau_y == pytest.approx(-expected, rel=1e-12)  # a motor mounted the other way round
    # tilted: cos(theta_m) cos(theta_cross) with theta_m = theta / 0.4
    tau_x, _ = c.plate_torques(np.array([0, 0, 0.04, 0.08]))
    assert tau_x == pytest.approx(expected * math.cos(0.1) * math.cos(0.08), rel=1e-12)


def test_dead_band_and_torque_off_deliver_nothing():
    clock, bus, c = make()
    drive(bus.motor(1), 80)  # 0.215 A < 0.32/1.3 = 0.246 A: inside eq. 53's dead band
    assert c.plate_torques(np.zeros(4)) == (0.0, 0.0)
    drive(bus.motor(1), 300)
    assert c.plate_torques(np.zeros(4))[0] > 0
    bus.motor(1).write(ct.REGISTERS['torque_enable'].address, bytes([0]))
    assert c.plate_torques(np.zeros(4)) == (0.0, 0.0)
    assert c.register_report()['torque_off'] is True


def test_the_plate_turns_and_the_shafts_report_it_through_the_linkage():
    clock, bus, c = make(signs=(-1, 1), zeros=(1000, 3000))
    drive(bus.motor(1), 186)
    tau = (1.3 * 186 * 2.69e-3 - 0.32) * 2.5  # on plate_x, level plate (see above)
    for _ in range(20):  # 20 ms in 1 ms hooks
        clock.t += 1e-3
        c.step_to(clock.t)
    theta_x = c.sim.q[2]
    # rigid plate from rest under a constant torque: theta = tau t^2 / (2 I_px), I_px = 4.315e-3
    # (the ball at the centre adds m_b r^2 ~ 0.3 %, cos(theta_m) stays above 0.995)
    assert theta_x == pytest.approx(-tau * 0.02**2 / (2 * 4.315e-3), rel=0.01)
    assert c.sim.q[3] == 0.0
    # what the driver reads back: Present Position through its own conversion recovers theta
    ticks = bus.motor(1).get('present_position')
    assert ct.ticks_to_rad(ticks, 1000, -1) * 0.4 == pytest.approx(theta_x, abs=0.4 * TICK)
    assert bus.motor(2).get('present_position') == 3000
    # and velocity: theta_dot = tau t / I, through the same sign and ratio
    vel = ct.velocity_units_to_rad_s(bus.motor(1).get('present_velocity')) * -1 * 0.4
    assert vel == pytest.approx(c.sim.qd[2], abs=0.4 * ct.VELOCITY_UNIT_RAD_S)
    assert vel == pytest.approx(-tau * 0.02 / 4.315e-3, rel=0.02)


def test_elapsed_time_is_integrated_in_whole_steps_and_stalls_are_counted():
    clock, bus, c = make()
    clock.t += 0.0035
    c.step_to(clock.t)
    assert c.steps == 3  # the 0.5 ms rest carries over
    clock.t += 0.0105
    c.step_to(clock.t)
    assert c.steps == 14 and c.stalls == 0
    # a 300 ms stall of the emulating process: 20 ms of it are integrated, the rest dropped
    clock.t += 0.3
    c.step_to(clock.t)
    assert c.steps == 34 and c.stalls == 1
    assert c.sim.t == pytest.approx(0.034)
    assert c.dropped_s == pytest.approx(0.28)
    clock.t += 0.002
    c.step_to(clock.t)
    assert c.steps == 36


def test_a_ball_leaving_the_plate_freezes_the_plant_and_is_reported():
    clock, bus, c = make(q0=[0.1488, 0, 0, 0], qd0=[0.5, 0, 0, 0])
    for _ in range(10):
        clock.t += 1e-3
        c.step_to(clock.t)
    assert not c.on_plate and c.fell_off_at == pytest.approx(0.003, abs=1e-9)
    frozen = c.sim.t
    clock.t += 0.1
    c.step_to(clock.t)
    assert c.sim.t == frozen
    report = c.register_report()
    assert report['ball_on_plate'] is False and report['motors']['1']['torque_enable'] == 0


def test_bad_configuration_is_refused():
    bus = EmulatedBus((1, 2))
    with pytest.raises(ValueError, match='motor_ids'):
        PlateCoupling(bus, PlantParams.paper(), (1, 3))
    with pytest.raises(ValueError, match='mounting_signs'):
        PlateCoupling(bus, PlantParams.paper(), (1, 2), (1, 0))
    with pytest.raises(ValueError, match='zero_offsets'):
        PlateCoupling(bus, PlantParams.paper(), (1, 2), (1, 1), (0, 5000))


def test_the_ball_is_held_until_the_motors_have_had_torque_on_for_the_release_delay():
    clock, bus, c = make(q0=[0.05, 0, 0, 0.02], release_delay=1.0)  # tilted: it would roll at once
    for _ in range(50):
        clock.t += 0.01
        c.step_to(clock.t)
    assert c.held and c.sim.t == 0.0
    drive(bus.motor(1), 0)
    drive(bus.motor(2), 0)
    c.step_to(clock.t)  # the hook sees torque on from here
    clock.t += 0.5
    c.step_to(clock.t)
    assert c.held  # torque on for 0.5 s of the 1 s
    clock.t += 0.5
    c.step_to(clock.t)
    assert not c.held and c.sim.t == 0.0  # released now: the plant starts from here, not from the start
    clock.t += 0.01
    c.step_to(clock.t)
    assert c.sim.t == pytest.approx(0.01) and c.sim.q[0] != 0.05
    # the driver shuts down: both torque off -> the plant stops where the run ended
    for dxl_id in (1, 2):
        bus.motor(dxl_id).write(ct.REGISTERS['torque_enable'].address, bytes([0]))
    clock.t += 0.5
    c.step_to(clock.t)
    assert c.sim.t == pytest.approx(0.01) and c.torque_off_at == pytest.approx(0.01)
