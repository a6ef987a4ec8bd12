"""Plant parameters: Table 2 of the paper (corrected reading) and the non-ideal effects.

One YAML format serves the simulator, the headless runner and the controllers' design model, so a
controller can be handed a deliberately wrong model. A file is a ROS 2 parameters file::

    /**:
      ros__parameters:
        plant:
          m_b: 0.067
          ...

``PlantParams.from_yaml`` reads it (or a bare mapping of the same names); a node declares the
same names under the ``plant.`` prefix.

Why the default is not Table 2 as printed: I_b = 4.077e-3 kg m^2 for a 67 g, 13 mm steel ball is
900x a solid sphere's 2/5 m r^2 = 4.5e-6, and I_px = 4.315e-6 is 1000x too small for a ~0.5 kg,
0.3 m acrylic plate. The exponents are swapped (see ``docs/plant.md``); the printed values
stay available as ``PlantParams.printed()``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from ballplate_common.actuation import CURRENT_UNIT_A, Actuation

#: Named parameter sets shipped with the package (``ballplate_common/config/plant_<name>.yaml``).
NAMED_SETS = ('paper', 'printed', 'hardware')


@dataclass(frozen=True)
class PlantParams:
    """Physical constants (SI units) and non-ideal effects of the ball-on-plate plant.

    The rigid-body fields are Table 2 of the paper. Every non-ideal field defaults to "off" so
    that ``PlantParams()`` equals ``PlantParams.paper()``.
    """

    # --- Table 2 (corrected reading: exponents of I_b and I_p swapped back) ---
    m_b: float = 0.067  #: ball mass, kg
    r: float = 0.013  #: ball radius, m
    I_b: float = 4.077e-6  #: ball moment of inertia, kg m^2 (printed: 4.077e-3)
    I_px: float = 4.315e-3  #: plate inertia about its x axis, kg m^2 (printed: 4.315e-6)
    I_py: float = 4.315e-3  #: plate inertia about its y axis, kg m^2 (printed: 4.315e-6)
    I_pz: float = 8.630e-3  #: plate inertia about its z axis, kg m^2 (printed: 8.630e-6)
    g: float = 9.81  #: gravitational acceleration, m/s^2

    # --- non-ideal effects ("hardware" profile; all off here and in plant_paper.yaml) ---
    # Why each value in plant_hardware.yaml: docs/plant.md.
    rolling_resistance: float = 0.0  #: ball rolling-resistance coefficient (force / normal force), -
    rolling_resistance_speed: float = 2e-4  #: ball speed at which the smoothed Coulomb law saturates, m/s
    joint_viscous_friction: float = 0.0  #: plate joint viscous friction, N m s/rad (both axes)
    joint_coulomb_friction: float = 0.0  #: plate joint Coulomb friction, N m (both axes)
    joint_friction_speed: float = 2e-3  #: plate rate at which the smoothed Coulomb law saturates, rad/s
    level_offset_x: float = 0.0  #: true theta_x minus its reading at the level plate, rad
    level_offset_y: float = 0.0  #: true theta_y minus its reading, rad
    actuator_time_constant: float = 0.0  #: first-order lag of the delivered plate torque, s (0 = none)
    #: delivered / commanded plate torque of the actuators (1: eq. 53 and the linkage exact; a motor
    #: whose torque constant differs from eq. 53's 1.3 N m/A by a factor k delivers k x the command)
    torque_scale: float = 1.0
    torque_limit: float = math.inf  #: saturation of the commanded plate torque, N m
    motor_chain: bool = False  #: plate torque -> linkage -> eq. 53 current (2.69 mA units, clamped) -> torque
    current_limit: float = 1193 * CURRENT_UNIT_A  #: motor current limit used by the chain, A
    angle_limit: float = math.inf  #: hard stop of |theta_x|, |theta_y| (readings), rad
    # --- sensor model (stored for the simulator node; the integrator does not use them) ---
    ball_position_noise_std: float = 0.0  #: ball position measurement noise, m (1 sigma, per axis)
    ball_velocity_noise_std: float = 0.0  #: ball velocity measurement noise, m/s (1 sigma, per axis)
    measurement_delay: float = 0.0  #: ball measurement latency, s

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == 'motor_chain':  # the one switch; checked below
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f'plant parameter {f.name!r} must be a number, got {value!r}')
            if math.isnan(value):
                raise ValueError(f'plant parameter {f.name!r} is NaN')
        for name in ('m_b', 'r', 'I_b', 'I_px', 'I_py', 'I_pz', 'g'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'plant parameter {name!r} must be finite and > 0, got {value!r}')
        for name in (
            'rolling_resistance',
            'joint_viscous_friction',
            'joint_coulomb_friction',
            'actuator_time_constant',
            'ball_position_noise_std',
            'ball_velocity_noise_std',
            'measurement_delay',
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'plant parameter {name!r} must be finite and >= 0, got {value!r}')
        for name in ('rolling_resistance_speed', 'joint_friction_speed', 'current_limit', 'torque_scale'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'plant parameter {name!r} must be finite and > 0, got {value!r}')
        for name in ('torque_limit', 'angle_limit'):  # inf means "no limit"
            if not getattr(self, name) > 0.0:
                raise ValueError(f'plant parameter {name!r} must be > 0 (inf: off), got {getattr(self, name)!r}')
        for name in ('level_offset_x', 'level_offset_y'):
            if not abs(getattr(self, name)) < 0.2:
                raise ValueError(
                    f'plant parameter {name!r} must be a small angle (|.| < 0.2 rad), got {getattr(self, name)!r}'
                )
        if not isinstance(self.motor_chain, bool):
            raise TypeError(f'plant parameter motor_chain must be true/false, got {self.motor_chain!r}')

    # ---------------------------------------------------------------- named sets
    @classmethod
    def paper(cls) -> PlantParams:
        """The ideal rigid-body model of Sect. 2, corrected Table 2, every non-ideal effect off."""
        return cls.named('paper')

    @classmethod
    def printed(cls) -> PlantParams:
        """Table 2 exactly as printed (physically implausible inertias; kept for comparison)."""
        return cls.named('printed')

    @classmethod
    def named(cls, name: str) -> PlantParams:
        """A parameter set shipped with the package: one of ``NAMED_SETS``."""
        if name not in NAMED_SETS:
            raise ValueError(f'unknown plant parameter set {name!r}; known: {", ".join(NAMED_SETS)}')
        return cls.from_yaml(named_set_path(name))

    # ---------------------------------------------------------------- YAML / dict
    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> PlantParams:
        """Build from a mapping of field names; unknown names are an error, missing ones default."""
        check_fields(cls, values, 'plant')
        # values as read from YAML; __post_init__ checks each one's type and range
        clean: dict[str, Any] = {
            k: (float(v) if isinstance(v, int) and not isinstance(v, bool) else v) for k, v in values.items()
        }
        return cls(**clean)

    @classmethod
    def from_yaml(cls, path: str | Path) -> PlantParams:
        """Read a ROS 2 parameters file (``<node>: ros__parameters: plant: {...}``) or a bare mapping."""
        return cls.from_mapping(read_section(path, 'plant'))

    def to_mapping(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> PlantParams:
        return dataclasses.replace(self, **changes)

    # ---------------------------------------------------------------- derived
    def actuation(self) -> Actuation:
        """The linkage/eq. 53 chain the "motor_chain" effect runs through (its current limit from here)."""
        return Actuation(current_limit=self.current_limit)

    @property
    def ideal(self) -> bool:
        """True when every non-ideal plant effect is off (sensor fields are not plant effects)."""
        return (
            self.rolling_resistance == 0.0
            and self.joint_viscous_friction == 0.0
            and self.joint_coulomb_friction == 0.0
            and self.level_offset_x == 0.0
            and self.level_offset_y == 0.0
            and self.actuator_time_constant == 0.0
            and self.torque_scale == 1.0
            and math.isinf(self.torque_limit)
            and not self.motor_chain
            and math.isinf(self.angle_limit)
        )

    @property
    def A_x(self) -> float:
        """1/(m_b + I_b/r^2) of the Appendix (5/7 g is A_x m_b g for a solid sphere)."""
        return 1.0 / (self.m_b + self.I_b / self.r**2)


def named_set_path(name: str) -> Path:
    return Path(str(resources.files('ballplate_common') / 'config' / f'plant_{name}.yaml'))


def extract_section(doc: Any, key: str, where: str = '<yaml>', fallback_to_doc: bool = False) -> Mapping[str, Any]:
    """The ``key`` mapping of a ROS 2 parameters document: the first ``<node>: ros__parameters:
    key: {...}`` entry, else a top-level ``key: {...}``, else (``fallback_to_doc``) the document.

    The one reader of the project's YAML files (plant, controller, camera sections), so that one
    file can carry all three and still be passed to nodes with --params-file.
    """
    if not isinstance(doc, Mapping):
        raise ValueError(f'{where}: expected a YAML mapping')
    for entry in doc.values():
        if isinstance(entry, Mapping) and isinstance(entry.get('ros__parameters'), Mapping):
            params = entry['ros__parameters']
            if isinstance(params.get(key), Mapping):
                return params[key]
    if isinstance(doc.get(key), Mapping):
        return doc[key]
    if fallback_to_doc:
        return doc
    raise ValueError(f'{where}: no "{key}" parameters found (expected <node>: ros__parameters: {key}: ...)')


def read_section(path: str | Path, key: str) -> Mapping[str, Any]:
    """The ``key`` section (:func:`extract_section`) of the YAML parameters file at `path`."""
    with open(path, encoding='utf-8') as stream:
        return extract_section(yaml.safe_load(stream), key, str(path))


def check_fields(cls, values: Mapping[str, Any], what: str) -> None:
    """ValueError naming every key of `values` that is not a field of the dataclass `cls` (a
    misspelt name in a YAML file must not fall back to its default unnoticed)."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f'unknown {what} parameter(s): {", ".join(unknown)}; known: {", ".join(sorted(known))}')
