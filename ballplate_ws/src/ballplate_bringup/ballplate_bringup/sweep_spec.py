"""A study's spec, checked, and the runs it names (one row each), without Dask or ROS.

A spec is YAML (docs/sweeps.md has the reference and the examples)::

    name: example                     # optional; the summary's title
    scenarios:                        # required; each entry's lists are grid axes
      - {name: circle, radius: [0.04, 0.06], omega: 6.0}
      - {name: stabilize}
    controllers: [afl, aflnn]         # required
    profiles: [ideal]                 # default [ideal]
    seeds: [0, 1]                     # default [0]; or {count: N} for 0..N-1
    control_period: [0.01]            # s, default [0.01]
    duration: 10.0                    # s, optional: every scenario's length (its steady window scales)
    set: {nn.eta: [0.1, 0.3]}         # controller parameters (AxisConfig keys); each applies only
                                      # to the controllers whose law has the key's section
    set_x: {pretrain.gains: [[0, 1, 0.5]]}   # one axis's controller parameters, over set's
    set_y: {nn.eta: [0.0]}                   # (grid axes like set's; columns set_x.<key>, set_y.<key>)
    plant_set: {measurement_delay: [0.0, 0.01]}   # absolute plant values, grid axes
    plant:                            # Monte-Carlo draws: multiplicative factors
      draws: 4
      seed: 7
      factors:
        m_b: {normal: [1.0, 0.1]}               # mean, standard deviation
        I_px: {uniform: [0.8, 1.2]}             # low, high
        r: {normal: [1.0, 0.1], bounds: [0.8, 1.2]}   # resampled until within bounds
    metrics: [rms_tracking_m, rms_radial_m]       # reported in the summary (default below)

The grid is the product of every axis: scenario cases (each scenario with the product of its own
parameter lists) x profiles x control periods x plant_set values x controllers x the controller's
``set``, ``set_x``, ``set_y`` values x seeds x plant draws. A row is a pure description of one run: every value it
needs (the drawn factors too), so a run's result depends on its row alone, never on which worker
ran it or in what order. A plant draw's factors are drawn here, once, from ``plant.seed``: draw d
is the same plant for every scenario, controller and seed (paired comparisons).

Anything wrong (an unknown key, scenario, controller, profile, parameter; an empty list; a
negative spread; a path off the plate) raises SpecError naming the key, before anything runs.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import yaml

from ballplate_common.params import PlantParams
from ballplate_common.scenarios import PROFILES, SCENARIOS, get_scenario
from ballplate_control.axis_controller import MODES, SECTIONS_USED
from ballplate_control.config import AxisConfig
from ballplate_control.trajectories import scenario_trajectory

TOP_KEYS = (
    'name',
    'scenarios',
    'controllers',
    'profiles',
    'seeds',
    'control_period',
    'duration',
    'set',
    'set_x',
    'set_y',
    'plant_set',
    'plant',
    'metrics',
)
#: what the summary reports when a spec names no metrics
DEFAULT_METRICS = ('rms_tracking_m', 'rms_radial_m', 'steady_state_error_m', 'max_error_m')
#: numeric metrics a spec may name (ballplate_common.metrics definitions)
REPORTABLE_METRICS = (
    'rms_tracking_m',
    'rms_radial_m',
    'mean_radial_error_m',
    'steady_state_error_m',
    'max_error_m',
    'settling_time_s',
    'overshoot_m',
)
DISTRIBUTIONS = ('normal', 'uniform')
#: plant fields a spec may vary: the numeric ones (not the motor_chain switch)
PLANT_NUMBERS = tuple(f.name for f in fields(PlantParams) if f.type in ('float', float))


class SpecError(ValueError):
    """A spec that cannot run as written; the message names the offending key."""


@dataclass(frozen=True)
class Factor:
    name: str
    distribution: str
    a: float  #: normal: mean; uniform: low
    b: float  #: normal: standard deviation; uniform: high
    bounds: tuple[float, float] | None = None

    def draw(self, rng: np.random.Generator) -> float:
        for _ in range(10_000):
            value = float(rng.normal(self.a, self.b) if self.distribution == 'normal' else rng.uniform(self.a, self.b))
            if self.bounds is None or self.bounds[0] <= value <= self.bounds[1]:
                return value
        raise SpecError(f'plant.factors.{self.name}: no draw within bounds {self.bounds} in 10000 tries')


@dataclass(frozen=True)
class Spec:
    name: str
    cases: tuple[tuple[str, dict[str, Any]], ...]  #: (scenario, its parameters) per scenario case
    controllers: tuple[str, ...]
    profiles: tuple[str, ...]
    seeds: tuple[int, ...]
    control_periods: tuple[float, ...]
    duration: float | None
    sets: dict[str, tuple[Any, ...]]
    plant_sets: dict[str, tuple[float, ...]]
    factors: tuple[Factor, ...]
    draws: int  #: 0: no Monte-Carlo axis
    plant_seed: int
    metrics: tuple[str, ...]
    sets_x: dict[str, tuple[Any, ...]] = field(default_factory=dict)  #: the x axis's own, over sets
    sets_y: dict[str, tuple[Any, ...]] = field(default_factory=dict)

    def draws_table(self) -> list[dict[str, float]]:
        """The factors of every draw, drawn in a fixed order from plant.seed."""
        rng = np.random.default_rng(self.plant_seed)
        return [{f.name: f.draw(rng) for f in self.factors} for _ in range(self.draws)]


# ----------------------------------------------------------------------------- checks
def _list(key: str, value: Any) -> list:
    """A grid axis: a scalar is a one-value axis; an empty list is an error."""
    values = list(value) if isinstance(value, (list, tuple)) else [value]
    if not values:
        raise SpecError(f'{key}: an empty list (an axis needs at least one value)')
    seen = set()
    for item in values:
        if repr(item) in seen:
            raise SpecError(f'{key}: {item!r} given twice (two identical runs)')
        seen.add(repr(item))
    return values


def _number(key: str, value: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SpecError(f'{key}: {value!r} is not a finite number')
    if positive and value <= 0:
        raise SpecError(f'{key}: {value!r} must be > 0')
    if nonneg and value < 0:
        raise SpecError(f'{key}: {value!r} must be >= 0')
    return float(value)


def _integer(key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise SpecError(f'{key}: {value!r} is not an integer')
    return value


def _nearest(name: str, known: Sequence[str]) -> str:
    import difflib

    close = difflib.get_close_matches(name, list(known), n=1)
    return f' (did you mean {close[0]}?)' if close else ''


def _mapping(key: str, value: Any) -> Mapping:
    if not isinstance(value, Mapping):
        raise SpecError(f'{key}: expected a mapping, got {type(value).__name__}')
    return value


def _cases(entries: Any) -> tuple[tuple[str, dict[str, Any]], ...]:
    cases = []
    for i, entry in enumerate(_list('scenarios', entries)):
        key = f'scenarios[{i}]'
        if isinstance(entry, str):
            entry = {'name': entry}
        entry = dict(_mapping(key, entry))
        name = entry.pop('name', None)
        if name not in SCENARIOS:
            raise SpecError(
                f'{key}.name: unknown scenario {name!r}{_nearest(str(name), list(SCENARIOS))}; '
                f'known: {", ".join(SCENARIOS)}'
            )
        options = get_scenario(name).options
        axes = {}
        for param, value in entry.items():
            if param not in options:
                raise SpecError(
                    f'{key}.{param}: scenario {name} has no parameter {param!r}{_nearest(param, options)}; '
                    f'its parameters: {", ".join(options) or "none"}'
                )
            if param == 'target' and isinstance(value, (list, tuple)) and len(value) == 2:
                if all(isinstance(v, (int, float)) for v in value):
                    value = [value]  # one target (x, y), not an axis of two numbers
            axes[param] = _list(f'{key}.{param}', value)
        for combo in itertools.product(*axes.values()):
            params = dict(zip(axes, combo, strict=True))
            for param, value in params.items():
                if param == 'target':
                    if not (isinstance(value, (list, tuple)) and len(value) == 2):
                        raise SpecError(
                            f'{key}.target: {value!r} is not a pair (x, y); a list of targets is [[x, y], ...]'
                        )
                    params[param] = tuple(_number(f'{key}.target', v) for v in value)
                else:
                    params[param] = _number(f'{key}.{param}', value)
            try:
                get_scenario(name).check_options(params)  # the ranges of the runner and the node
                scenario_trajectory(get_scenario(name).with_overrides(**params))
            except ValueError as exc:
                raise SpecError(f'{key} {params}: {exc}') from None
            cases.append((name, params))
    return tuple(cases)


def _choices(key: str, value: Any, known: Sequence[str]) -> tuple[str, ...]:
    out = []
    for item in _list(key, value):
        if item not in known:
            raise SpecError(f'{key}: unknown {item!r}{_nearest(str(item), known)}; known: {", ".join(known)}')
        out.append(item)
    return tuple(dict.fromkeys(out))


def _seeds(value: Any) -> tuple[int, ...]:
    if isinstance(value, Mapping):
        unknown = set(value) - {'count'}
        if unknown:
            raise SpecError(f'seeds: unknown key {sorted(unknown)[0]!r}; seeds is a list or {{count: N}}')
        count = _integer('seeds.count', value.get('count'))
        if count < 1:
            raise SpecError('seeds.count: must be >= 1')
        return tuple(range(count))
    seeds = tuple(_integer('seeds', s) for s in _list('seeds', value))
    if any(s < 0 for s in seeds):
        raise SpecError('seeds: a seed must be >= 0')
    return seeds


def _sets(value: Any, name: str = 'set') -> dict[str, tuple[Any, ...]]:
    known = AxisConfig().to_flat()
    out = {}
    for key, values in _mapping(name, value).items():
        if key not in known:
            raise SpecError(f'{name}.{key}: unknown controller parameter{_nearest(key, list(known))}')
        axis = tuple(_list(f'{name}.{key}', values))
        for item in axis:
            try:
                AxisConfig.from_mapping({key: item})
            except ValueError as exc:
                raise SpecError(f'{name}.{key}: {item!r}: {exc}') from None
        out[key] = axis
    return out


def _plant_sets(value: Any) -> dict[str, tuple[float, ...]]:
    out = {}
    for key, values in _mapping('plant_set', value).items():
        if key not in PLANT_NUMBERS:
            raise SpecError(f'plant_set.{key}: not a numeric plant parameter{_nearest(key, PLANT_NUMBERS)}')
        axis = tuple(_number(f'plant_set.{key}', v) for v in _list(f'plant_set.{key}', values))
        for item in axis:
            try:
                PlantParams.from_mapping({key: item})
            except ValueError as exc:
                raise SpecError(f'plant_set.{key}: {item!r}: {exc}') from None
        out[key] = axis
    return out


def _factors(value: Any) -> tuple[int, int, tuple[Factor, ...]]:
    plant = _mapping('plant', value)
    unknown = set(plant) - {'draws', 'seed', 'factors'}
    if unknown:
        raise SpecError(f'plant.{sorted(unknown)[0]}: unknown key; plant has draws, seed, factors')
    draws = _integer('plant.draws', plant.get('draws', 0))
    if draws < 1:
        raise SpecError('plant.draws: must be >= 1')
    seed = _integer('plant.seed', plant.get('seed', 0))
    factors = []
    for name, dist in _mapping('plant.factors', plant.get('factors', {})).items():
        key = f'plant.factors.{name}'
        if name not in PLANT_NUMBERS:
            raise SpecError(f'{key}: not a numeric plant parameter{_nearest(name, PLANT_NUMBERS)}')
        dist = dict(_mapping(key, dist))
        bounds = dist.pop('bounds', None)
        kinds = [k for k in dist if k in DISTRIBUTIONS]
        if len(dist) != 1 or len(kinds) != 1:
            raise SpecError(f'{key}: one distribution of {DISTRIBUTIONS} (and optional bounds), got {sorted(dist)}')
        kind = kinds[0]
        pair = dist[kind]
        if not (isinstance(pair, (list, tuple)) and len(pair) == 2):
            raise SpecError(f'{key}.{kind}: expected [a, b], got {pair!r}')
        a, b = (_number(f'{key}.{kind}', v) for v in pair)
        if kind == 'normal' and b < 0:
            raise SpecError(f'{key}.normal: negative spread (standard deviation {b})')
        if kind == 'uniform' and b < a:
            raise SpecError(f'{key}.uniform: negative spread (high {b} < low {a})')
        if bounds is not None:
            if not (isinstance(bounds, (list, tuple)) and len(bounds) == 2):
                raise SpecError(f'{key}.bounds: expected [low, high], got {bounds!r}')
            lo, hi = (_number(f'{key}.bounds', v) for v in bounds)
            if hi < lo:
                raise SpecError(f'{key}.bounds: high {hi} < low {lo}')
            bounds = (lo, hi)
        factors.append(Factor(name, kind, a, b, bounds))
    if not factors:
        raise SpecError('plant.factors: no factor named (a draw needs at least one)')
    return draws, seed, tuple(factors)


def parse_spec(doc: Any) -> Spec:
    """A checked Spec from a loaded YAML document."""
    doc = _mapping('spec', doc)
    for key in doc:
        if key not in TOP_KEYS:
            raise SpecError(f'{key}: unknown key{_nearest(str(key), TOP_KEYS)}; a spec has {", ".join(TOP_KEYS)}')
    for key in ('scenarios', 'controllers'):
        if key not in doc:
            raise SpecError(f'{key}: missing (a spec names its scenarios and controllers)')
    draws, plant_seed, factors = _factors(doc['plant']) if 'plant' in doc else (0, 0, ())
    metrics = _choices('metrics', doc.get('metrics', list(DEFAULT_METRICS)), REPORTABLE_METRICS)
    duration = doc.get('duration')
    spec = Spec(
        name=str(doc.get('name', 'study')),
        cases=_cases(doc['scenarios']),
        controllers=_choices('controllers', doc['controllers'], MODES),
        profiles=_choices('profiles', doc.get('profiles', ['ideal']), tuple(PROFILES)),
        seeds=_seeds(doc.get('seeds', [0])),
        control_periods=tuple(
            _number('control_period', v, positive=True)
            for v in _list('control_period', doc.get('control_period', 0.01))
        ),
        duration=None if duration is None else _number('duration', duration, positive=True),
        sets=_sets(doc.get('set', {})),
        sets_x=_sets(doc.get('set_x', {}), 'set_x'),
        sets_y=_sets(doc.get('set_y', {}), 'set_y'),
        plant_sets=_plant_sets(doc.get('plant_set', {})),
        factors=factors,
        draws=draws,
        plant_seed=plant_seed,
        metrics=metrics,
    )
    for period in spec.control_periods:
        if abs(round(period / 1e-3) * 1e-3 - period) > 1e-9:
            raise SpecError(f'control_period: {period} s is not a whole number of the plant 1 ms steps')
    if spec.duration is not None and spec.duration < 2 * max(spec.control_periods):
        raise SpecError(f'duration: {spec.duration} s is shorter than two control periods')
    return spec


def load_spec(path: str) -> Spec:
    try:
        with open(path, encoding='utf-8') as stream:
            doc = yaml.safe_load(stream)
    except OSError as exc:
        raise SpecError(f'{path}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise SpecError(f'{path}: not YAML: {exc}') from None
    return parse_spec(doc)


# ----------------------------------------------------------------------------- rows
def applies(key: str, controller: str) -> bool:
    """Whether a controller parameter (dotted AxisConfig key) changes this controller's law."""
    return key.partition('.')[0] in SECTIONS_USED[controller]


