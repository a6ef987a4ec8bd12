"""The paper's experiments as named scenarios, shared by the headless runner, the run scripts'
reference node and the bag analysis, so all three mean the same thing by "circle".

Durations and steady-state windows are this project's choice (the paper prints neither):
long enough for the NN compensator, switched on at 1 s, to settle.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any


@dataclass(frozen=True)
class Scenario:
    name: str
    trajectory: str  #: kind for ballplate_control.trajectories.make_trajectory
    #: (built by ballplate_control.trajectories.scenario_trajectory: this module is data only)
    trajectory_params: dict[str, Any] = field(default_factory=dict)
    duration_s: float = 20.0
    steady_state_from_s: float = 10.0
    metric_kind: str = 'circle'  #: 'stabilize' or 'circle' (ballplate_common.metrics)
    description: str = ''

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
    ),
    'circle': Scenario(
        name='circle',
        trajectory='circle',
        trajectory_params={'radius': 0.06, 'omega': 6.0},
        duration_s=20.0,
        steady_state_from_s=10.0,
        metric_kind='circle',
        description='Figs. 7-8: x = R sin wt, y = R cos wt, R = 0.06 m, w = 6 rad/s',
    ),
    'circle-slow': Scenario(
        name='circle-slow',
        trajectory='circle',
        trajectory_params={'radius': 0.08, 'omega': 2.0},
        duration_s=30.0,
        steady_state_from_s=15.0,
        metric_kind='circle',
        description="Fig. 11: the paper's hardware circle, R = 0.08 m, w = 2 rad/s",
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
