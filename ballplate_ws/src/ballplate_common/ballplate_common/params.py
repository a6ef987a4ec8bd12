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
0.3 m acrylic plate. The exponents are swapped (see ``docs/parameters.md``); the printed values
stay available as ``PlantParams.printed()``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import yaml

#: Named parameter sets shipped with the package (``ballplate_common/config/plant_<name>.yaml``).
NAMED_SETS = ('paper', 'printed', 'hardware')


@dataclass(frozen=True)
class PlantParams:
    """Physical constants (SI units) and non-ideal effects of the ball-on-plate plant.

    The rigid-body fields are Table 2 of the paper. Every non-ideal field defaults to "off" so
    that ``PlantParams()`` equals ``PlantParams.paper()``.
    """

    # --- Table 2 (corrected reading: exponents of I_b and I_p swapped back) ---
    m_b: float = 0.067        #: ball mass, kg
    r: float = 0.013          #: ball radius, m
    I_b: float = 4.077e-6     #: ball moment of inertia, kg m^2 (printed: 4.077e-3)
    I_px: float = 4.315e-3    #: plate inertia about its x axis, kg m^2 (printed: 4.315e-6)
    I_py: float = 4.315e-3    #: plate inertia about its y axis, kg m^2 (printed: 4.315e-6)
    I_pz: float = 8.630e-3    #: plate inertia about its z axis, kg m^2 (printed: 8.630e-6)
    g: float = 9.81           #: gravitational acceleration, m/s^2

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool):
                continue
            if not isinstance(value, (int, float)):
                raise TypeError(f'plant parameter {f.name!r} must be a number, got {value!r}')
            if math.isnan(value):
                raise ValueError(f'plant parameter {f.name!r} is NaN')
        for name in ('m_b', 'r', 'I_b', 'I_px', 'I_py', 'I_pz', 'g'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'plant parameter {name!r} must be finite and > 0, got {value!r}')

    # ---------------------------------------------------------------- named sets
    @classmethod
    def paper(cls) -> 'PlantParams':
        """The ideal rigid-body model of Sect. 2, corrected Table 2, every non-ideal effect off."""
        return cls.named('paper')

    @classmethod
    def printed(cls) -> 'PlantParams':
        """Table 2 exactly as printed (physically implausible inertias; kept for comparison)."""
        return cls.named('printed')

    @classmethod
    def named(cls, name: str) -> 'PlantParams':
        """A parameter set shipped with the package: one of ``NAMED_SETS``."""
        if name not in NAMED_SETS:
            raise ValueError(f'unknown plant parameter set {name!r}; known: {", ".join(NAMED_SETS)}')
        return cls.from_yaml(named_set_path(name))

    # ---------------------------------------------------------------- YAML / dict
    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> 'PlantParams':
        """Build from a mapping of field names; unknown names are an error, missing ones default."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f'unknown plant parameter(s): {", ".join(unknown)}; '
                             f'known: {", ".join(sorted(known))}')
        return cls(**{k: (float(v) if isinstance(v, int) and not isinstance(v, bool) else v)
                      for k, v in values.items()})

    @classmethod
    def from_yaml(cls, path: str | Path) -> 'PlantParams':
        """Read a ROS 2 parameters file (``<node>: ros__parameters: plant: {...}``) or a bare mapping."""
        with open(path, encoding='utf-8') as stream:
            doc = yaml.safe_load(stream)
        return cls.from_mapping(extract_plant_mapping(doc, str(path)))

    def to_mapping(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> 'PlantParams':
        return dataclasses.replace(self, **changes)

    # ---------------------------------------------------------------- derived
    @property
    def A_x(self) -> float:
        """1/(m_b + I_b/r^2) of the Appendix (5/7 g is A_x m_b g for a solid sphere)."""
        return 1.0 / (self.m_b + self.I_b / self.r ** 2)


def named_set_path(name: str) -> Path:
    return Path(str(resources.files('ballplate_common') / 'config' / f'plant_{name}.yaml'))


def extract_plant_mapping(doc: Any, where: str = '<yaml>') -> Mapping[str, Any]:
    """The ``plant`` mapping of a ROS 2 parameters document (first node entry that has one)."""
    if not isinstance(doc, Mapping):
        raise ValueError(f'{where}: expected a YAML mapping')
    for entry in doc.values():
        if isinstance(entry, Mapping) and isinstance(entry.get('ros__parameters'), Mapping):
            params = entry['ros__parameters']
            if isinstance(params.get('plant'), Mapping):
                return params['plant']
    if isinstance(doc.get('plant'), Mapping):
        return doc['plant']
    raise ValueError(f'{where}: no "plant" parameters found (expected <node>: ros__parameters: plant: ...)')