def run_id(row: Mapping[str, Any]) -> str:
    """A stable name of a run from what it is (its axis values), for --resume."""
    axes = {k: v for k, v in row.items() if k not in ('row', 'run_id')}
    return hashlib.sha256(json.dumps(axes, sort_keys=True, default=list).encode()).hexdigest()[:16]


def expand(spec: Spec) -> list[dict[str, Any]]:
    """Every run of the study, in a fixed order; each row a flat dict of its axis values:
    scenario, scenario.<param>, profile, control_period_s, duration_s, plant_set.<name>,
    controller, set.<key>, set_x.<key>, set_y.<key>, seed, plant_draw, factor.<name> (None where an
    axis does not apply; set_x / set_y columns only when the spec has them)."""
    draws = spec.draws_table()
    draw_axis: list[tuple[int | None, dict[str, float]]] = list(enumerate(draws)) if draws else [(None, {})]
    case_params = sorted({p for _, params in spec.cases for p in params})
    rows = []
    plant_keys = list(spec.plant_sets)
    # the controller-parameter axes: both axes' (set), then each axis's own (set_x, set_y)
    groups = [('set', spec.sets)] + [(p, s) for p, s in (('set_x', spec.sets_x), ('set_y', spec.sets_y)) if s]
    for (scenario, params), profile, period, plant_combo in itertools.product(
        spec.cases,
        spec.profiles,
        spec.control_periods,
        itertools.product(*spec.plant_sets.values()),
    ):
        for controller in spec.controllers:
            keys = [(prefix, k) for prefix, sets in groups for k in sets if applies(k, controller)]
            for set_combo in itertools.product(*(dict(groups)[prefix][k] for prefix, k in keys)):
                for seed, (draw, factors) in itertools.product(spec.seeds, draw_axis):
                    row: dict[str, Any] = {'scenario': scenario}
                    for p in case_params:
                        value = params.get(p)
                        row[f'scenario.{p}'] = list(value) if isinstance(value, tuple) else value
                    row.update(profile=profile, control_period_s=period, duration_s=spec.duration)
                    row.update({f'plant_set.{k}': v for k, v in zip(plant_keys, plant_combo, strict=True)})
                    row['controller'] = controller
                    chosen = dict(zip(keys, set_combo, strict=True))
                    for prefix, sets in groups:
                        row.update({f'{prefix}.{k}': chosen.get((prefix, k)) for k in sets})
                    row.update(seed=seed, plant_draw=draw)
                    row.update({f'factor.{f.name}': factors.get(f.name) for f in spec.factors})
                    rows.append(row)
    for i, row in enumerate(rows):
        row['row'] = i
        row['run_id'] = run_id(row)
    return rows


