"""Headless closed-loop runner: the paper's simulations (Sect. 5) without ROS.

    python -m ballplate_bringup.experiment SCENARIO --controller {afl,aflnn,bound} [--profile {ideal,hardware}]
        [--duration S] [--seed N] [--json] [--out DIR] [--control-period T]
        [--set KEY=VALUE ...] [--set-x KEY=VALUE ...] [--set-y KEY=VALUE ...] [TRAJECTORY OPTIONS]

--set sets a controller parameter (AxisConfig key) of both axes; --set-x / --set-y one axis's,
over --set (``--set nn.eta=0.1 --set-x nn.eta=0`` learns on y only).

The trajectory options a scenario takes (ballplate_common.scenarios, Scenario.options):
stabilize --target X Y --transition S; circle, circle-slow --radius R --omega W; figure8 --size S
--omega W; square --side L --period T; wander --path-seed N --amplitude A --bandwidth B. Another
scenario's option, or a path that leaves the plate, is an error (exit 2) before anything runs.

The loop is the one the lockstep node graph runs: at t_k = k T the ball is measured
(ballplate_sim.sensors), each axis's AxisController answers with the reference of t_k, and the
plant integrates T under the held torques (zero-order hold over the plant's 1 ms steps). With
``--json`` the last line on stdout is the metrics object (ballplate_common.metrics).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ballplate_common import interfaces as itf
from ballplate_common.dynamics import model_accelerations
from ballplate_common.metrics import DEFAULT_PLATE_HALF_SIZE_M, METRIC_KEYS, compute_metrics
from ballplate_common.params import PlantParams
from ballplate_common.scenarios import PROFILES, SCENARIOS, TRAJECTORY_OPTIONS, Scenario, axis_seed, get_scenario
from ballplate_control import inverse_dynamics
from ballplate_control.adaptive import AdaptiveFeedforward
from ballplate_control.axis_controller import MODES, AxisConfig, AxisController
from ballplate_control.trajectories import scenario_trajectory
from ballplate_sim.integrator import PlantSim, diverged
from ballplate_sim.sensors import BallSensor


@dataclass
class RunResult:
    """Time series of one run, one row per control sample. Per-axis arrays are indexed by ball
    axis (x, y); ``plate_angle`` and ``tau`` by joint (theta_x, theta_y)."""

    series: dict[str, np.ndarray]
    metrics: dict[str, Any]


#: Where each plate joint's angle is in the plant state q = (x, y, theta_x, theta_y).
Q_INDEX = {itf.JOINT_X: 2, itf.JOINT_Y: 3}


#: eq. 16 on N states at once (ballplate_common.dynamics.model_accelerations): the model the
#: bound and adaptive controllers invert
plant_accelerations = model_accelerations


def bound_feedforward(
    trajectory, plant: PlantParams, control_period: float, n_samples: int, hold: str = 'mean'
) -> inverse_dynamics.HoldFeedforward:
    """The bound controller's table: the true plant's inverse dynamics along `trajectory` at the
    control instants k T, k < n_samples."""
    return inverse_dynamics.feedforward_table(trajectory, plant_accelerations(plant), control_period, n_samples, hold)


def plant_for_profile(profile: str) -> PlantParams:
    try:
        return PlantParams.named(PROFILES[profile])
    except KeyError:
        raise ValueError(f'unknown profile {profile!r}; known: {", ".join(PROFILES)}') from None


def run(
    scenario: Scenario,
    controller: str = 'aflnn',
    profile: str = 'ideal',
    seed: int = 0,
    control_period: float = 0.01,
    dt: float = 1e-3,
    plant: PlantParams | None = None,
    design: PlantParams | None = None,
    config: AxisConfig | None = None,
    progress: bool = False,
    feedforward_hold: str = 'mean',
    config_x: AxisConfig | None = None,
    config_y: AxisConfig | None = None,
) -> RunResult:
    """One closed-loop run. `config` is both axes' controller configuration, `config_x` /
    `config_y` one axis's instead (default: `config`). Controller 'bound' inverts `plant` (the
    true parameters, not `design`) along the reference before the loop starts;
    ``feedforward_hold`` 'sample' takes the inverse's torque at each hold's start instead of its
    mean over the hold."""
    plant = plant if plant is not None else plant_for_profile(profile)
    design = design if design is not None else PlantParams.paper()
    config = config if config is not None else AxisConfig()
    configs = {'x': config if config_x is None else config_x, 'y': config if config_y is None else config_y}
    n_sub = int(round(control_period / dt))
    period_ns = int(round(control_period * 1e9))
    if n_sub < 1 or abs(n_sub * dt - control_period) > 1e-9:
        raise ValueError(f'control period {control_period} s must be a whole multiple of dt {dt} s')
    trajectory = scenario_trajectory(scenario)
    sim = PlantSim(plant, dt=dt)
    sensor = BallSensor.from_params(plant, control_period, np.random.default_rng(seed))
    n = int(round(scenario.duration_s / control_period)) + 1
    learner: AdaptiveFeedforward | None = None
    feedforward = None
    if controller == 'bound':
        feedforward = bound_feedforward(trajectory, plant, control_period, n, feedforward_hold)
    elif controller == 'adaptive':
        # one model of the plant for both axes: its learning settings must agree
        if configs['x'].adaptive != configs['y'].adaptive:
            raise ValueError(
                'controller adaptive fits one plant model for both axes: the x and y configurations '
                f'differ in their adaptive section ({configs["x"].adaptive} vs {configs["y"].adaptive})'
            )
        learner = AdaptiveFeedforward(
            trajectory, design, configs['x'].adaptive, control_period, n, plant_accelerations, feedforward_hold
        )
        feedforward = learner.table
    laws = {
        axis: AxisController(
            axis=axis,
            mode=controller,
            config=configs[axis],
            design=design,
            seed=axis_seed(seed, axis),
            feedforward=feedforward,
        )
        for axis in itf.AXES
    }
    s = {
        't': np.zeros(n),
        'position': np.full((n, 2), np.nan),
        'velocity': np.full((n, 2), np.nan),
        'reference': np.zeros((n, 2)),
        'reference_stack': np.zeros((n, 2, 5)),  #: (x_d, ..., x_d'''') per axis
        'plate_angle': np.zeros((n, 2)),
        'tau': np.zeros((n, 2)),
        'tau_afl': np.zeros((n, 2)),
        'tau_nn': np.zeros((n, 2)),
        'gains': np.zeros((n, 2, 3)),
        'nn_active': np.zeros((n, 2), bool),
        # what the node graph's bag holds (run_bag): the ball as measured (its sample time, the
        # profile's noise and delay), the plate rates, the torque the plate got over the last step
        'ball_stamp': np.zeros(n),
        'ball_position': np.full((n, 2), np.nan),
        'ball_velocity': np.full((n, 2), np.nan),
        'plate_rate': np.zeros((n, 2)),
        'effort_applied': np.zeros((n, 2)),
    }
    diverged_at = None
    last_report = time.monotonic()
    for k in range(n):
        # the node graph's time: a stamp of whole nanoseconds, in seconds (k * 0.01 and
        # k * 10_000_000 * 1e-9 differ in the last bit for some k, and so would every sample after)
        t = (k * period_ns) * 1e-9
        q, qd = sim.q, sim.qd
        t_meas, pos, vel = sensor.measure(t, q[:2], qd[:2])
        ref = trajectory.sample(t)
        s['t'][k], s['position'][k], s['velocity'][k] = t, q[:2], qd[:2]
        s['ball_stamp'][k], s['ball_position'][k], s['ball_velocity'][k] = t_meas, pos, vel
        s['plate_rate'][k], s['effort_applied'][k] = qd[2:], sim.tau_applied
        s['reference_stack'][k] = ref
        s['reference'][k], s['plate_angle'][k] = ref[:, 0], q[2:]
        if diverged(q):
            diverged_at = k
            break
        if learner is not None:  # the fit sees what the controllers see: sensor ball, plate joints
            learner.observe((pos[0], pos[1], q[2], q[3]), (vel[0], vel[1], qd[2], qd[3]))
            table = learner.update(k)
            if table is not None:
                for law in laws.values():
                    law.set_feedforward(table)
            message = learner.failure_message()
            if message and progress:
                print(f'  {scenario.name}/{controller}: {message}', file=sys.stderr, flush=True)
        # The x-ball law tilts about y (theta_y = q[3]); the y-ball law about x (q[2]).
        joint_index = {axis: Q_INDEX[itf.JOINT_FOR_AXIS[axis]] for axis in itf.AXES}
        tau = np.zeros(2)
        for i, axis in enumerate(itf.AXES):
            j = joint_index[axis]
            out = laws[axis].update(t, pos[i], vel[i], q[j], qd[j], ref[i])
            tau[j - 2] = out.tau
            s['tau_afl'][k, i], s['tau_nn'][k, i] = out.tau_afl, out.tau_nn
            s['gains'][k, i] = (out.kp, out.ki, out.kd)
            s['nn_active'][k, i] = out.nn_active
        s['tau'][k] = tau
        if k < n - 1:
            sim.run((tau[0], tau[1]), n_sub)
            if learner is not None:
                # the torque the plate got (the node graph's joint_states effort): the command on the
                # ideal actuator, the lag's and the motor chain's output on the hardware profile
                learner.command(sim.tau_applied)
        if progress and time.monotonic() - last_report > 2.0:
            last_report = time.monotonic()
            print(
                f'  {scenario.name}/{controller}: t = {t:.1f} / {scenario.duration_s:.1f} s',
                file=sys.stderr,
                flush=True,
            )
    if diverged_at is not None:
        s = {key: value[: diverged_at + 1] for key, value in s.items()}
    try:
        metrics = compute_metrics(
            s['t'],
            s['position'],
            s['reference'],
            scenario.metric_kind,
            scenario.steady_state_from_s,
            radius_m=scenario.trajectory_params.get('radius'),
        )
    except ValueError:
        # the simulator runs on to OFF_PLATE_M (1 m); the metrics end at the plate's edge
        left_plate = bool(np.any(~np.isfinite(s['position']))) or bool(
            np.any(np.abs(s['position']) > DEFAULT_PLATE_HALF_SIZE_M)
        )
        if diverged_at is None and not left_plate:
            raise
        diverged_at = s['t'].size - 1 if diverged_at is None else diverged_at
        # the ball left the plate before the steady-state window began: nothing to measure
        metrics = {key: None for key in METRIC_KEYS}
        metrics.update(
            kind=scenario.metric_kind,
            n_samples=int(s['t'].size),
            duration_s=float(s['t'][-1]),
            steady_state_from_s=scenario.steady_state_from_s,
        )
    metrics.update(
        scenario=scenario.name,
        controller=controller,
        profile=profile,
        seed=seed,
        control_period_s=control_period,
        duration_s=scenario.duration_s,
    )
    if diverged_at is not None:
        metrics['diverged'] = True
    if learner is not None:
        metrics['adaptive'] = {
            'fits': [
                {'t': r.t, 'outcome': r.outcome, 'factors': r.factors, 'rms': r.rms, 'detail': r.detail}
                for r in learner.history
            ],
            'factors': learner.factors(),
        }
    return RunResult(s, metrics)


def parse_set(items) -> dict[str, Any]:
    out = {}
    for item in items or ():
        if '=' not in item:
            raise ValueError(f'--set expects KEY=VALUE, got {item!r}')
        key, value = item.split('=', 1)
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


#: the plant's integration step, s (run()'s default): the control period is a whole multiple of it
PLANT_DT = 1e-3


def positive_seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0 (a negative, zero or NaN duration or period
    raised a traceback from deep inside the run)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number of seconds') from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f'{text!r}: must be a finite number of seconds > 0')
    return value


def control_period(text: str) -> float:
    value = positive_seconds(text)
    steps = round(value / PLANT_DT)
    if steps < 1 or abs(steps * PLANT_DT - value) > 1e-9:
        raise argparse.ArgumentTypeError(f'{text!r}: must be a whole multiple of the plant step {PLANT_DT:g} s')
    return value


def non_negative_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number of seconds') from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f'{text!r}: must be a finite number of seconds >= 0')
    return value


def seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from None
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f'{text!r}: must be an integer in [0, 2^32)')
    return value


def add_trajectory_options(parser: argparse.ArgumentParser) -> None:
    """--target X Y, --radius R, ...: every TRAJECTORY_OPTIONS entry, stored under its key (None:
    not given). The scripts' parser (graph_cli) takes the same."""
    for option in TRAJECTORY_OPTIONS.values():
        parser.add_argument(
            option.flag,
            dest=option.key,
            type=float,
            nargs=option.count if option.count > 1 else None,
            metavar=('X', 'Y') if option.count == 2 else option.flag.lstrip('-').upper(),
            help=option.help,
        )


