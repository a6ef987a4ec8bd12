"""The paper's experiments as named scenarios, shared by the headless runner, the run scripts'
reference node and the bag analysis, so all three mean the same thing by "circle".

Durations and steady-state windows are this project's choice (the paper prints neither):
long enough for the NN compensator, switched on at 1 s, to settle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from ballplate_common.metrics import DEFAULT_PLATE_HALF_SIZE_M


@dataclass(frozen=True)
class TrajectoryOption:
    """A trajectory parameter a user may set: its command-line option and its range (the
    reference node declares the same range, so a value the runner accepts is one it accepts)."""

    key: str  #: in Scenario.trajectory_params (and make_trajectory's keyword)
    flag: str  #: the runner's and sim.sh/hw.sh's option
    help: str
    low: float
    high: float
    count: int = 1  #: values on the command line (target: X Y)
    #: the range is the plate's: make_trajectory's bound check enforces it and names the bound
    #: (Scenario.check_options leaves it to that check, whose message is the clearer)
    extent: bool = False


_HALF = DEFAULT_PLATE_HALF_SIZE_M
#: Every trajectory parameter a scenario may offer (Scenario.options), in the order of --help.
TRAJECTORY_OPTIONS: dict[str, TrajectoryOption] = {
    o.key: o
    for o in (
        TrajectoryOption('target', '--target', 'fixed point (x, y), m', -_HALF, _HALF, count=2, extent=True),
        TrajectoryOption(
            'transition_s', '--transition', 'fixed point: transition time from 0, s (0: a step)', 0.0, 60.0
        ),
        TrajectoryOption('radius', '--radius', 'circle radius, m', 0.0, _HALF, extent=True),
        TrajectoryOption('omega', '--omega', 'angular rate, rad/s (circle, figure8)', 0.0, 50.0),
        TrajectoryOption('size', '--size', 'figure-eight half-extent in x, m (y: size/2)', 0.0, _HALF, extent=True),
        TrajectoryOption('side', '--side', 'square side, m', 0.0, 2 * _HALF, extent=True),
        TrajectoryOption('period', '--period', 'square period (all four sides), s', 0.0, 600.0),
        TrajectoryOption(
            'path_seed', '--path-seed', 'wander: seed of the random path (a whole number)', 0.0, 2.0**32 - 1
        ),
        TrajectoryOption(
            'amplitude',
            '--amplitude',
            'wander: bound on |x| and |y|, m (the components sum to it)',
            0.0,
            _HALF,
            extent=True,
        ),
        TrajectoryOption('bandwidth', '--bandwidth', 'wander: highest component frequency, Hz', 0.0, 10.0),
    )
}


@dataclass(frozen=True)
class Scenario:
    name: str
    trajectory: str  #: kind for ballplate_control.trajectories.make_trajectory
    #: (built by ballplate_control.trajectories.scenario_trajectory: this module is data only)
    trajectory_params: dict[str, Any] = field(default_factory=dict)
    duration_s: float = 20.0
    steady_state_from_s: float = 10.0
    metric_kind: str = 'circle'  #: one of ballplate_common.metrics.KINDS
    description: str = ''
    #: the trajectory parameters a user may set (keys of TRAJECTORY_OPTIONS): the runner's and the
    #: scripts' options, a sweep's scenario keys, the reference node's parameters of this kind
    options: tuple[str, ...] = ()

    def check_options(self, values: dict[str, Any]) -> None:
        """ValueError unless every key of `values` is one of this scenario's options (else the
        scenario's options are named) and each value a finite number in the option's range. The
        plate bounds the extents (TrajectoryOption.extent): build the trajectory next
        (ballplate_control.trajectories.scenario_trajectory) to check those."""
        for key, value in values.items():
            if key not in self.options:
                flag = TRAJECTORY_OPTIONS[key].flag if key in TRAJECTORY_OPTIONS else key
                raise ValueError(
                    f'scenario {self.name} has no trajectory parameter {flag}; its parameters: '
                    + (', '.join(TRAJECTORY_OPTIONS[k].flag for k in self.options) or 'none')
                )
            option = TRAJECTORY_OPTIONS[key]
            numbers = value if option.count > 1 else (value,)
            if not isinstance(numbers, (tuple, list)) or len(numbers) != option.count:
                raise ValueError(f'{option.flag} takes {option.count} numbers, got {value!r}')
            for v in numbers:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f'{option.flag} must be a finite number, got {v!r}')
                if not option.extent and not option.low <= v <= option.high:
                    raise ValueError(f'{option.flag} {v:g} is outside [{option.low:g}, {option.high:g}]')

    def with_overrides(self, **overrides: Any) -> Scenario:
        """Change trajectory parameters (target, radius, omega, ...) or top-level fields."""
        top = {k: v for k, v in overrides.items() if k in self.__dataclass_fields__ and v is not None}
        if 'duration_s' in top and 'steady_state_from_s' not in top:
            # keep the steady-state window the same fraction of a shortened or lengthened run
            top['steady_state_from_s'] = top['duration_s'] * self.steady_state_from_s / self.duration_s
        traj = dict(self.trajectory_params)
        for key, value in overrides.items():
            if key not in self.__dataclass_fields__ and value is not None:
                traj[key] = value
        return replace(self, trajectory_params=traj, **top)


SCENARIOS: dict[str, Scenario] = {
    'stabilize': Scenario(
        name='stabilize',
        trajectory='fixed',
        trajectory_params={'target': (0.1, -0.1), 'transition_s': 0.0},
        duration_s=10.0,
        steady_state_from_s=6.0,
        metric_kind='stabilize',
        description='Fig. 6: hold the ball at (0.1, -0.1) m from a zero initial state',
        options=('target', 'transition_s'),
    ),
    'circle': Scenario(
        name='circle',
        trajectory='circle',
        trajectory_params={'radius': 0.06, 'omega': 6.0},
        duration_s=20.0,
        steady_state_from_s=10.0,
        metric_kind='circle',
        description='Figs. 7-8: x = R sin wt, y = R cos wt, R = 0.06 m, w = 6 rad/s',
        options=('radius', 'omega'),
    ),
    'circle-slow': Scenario(
        name='circle-slow',
        trajectory='circle',
        trajectory_params={'radius': 0.08, 'omega': 2.0},
        duration_s=30.0,
        steady_state_from_s=15.0,
        metric_kind='circle',
        description="Fig. 11: the paper's hardware circle, R = 0.08 m, w = 2 rad/s",
        options=('radius', 'omega'),
    ),
    # The two studies' paths (not in the paper): as slow as circle-slow, so that the hardware
    # profile's tilt stop and the driver's angle limits are far (peak tilt ~ 0.09 rad and 0.03 rad).
    'figure8': Scenario(
        name='figure8',
        trajectory='figure8',
        trajectory_params={'size': 0.08, 'omega': 2.0},
        duration_s=30.0,
        steady_state_from_s=15.0,
        metric_kind='trajectory',
        description='figure eight x = S sin wt, y = (S/2) sin 2wt, S = 0.08 m, w = 2 rad/s',
        options=('size', 'omega'),
    ),
    'square': Scenario(
        name='square',
        trajectory='square',
        trajectory_params={'side': 0.12, 'period': 8.0},
        # the steady window two whole periods
        duration_s=32.0,
        steady_state_from_s=16.0,
        metric_kind='trajectory',
        description='square of side 0.12 m, 8 s round, resting at each corner (smooth in time)',
        options=('side', 'period'),
    ),
    # Issue 14's non-periodic path: a path that never repeats, so a purely periodic learning
    # scheme cannot be enough. Path seeds 0-4 are its tuning set, 100-104 its test set.
    'wander': Scenario(
        name='wander',
        trajectory='wander',
        trajectory_params={'path_seed': 0, 'amplitude': 0.06, 'bandwidth': 0.5},
        duration_s=30.0,
        steady_state_from_s=10.0,
        metric_kind='trajectory',
        description='band-limited random path, components up to 0.5 Hz summing to 0.06 m per axis, seed 0',
        options=('path_seed', 'amplitude', 'bandwidth'),
    ),
    # Issue 15's excitation for identification (scripts/identify.sh, docs/identification.md): a
    # wander path with its own defaults, faster and longer than the study's, so that the ball rolls
    # at many speeds in both directions over much of the plate and the plate accelerates both ways
    # (inertia, friction and offsets then act in rows the fit can tell apart), while the ball stays
    # within 0.06 m of the centre and the tilt inside the driver's 0.25 rad limit. Measured
    # peaks with AFL on the hardware profile: docs/identification.md.
    'excite': Scenario(
        name='excite',
        trajectory='wander',
        trajectory_params={'path_seed': 16, 'amplitude': 0.06, 'bandwidth': 1.0},
        duration_s=60.0,
        steady_state_from_s=5.0,
        metric_kind='trajectory',
        description='excitation for identification: wander path, components up to 1 Hz summing to 0.06 m, 60 s',
        options=('path_seed', 'amplitude', 'bandwidth'),
    ),
}


#: The plant a run's ``--profile`` names: its ballplate_common.params.PlantParams.named set (the
#: simulator's and the emulated plant's ``profile`` parameter). ideal: Table 2, exact sensing;
#: hardware: Table 2 plus the non-ideal effects of plant_hardware.yaml (docs/plant.md).
PROFILES: dict[str, str] = {'ideal': 'paper', 'hardware': 'hardware'}


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f'unknown scenario {name!r}; known: {", ".join(SCENARIOS)}') from None


def axis_seed(seed: int, axis: str) -> int:
    """The NN weight seed of one axis's controller, so runner and nodes initialise alike."""
    return int(seed) * 2 + (0 if axis == 'x' else 1)
