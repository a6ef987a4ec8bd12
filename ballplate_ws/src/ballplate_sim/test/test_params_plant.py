"""PlantParams: named sets, the hardware profile's fields, validation."""

import dataclasses
import math

import pytest
import yaml

from ballplate_common import dynamics as plant
from ballplate_common.actuation import CURRENT_UNIT_A
from ballplate_common.params import NAMED_SETS, PlantParams, named_set_path

RIGID = ('m_b', 'r', 'I_b', 'I_px', 'I_py', 'I_pz', 'g')
SENSOR = ('ball_position_noise_std', 'ball_velocity_noise_std', 'measurement_delay')


def test_plant_reexports_the_common_params_class():
    assert plant.PlantParams is PlantParams


def test_paper_is_the_default_ideal_model_with_corrected_table2():
    paper = PlantParams.paper()
    assert paper == PlantParams()
    assert paper.ideal
    assert paper.I_b == 4.077e-6 and paper.I_px == 4.315e-3 and paper.I_pz == 8.630e-3
    # corrected reading: I_b is close to a solid sphere's 2/5 m r^2
    assert paper.I_b == pytest.approx(0.4 * paper.m_b * paper.r**2, rel=0.15)


def test_printed_set_keeps_the_printed_exponents():
    printed = PlantParams.printed()
    assert printed.I_b == 4.077e-3 and printed.I_px == 4.315e-6
    assert printed.A_x == pytest.approx(1 / (0.067 + 4.077e-3 / 0.013**2))


def test_every_named_set_loads_and_hardware_differs_only_in_effects():
    assert set(NAMED_SETS) == {'paper', 'printed', 'hardware'}
    hardware = PlantParams.named('hardware')
    paper = PlantParams.paper()
    for name in RIGID:
        assert getattr(hardware, name) == getattr(paper, name)
    assert not hardware.ideal
    assert all(getattr(hardware, name) > 0 for name in SENSOR)


def test_hardware_yaml_lists_every_field_in_ros_params_format():
    doc = yaml.safe_load(named_set_path('hardware').read_text(encoding='utf-8'))
    values = doc['/**']['ros__parameters']['plant']
    assert set(values) == {f.name for f in dataclasses.fields(PlantParams)}


def test_ideal_flag_turns_off_with_each_effect():
    paper = PlantParams.paper()
    for change in (
        dict(rolling_resistance=1e-3),
        dict(joint_viscous_friction=1e-3),
        dict(joint_coulomb_friction=1e-3),
        dict(level_offset_x=1e-3),
        dict(level_offset_y=-1e-3),
        dict(actuator_time_constant=1e-3),
        dict(torque_limit=1.0),
        dict(motor_chain=True),
        dict(angle_limit=0.3),
    ):
        assert not paper.replace(**change).ideal, change
    assert paper.replace(measurement_delay=0.01).ideal  # sensor fields are not plant effects


def test_actuation_uses_the_current_limit_field():
    assert PlantParams.paper().actuation().current_limit == pytest.approx(1193 * CURRENT_UNIT_A)
    assert PlantParams.paper().replace(current_limit=1.0).actuation().current_limit == 1.0


@pytest.mark.parametrize(
    'change, error',
    [
        (dict(m_b=-0.067), ValueError),
        (dict(I_b=0.0), ValueError),
        (dict(g=math.nan), ValueError),
        (dict(rolling_resistance=-0.001), ValueError),
        (dict(joint_coulomb_friction=math.inf), ValueError),
        (dict(actuator_time_constant=-0.001), ValueError),
        (dict(torque_limit=0.0), ValueError),
        (dict(angle_limit=-1.0), ValueError),
        (dict(rolling_resistance_speed=0.0), ValueError),
        (dict(level_offset_x=0.5), ValueError),
        (dict(measurement_delay=-0.01), ValueError),
        (dict(motor_chain=1.0), TypeError),
        (dict(m_b=True), TypeError),
        (dict(r='0.013'), TypeError),
    ],
)
def test_bad_values_are_rejected(change, error):
    with pytest.raises(error):
        PlantParams.paper().replace(**change)


def test_unknown_names_are_rejected():
    with pytest.raises(ValueError, match='unknown plant parameter'):
        PlantParams.from_mapping({'rolling_friction': 0.1})
    with pytest.raises(ValueError, match='unknown plant parameter set'):
        PlantParams.named('lab')


def test_yaml_round_trip(tmp_path):
    hardware = PlantParams.named('hardware')
    path = tmp_path / 'plant.yaml'
    path.write_text(yaml.safe_dump({'sim': {'ros__parameters': {'plant': hardware.to_mapping()}}}), encoding='utf-8')
    assert PlantParams.from_yaml(path) == hardware