def trajectory_overrides(args: argparse.Namespace, scenario: Scenario) -> dict[str, Any]:
    """The trajectory options given on the command line, checked against the scenario's
    (ValueError naming them): the keyword arguments of Scenario.with_overrides."""
    given = {key: getattr(args, key) for key in TRAJECTORY_OPTIONS if getattr(args, key, None) is not None}
    given = {key: tuple(v) if isinstance(v, list) else v for key, v in given.items()}
    scenario.check_options(given)
    return given


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='experiment', description=__doc__.split('\n\n')[0])
    p.add_argument('scenario', choices=sorted(SCENARIOS))
    p.add_argument('--controller', choices=MODES, default='aflnn')
    p.add_argument('--profile', choices=sorted(PROFILES), default='ideal')
    p.add_argument('--duration', type=positive_seconds, help='simulated seconds (scenario default otherwise)')
    p.add_argument('--seed', type=seed, default=0)
    add_trajectory_options(p)
    p.add_argument('--control-period', type=control_period, default=0.01, help='s (zero-order hold)')
    p.add_argument('--steady-state-from', type=non_negative_seconds, help='start of the steady-state window, s')
    p.add_argument('--plant-params', help='YAML plant parameter file (overrides --profile)')
    p.add_argument('--design-params', help="YAML file of the controllers' design model (default: paper)")
    p.add_argument('--set', action='append', metavar='KEY=VALUE', help='controller parameter (AxisConfig), both axes')
    for axis in itf.AXES:
        p.add_argument(
            f'--set-{axis}',
            action='append',
            metavar='KEY=VALUE',
            help=f'controller parameter of the {axis} axis only, over --set',
        )
    p.add_argument('--json', action='store_true', help='print the metrics as JSON (last line)')
    p.add_argument('--out', help='directory for metrics.json and figures')
    p.add_argument('--bag', help='also write the run as the node graph records it (MCAP; ballplate_bringup.run_bag)')
    p.add_argument('--quiet', action='store_true', help='no progress on stderr')
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.duration is not None and args.duration < 2 * args.control_period:
        # the metrics need two samples at least
        parser.error(
            f'argument --duration: {args.duration:g}: must be at least two control periods '
            f'({2 * args.control_period:g} s)'
        )
    try:
        base = get_scenario(args.scenario)
        scenario = base.with_overrides(
            duration_s=args.duration,
            steady_state_from_s=args.steady_state_from,
            **trajectory_overrides(args, base),
        )
        scenario_trajectory(scenario)  # validate trajectory parameters before running
        plant = PlantParams.from_yaml(args.plant_params) if args.plant_params else None
        design = PlantParams.from_yaml(args.design_params) if args.design_params else None
        config = AxisConfig.from_mapping(parse_set(args.set)) if args.set else None
        own = {axis: parse_set(getattr(args, f'set_{axis}')) for axis in itf.AXES}
        per_axis = {axis: (config or AxisConfig()).updated(values) if values else None for axis, values in own.items()}
    except (ValueError, OSError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    started = time.monotonic()
    result = run(
        scenario,
        args.controller,
        args.profile,
        args.seed,
        args.control_period,
        plant=plant,
        design=design,
        config=config,
        progress=not args.quiet,
        config_x=per_axis['x'],
        config_y=per_axis['y'],
    )
    result.metrics['wall_time_s'] = round(time.monotonic() - started, 3)
    m = result.metrics
    if not args.json:
        from ballplate_record.summary import headline  # for a person: mm, 3 digits, the report's names

        print(f'{scenario.name} / {args.controller} / {args.profile}: {headline(m)}')
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / 'metrics.json').write_text(json.dumps(m, indent=2) + '\n')
        # allow_pickle: numpy's default, spelt out so that no series may take its name
        np.savez_compressed(out / 'series.npz', allow_pickle=True, **result.series)
        from ballplate_record.figures import plot_run

        for path in plot_run(result.series, m, out):
            print(f'wrote {path}', file=sys.stderr)
    if args.bag:
        from ballplate_bringup.graphs import trajectory_metadata
        from ballplate_bringup.run_bag import write_bag

        metadata = {
            'scenario': scenario.name,
            'controller': args.controller,
            'profile': args.profile if not args.plant_params else f'plant-params:{Path(args.plant_params).name}',
            'seed': str(args.seed),
            'duration': str(scenario.duration_s),
            'recorded_by': 'experiment',
        }
        for item in trajectory_metadata(trajectory_overrides(args, base)):
            key, value = item.split('=', 1)
            metadata[key] = value
        write_bag(args.bag, result.series, metadata)
        print(f'wrote {args.bag}', file=sys.stderr)
    if args.json:
        print(json.dumps(m))
    return 1 if m.get('diverged') else 0


if __name__ == '__main__':
    raise SystemExit(main())