def row_configs(row: Mapping[str, Any]) -> dict[str, AxisConfig]:
    """Each axis's controller configuration a row names: its set.<key> values for both axes, then
    set_x.<key> / set_y.<key> over them (run()'s config_x, config_y)."""
    both = {k.split('.', 1)[1]: v for k, v in row.items() if k.startswith('set.') and v is not None}
    base = AxisConfig.from_mapping(both)
    out = {}
    for axis in ('x', 'y'):
        prefix = f'set_{axis}.'
        own = {k[len(prefix) :]: v for k, v in row.items() if k.startswith(prefix) and v is not None}
        out[axis] = base.updated(own)
    return out


def scenario_params(row: Mapping[str, Any]) -> dict[str, Any]:
    """The scenario overrides a row names (target as a pair)."""
    out = {}
    for key, value in row.items():
        if key.startswith('scenario.') and value is not None:
            name = key.split('.', 1)[1]
            out[name] = tuple(value) if name == 'target' else value
    return out


def case_label(row: Mapping[str, Any], include: Sequence[str] = ()) -> str:
    """A case's name for people: the scenario with its parameters, then the other named axes."""
    params = scenario_params(row)
    text = row['scenario'] + (' ' + ' '.join(f'{k}={_short(v)}' for k, v in params.items()) if params else '')
    extra = [f'{k}={_short(row[k])}' for k in include if row.get(k) is not None]
    return ' '.join([text] + extra)


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:g}'
    if isinstance(value, (list, tuple)):
        return '(' + ', '.join(_short(v) for v in value) + ')'
    return str(value)
