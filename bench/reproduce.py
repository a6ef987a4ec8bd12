"""Reproduction study: every number of docs/reproduction.md, run on the sweep engine (Dask).

    python bench/reproduce.py            # full study (~2 min with 2 workers on the shared 2-core machine)
    python bench/reproduce.py --quick    # paper table + a few sensitivity rows + 3 seeds (< 1 min)
    python bench/reproduce.py --section paper ablation ...   # selected sections
    python bench/reproduce.py --workers 2                    # local cluster size (default: one per core)
    python bench/reproduce.py --scheduler tcp://HOST:8786    # a running Dask cluster instead

Sections: paper, bound, sensitivity, eq44, period, seeds, ablation, search, hardware.

Every section but the model ablation is plain headless-runner runs (scenario, controller, profile,
seed, control period, --set keys, plant values): a section names its runs as sweep specs
(ballplate_bringup.sweep_spec: parse_spec, then expand into rows), the rows of all chosen sections
go, each distinct run once, as tasks to one Dask client (ballplate_bringup.sweep.connect: a
LocalCluster on 127.0.0.1 or --scheduler), and the tables are built from the result rows once every
task is back. A row's task is `run_task`, the run of sweep.run_row (same scenario, plant and
controller from the row) that also keeps what a sweep result row does not hold and the tables need:
the mean PID gains of the last second per axis, whether the NN is still on, and a plant switch that
plant_set cannot express (motor_chain).

The model ablation needs plants the runner does not offer (terms of eq. 16 switched off): its runs
are `run_model` tasks on the same client: the runner's loop (measure at t_k, both AxisControllers,
zero-order hold, RK4 at 1 ms) on its own models; it first checks that its loop on the full model
gives the runner's numbers to 1e-9 m.

Prints markdown tables (the doc pastes them). All runs are deterministic for a seed, so the tables do
not depend on the number of workers or the order the runs come back in.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ballplate_bringup.experiment import run
from ballplate_bringup.sweep import Progress, connect, run_arguments
from ballplate_bringup.sweep_spec import expand, parse_spec
from ballplate_common import dynamics as plant_mod
from ballplate_common.metrics import compute_metrics
from ballplate_common.params import PlantParams
from ballplate_common.scenarios import axis_seed, get_scenario
from ballplate_control.axis_controller import AxisConfig, AxisController
from ballplate_control.trajectories import scenario_trajectory
from ballplate_sim.simplified import simplified_accelerations

REPO = Path(__file__).resolve().parents[1]
BEST_YAML = REPO / 'ballplate_ws/src/ballplate_control/ballplate_control/config/controller_best.yaml'
#: a row key of run_task's own: the plant's motor_chain switch (a bool, which plant_set does not take)
MOTOR_CHAIN = 'plant_switch.motor_chain'
#: a row key of run_task's own: the bound's feedforward over each hold, 'mean' (run()'s default) or 'sample'
FEEDFORWARD_HOLD = 'feedforward_hold'


def best_config() -> AxisConfig:
    return AxisConfig.from_yaml(BEST_YAML)


def best_overrides() -> dict:
    """The keys in which controller_best.yaml differs from the defaults (for --set)."""
    default, best = AxisConfig().to_flat(), best_config().to_flat()
    return {k: v for k, v in best.items() if v != default[k]}


BEST = best_overrides()


# ----------------------------------------------------------------------------- one run (a task)
def run_task(row: Mapping[str, Any]) -> dict[str, Any]:
    """One run of a sweep row: the runner's metrics (dict) plus the mean gains of the last second per
    axis (`gains`: [[Kp, Ki, Kd] of x, [Kp, Ki, Kd] of y]), whether both NNs are still on, and status
    ok/diverged/error. Never raises (a run that raises is its error text), so one bad run cannot lose
    a study."""
    started = time.monotonic()
    try:
        args = run_arguments(row)
        if row.get(MOTOR_CHAIN) is not None:
            args['plant'] = args['plant'].replace(motor_chain=bool(row[MOTOR_CHAIN]))
        res = run(**args, feedforward_hold=row.get(FEEDFORWARD_HOLD) or 'mean')
    except Exception as exc:  # the run is a result with its error, like sweep.run_row's
        return {'status': 'error', 'error': f'{type(exc).__name__}: {exc}', 'controller': row.get('controller')}
    m = dict(res.metrics)
    last = res.series['t'] >= res.series['t'][-1] - 1.0
    # per axis: the two axes learn apart (x can sit at a clamp while y moves), an average hides it
    m['gains'] = res.series['gains'][last].mean(axis=0).tolist()
    m['nn_on'] = bool(res.series['nn_active'][-1].all()) if row['controller'] == 'aflnn' else False
    m['status'] = 'diverged' if m.get('diverged') else 'ok'
    m['wall_time_s'] = round(time.monotonic() - started, 3)
    return m


# ----------------------------------------------------------------------------- the study's runs
def spec(scenarios, controllers, profile='ideal', sets=None, plant_set=None, set_x=None, set_y=None, **more) -> dict:
    """A sweep spec (a dict, as YAML would load it). `sets`, `set_x`, `set_y` (one axis's, over
    `sets`) and `plant_set` are single values, each made a one-value axis here (a list value, e.g.
    pretrain.gains, would otherwise be read as an axis of its elements)."""
    doc: dict[str, Any] = {'scenarios': list(scenarios), 'controllers': list(controllers), 'profiles': [profile]}
    for name, values in (('set', sets), ('set_x', set_x), ('set_y', set_y)):
        if values:
            doc[name] = {k: [v] for k, v in values.items()}
    if plant_set:
        doc['plant_set'] = {k: [v] for k, v in plant_set.items()}
    doc.update(more)
    return doc


_DEFAULTS = AxisConfig().to_flat()


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def run_key(row: Mapping[str, Any]) -> str:
    """What a run is, whichever spec named it: the row's values without the unset axes and without
    `set` values equal to the defaults (the same AxisConfig), so that a run several sections need
    (the AFL circle, the defaults) runs once."""
    kept = {
        k: v
        for k, v in row.items()
        if k not in ('row', 'run_id')
        and v is not None
        and not (k.startswith('set.') and _same(v, _DEFAULTS[k.split('.', 1)[1]]))
    }
    return json.dumps(kept, sort_keys=True)


class Runs:
    """The runs of one spec (or one task), in the spec's order; their results once the study ran."""

    def __init__(self, study: Study, keys: list[str]) -> None:
        self.study, self.keys = study, keys

    @property
    def all(self) -> list[dict]:
        return [self.study.results[k] for k in self.keys]

    @property
    def one(self) -> dict:
        (result,) = self.all
        return result


class Study:
    """Every run the chosen sections name, each distinct run once."""

    def __init__(self) -> None:
        self.tasks: dict[str, tuple[Callable, tuple]] = {}
        self.results: dict[str, dict] = {}
        self.requested = 0

    def runs(self, doc: Mapping[str, Any], extra: Mapping[str, Any] | None = None) -> Runs:
        """The runner runs of a spec (checked and expanded by sweep_spec); `extra` keys go into every
        row (run_task's own, e.g. MOTOR_CHAIN)."""
        keys = []
        for row in expand(parse_spec(doc)):
            row.update(extra or {})
            key = run_key(row)
            self.tasks.setdefault(key, (run_task, (row,)))
            keys.append(key)
        self.requested += len(keys)
        return Runs(self, keys)

    def call(self, fn: Callable, *args: Any) -> Runs:
        """One task of a function of this module (pure in its JSON-able arguments)."""
        key = json.dumps([fn.__name__, args], sort_keys=True)
        self.tasks.setdefault(key, (fn, args))
        self.requested += 1
        return Runs(self, [key])

    def execute(self, client, quiet: bool = False) -> None:
        """Every task on the Dask client; results kept as they come back (the order does not matter)."""
        from distributed import as_completed

        todo = {k: t for k, t in self.tasks.items() if k not in self.results}
        futures = {
            client.submit(fn, *args, key=f'reproduce-{hashlib.sha256(k.encode()).hexdigest()[:16]}', pure=False): k
            for k, (fn, args) in todo.items()
        }
        progress = Progress(len(futures), quiet=quiet)
        try:
            for future in as_completed(futures):
                try:
                    result = future.result()
                except Exception as exc:  # KilledWorker and the like: the run is an error result
                    result = {'status': 'error', 'error': f'{type(exc).__name__}: {exc}'}
                future.release()
                self.results[futures[future]] = result
                progress.step(result)
        finally:
            progress.close()


# ----------------------------------------------------------------------------- tables
def mm(v):
    return '—' if v is None or (isinstance(v, float) and not math.isfinite(v)) else f'{1e3 * v:.2f}'


def ratio(a, b):
    return '—' if not a or not b else f'{a / b:.1f}×'


def status(m):
    if m.get('status') == 'error':
        return 'error: ' + m.get('error', '')
    if m.get('diverged'):
        return 'left the plate'
    if m.get('nn_on') is False and m.get('controller') == 'aflnn':
        return 'NN shut off (divergence guard)'
    return ''


def table(header, rows):
    print('| ' + ' | '.join(header) + ' |')
    print('|' + '---|' * len(header))
    for r in rows:
        print('| ' + ' | '.join(str(c) for c in r) + ' |')
    print(flush=True)


def pair(p):
    return '—' if p is None else f'({p[0]:.4f}, {p[1]:.4f})'


def gains_cell(gains):
    """'x (Kp, Ki, Kd); y (Kp, Ki, Kd)' from run_task's per-axis gains."""
    if not gains:
        return '—'
    return '; '.join(f'{a} (' + ', '.join(f'{v:.3g}' for v in g) + ')' for a, g in zip('xy', gains, strict=True))


def circle_row(label, m, afl):
    return [
        label,
        mm(m.get('rms_radial_m')),
        ratio(afl['rms_radial_m'], m.get('rms_radial_m')),
        mm(m.get('rms_tracking_m')),
        ratio(afl['rms_tracking_m'], m.get('rms_tracking_m')),
        gains_cell(m.get('gains')),
        status(m),
    ]


CIRCLE_HEADER = [
    'variant',
    'RMS radial mm',
    'AFL/this',
    'RMS tracking mm',
    'AFL/this',
    'mean (Kp, Ki, Kd) of the last s, per axis',
    'note',
]

#: the three controllers of the paper table and the period section: (controller, --set keys, name)
VARIANTS: tuple[tuple[str, dict[str, Any], str], ...] = (
    ('afl', {}, 'AFL'),
    ('aflnn', {}, 'AFLNN (defaults)'),
    ('aflnn', BEST, 'AFLNN (controller_best.yaml)'),
)


# ----------------------------------------------------------------------------- sections
# Each section names its runs on the study and returns a function that prints its tables from the
# results (called once every run is back).
def section_paper(quick, study):
    ideal = [(name, study.runs(spec(['stabilize', 'circle'], [c], sets=ov))) for c, ov, name in VARIANTS]
    hw = [(name, study.runs(spec(['stabilize', 'circle-slow'], [c], 'hardware', sets=ov))) for c, ov, name in VARIANTS]

    def render():
        print('## Paper vs this project (seed 0)\n')
        rows = []
        for name, runs in ideal:
            s, c = runs.all
            rows.append(
                [
                    name,
                    mm(s.get('steady_state_error_m')),
                    mm(s.get('overshoot_m')),
                    mm(c.get('rms_radial_m')),
                    mm(c.get('rms_tracking_m')),
                ]
            )
        print(
            'Ideal profile (full model eq. 16, corrected Table 2). Paper: stabilise 1 mm (both); '
            'circle 8.4 mm (AFL) -> 0.6 mm (AFLNN).\n'
        )
        table(
            ['controller', 'stabilise error mm', 'overshoot mm', 'circle RMS radial mm', 'circle RMS tracking mm'], rows
        )
        rows = []
        for name, runs in hw:
            s, c = runs.all
            rows.append(
                [
                    name,
                    pair(s.get('final_position_m')),
                    mm(s.get('steady_state_error_m')),
                    mm(c.get('rms_radial_m')),
                    mm(c.get('mean_radial_error_m')),
                    mm(c.get('rms_tracking_m')),
                ]
            )
        print(
            'Hardware profile. Paper: AFL settles at (0.073, -0.076), AFLNN at (0.093, -0.093); '
            'circle R = 0.08, omega = 2: radius error 11.5 mm -> 7.7 mm.\n'
        )
        table(
            [
                'controller',
                'final position m (last 1 s)',
                'offset mm',
                'circle-slow RMS radial mm',
                'mean radial mm',
                'RMS tracking mm',
            ],
            rows,
        )

    return render


def fine_mm(v):
    """mm, two decimals, or three significant digits below 0.1 mm (the bound's figures)."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '—'
    return f'{1e3 * v:.3g}' if abs(v) < 1e-4 else f'{1e3 * v:.2f}'


def section_bound(quick, study):
    """The bound (controller bound: AFL + the true plant's inverse dynamics along the reference,
    averaged over each hold) beside the paper table's controllers, on the paper table's cases and
    the fast circle on the hardware profile; once with the feedforward sampled at the hold's start."""
    scenarios = ['stabilize', 'circle', 'circle-slow']
    variants = VARIANTS + (('bound', {}, 'bound'),)
    runs = [
        (name, study.runs(spec(scenarios, [c], sets=ov)), study.runs(spec(scenarios, [c], 'hardware', sets=ov)))
        for c, ov, name in variants
    ]
    sampled = study.runs(spec(['circle'], ['bound']), {FEEDFORWARD_HOLD: 'sample'})

    def render():
        print(
            "## The bound: AFL + the true plant's inverse dynamics (eq. 16) along the reference, "
            "averaged over each 10 ms hold, beside the paper table's controllers (seed 0)\n"
        )
        rows = []
        for name, ideal, hw in runs:
            s, c, cs = ideal.all
            hs, hc, hcs = hw.all
            rows.append(
                [
                    name,
                    fine_mm(s.get('steady_state_error_m')),
                    fine_mm(c.get('rms_radial_m')),
                    fine_mm(c.get('rms_tracking_m')),
                    fine_mm(cs.get('rms_tracking_m')),
                    pair(hs.get('final_position_m')),
                    mm(hs.get('steady_state_error_m')),
                    mm(hc.get('rms_tracking_m')),
                    mm(hcs.get('rms_radial_m')),
                    mm(hcs.get('rms_tracking_m')),
                ]
            )
        m = sampled.one
        rows.append(
            ["bound, feedforward sampled at the hold's start", '', fine_mm(m['rms_radial_m'])]
            + [fine_mm(m['rms_tracking_m'])]
            + [''] * 6
        )
        table(
            [
                'controller',
                'ideal: stabilise offset mm',
                'circle radial mm',
                'circle tracking mm',
                'circle-slow tracking mm',
                'hardware: stabilise final m',
                'offset mm',
                'circle tracking mm',
                'circle-slow radial mm',
                'circle-slow tracking mm',
            ],
            rows,
        )

    return render


def sensitivity_variants(quick):
    etas = (0.0, 0.3, 3.0) if quick else (0.0, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)
    variants = [(f'eta = {e}', {'nn.eta': e}) for e in etas]
    if not quick:
        variants += [(f'alpha = {a}', {'nn.momentum': a}) for a in (0.0, 0.3, 0.6, 0.9)]
        for rule in ('paper', 'classic'):
            for e in (0.3, 3.0):
                variants.append((f'momentum_rule = {rule}, eta = {e}', {'nn.momentum_rule': rule, 'nn.eta': e}))
        variants += [
            ('pretrain off', {'pretrain.enabled': False}),
            ('pretrain off, eta = 3', {'pretrain.enabled': False, 'nn.eta': 3.0}),
        ]
        variants += [
            ('jacobian eq44 (default)', {}),
            ('jacobian eq44, tau_lag = 1', {'jacobian.tau_lag': 1}),
            ('jacobian eq44, zero_dtau = zero', {'jacobian.zero_dtau': 'zero'}),
            ('jacobian constant +1', {'jacobian.mode': 'constant'}),
            ('jacobian constant +1, eta = 3', {'jacobian.mode': 'constant', 'nn.eta': 3.0}),
        ]
        for sc in ([0.01, 0.01, 0.1], [0.001, 0.001, 0.01]):
            for e in (0.3, 3.0):
                variants.append((f'input_scale = {sc}, eta = {e}', {'nn.input_scale': sc, 'nn.eta': e}))
    return variants


def section_sensitivity(quick, study):
    afl = study.runs(spec(['circle'], ['afl']))
    rows = [('AFL alone', afl), ('AFLNN defaults', study.runs(spec(['circle'], ['aflnn'])))]
    rows += [(label, study.runs(spec(['circle'], ['aflnn'], sets=ov))) for label, ov in sensitivity_variants(quick)]

    def render():
        print(
            '## Sensitivity, circle R = 0.06 m, omega = 6 rad/s, ideal profile, seed 0, AFLNN '
            '(one parameter changed from the defaults per row)\n'
        )
        table(CIRCLE_HEADER, [circle_row(label, runs.one, afl.one) for label, runs in rows])

    return render


#: eq. 44's two readings of dtau (jacobian.delta_tau) x the two momentum rules, at the paper's
#: settings (eta 0.3, alpha 0.6), then the nn reading with the printed rule at eta 0.03, alpha 0.9
def eq44_variants(quick):
    variants = [
        (f'delta_tau = {reading}, momentum_rule = {rule}', {'jacobian.delta_tau': reading, 'nn.momentum_rule': rule})
        for reading in ('total', 'nn')
        for rule in ('paper', 'classic')
    ]
    if not quick:
        variants += [
            (
                f'delta_tau = {reading}, momentum_rule = paper, eta = 0.03, alpha = 0.9',
                {'jacobian.delta_tau': reading, 'nn.momentum_rule': 'paper', 'nn.eta': 0.03, 'nn.momentum': 0.9},
            )
            for reading in ('total', 'nn')
        ]
    return variants


def section_eq44(quick, study):
    afl = study.runs(spec(['circle'], ['afl']))
    rows = [('AFL alone', afl)] + [
        (label, study.runs(spec(['circle'], ['aflnn'], sets=ov))) for label, ov in eq44_variants(quick)
    ]

    def render():
        print(
            "## Eq. 44's two readings x both momentum rules (circle R = 0.06 m, omega = 6 rad/s, ideal, "
            "seed 0; AFLNN with the paper's settings otherwise)\n"
        )
        table(CIRCLE_HEADER, [circle_row(label, runs.one, afl.one) for label, runs in rows])

    return render


def section_period(quick, study):
    periods = (0.001, 0.01) if quick else (0.001, 0.002, 0.005, 0.01)
    runs = [
        (T, [study.runs(spec(['circle'], [c], sets=ov, control_period=[T])) for c, ov, _ in VARIANTS]) for T in periods
    ]

    def render():
        print('## Control period (circle, ideal, seed 0)\n')
        rows = []
        for T, (afl, d, b) in runs:
            afl, d, b = afl.one, d.one, b.one
            rows.append(
                [
                    f'{1e3 * T:g} ms',
                    mm(afl.get('rms_radial_m')),
                    mm(afl.get('rms_tracking_m')),
                    mm(d.get('rms_radial_m')),
                    mm(d.get('rms_tracking_m')),
                    mm(b.get('rms_radial_m')),
                    mm(b.get('rms_tracking_m')) + (' (' + status(b) + ')' if status(b) else ''),
                ]
            )
        table(
            [
                'period',
                'AFL radial',
                'AFL tracking',
                'AFLNN default radial',
                'AFLNN default tracking',
                'AFLNN best radial',
                'AFLNN best tracking',
            ],
            rows,
        )

    return render


def spread(values):
    v = np.array([x for x in values if x is not None], float) * 1e3
    if v.size == 0:
        return ['—'] * 4
    return [f'{v.mean():.3f}', f'{v.std(ddof=1) if v.size > 1 else 0.0:.3f}', f'{v.min():.3f}', f'{v.max():.3f}']


def section_seeds(quick, study):
    n = 3 if quick else 10
    cases = [
        ('circle', 'ideal', 'aflnn', {}, 'AFLNN defaults'),
        ('circle', 'ideal', 'aflnn', BEST, 'AFLNN best'),
    ]
    if not quick:
        cases += [
            (scn, 'hardware', ctrl, ov, name)
            for scn in ('circle-slow', 'stabilize')
            for ctrl, ov, name in (('afl', {}, 'AFL'), ('aflnn', {}, 'AFLNN defaults'), ('aflnn', BEST, 'AFLNN best'))
        ]
    runs = [(case, study.runs(spec([case[0]], [case[2]], case[1], sets=case[3], seeds={'count': n}))) for case in cases]

    def render():
        print(
            f'## Seed spread ({n} seeds: NN initial weights per axis, and on the hardware profile the '
            f'sensor noise) -- mean, std, min, max, mm\n'
        )
        rows = []
        for (scn, prof, _, _, name), seeds in runs:
            ms = seeds.all
            div = sum(bool(m.get('diverged')) for m in ms)
            if scn == 'stabilize':
                rows.append(
                    [scn, prof, name, 'offset |mean p - p_d|']
                    + spread([m.get('steady_state_error_m') for m in ms])
                    + [div]
                )
            else:
                rows.append([scn, prof, name, 'RMS radial'] + spread([m.get('rms_radial_m') for m in ms]) + [div])
                rows.append([scn, prof, name, 'RMS tracking'] + spread([m.get('rms_tracking_m') for m in ms]) + [div])
        table(['scenario', 'profile', 'controller', 'metric', 'mean', 'std', 'min', 'max', 'diverged'], rows)

    return render


# ----------------------------------------------------------------------------- model ablation
def _model_accel(model, P, m_b, r):
    """q'' function for a plant variant. 'full' = eq. 16 (the simulator's kernel); the others are
    per-axis ball-on-beam models cut out of eq. 16 (the other axis's state set to zero, i.e. no
    cross-axis terms), then optionally without the x-theta coupling M_x theta = I_b/r + m_b r
    and/or without the ball's m_b r^2 in the plate inertia. Both removed = eqs. 17/18 exactly."""
    mab = plant_mod._mass_and_bias
    mr2 = m_b * r * r
    no_coupling = model in ('decoupled-no-coupling', 'eq17')
    no_r2 = model in ('decoupled-no-r2', 'eq17')

    def full(s, tx_, ty_):
        return np.array(plant_mod.accel_kernel(*s, tx_, ty_, P))

    def decoupled(s, tau_x, tau_y):
        x, y, tx, ty, dx, dy, dtx, dty = s
        ex = mab(x, 0.0, 0.0, ty, dx, 0.0, 0.0, dty, *P[:7])
        ey = mab(0.0, y, tx, 0.0, 0.0, dy, dtx, 0.0, *P[:7])
        out = []
        for mqq, mqt, mtt, hq, ht, tau in (
            (ex[0], ex[3], ex[9], ex[10], ex[13], tau_y),
            (ey[4], ey[5], ey[7], ey[11], ey[12], tau_x),
        ):
            if no_coupling:
                mqt = 0.0
            if no_r2:
                mtt = mtt - mr2
            det = mqq * mtt - mqt * mqt
            bq, bt = -hq, tau - ht
            out.append(((mtt * bq - mqt * bt) / det, (mqq * bt - mqt * bq) / det))
        (ddx, ddty), (ddy, ddtx) = out
        return np.array([ddx, ddy, ddtx, ddty])

    return full if model == 'full' else decoupled


def run_model(model, scenario, controller, overrides=None, period=0.01, dt=1e-3, seed=0):
    """The runner's loop (ideal sensing, the paper's plant) on a plant variant; the metrics dict
    (a task: its arguments are plain values, the controller's --set keys as `overrides`)."""
    started = time.monotonic()
    params = PlantParams.paper()
    P = plant_mod.param_vector(params)
    accel = _model_accel(model, P, params.m_b, params.r)
    sc = get_scenario(scenario)
    traj = scenario_trajectory(sc)
    cfg = AxisConfig.from_mapping(overrides or {})
    laws = {
        a: AxisController(axis=a, mode=controller, config=cfg, design=PlantParams.paper(), seed=axis_seed(seed, a))
        for a in ('x', 'y')
    }
    n_sub = int(round(period / dt))
    n = int(round(sc.duration_s / period)) + 1
    s = np.zeros(8)
    t_s, pos, ref_s = np.zeros(n), np.zeros((n, 2)), np.zeros((n, 2))

    def f(state, tx_, ty_):
        return np.concatenate([state[4:], accel(state, tx_, ty_)])

    for k in range(n):
        t = k * period
        ref = traj.sample(t)
        t_s[k], pos[k], ref_s[k] = t, s[:2], ref[:, 0]
        if not np.all(np.isfinite(s)) or np.any(np.abs(s[:2]) > 1.0):
            t_s, pos, ref_s = t_s[: k + 1], pos[: k + 1], ref_s[: k + 1]
            break
        ox = laws['x'].update(t, s[0], s[4], s[3], s[7], ref[0])
        oy = laws['y'].update(t, s[1], s[5], s[2], s[6], ref[1])
        tx_, ty_ = oy.tau, ox.tau
        if k == n - 1:
            break
        for _ in range(n_sub):
            k1 = f(s, tx_, ty_)
            k2 = f(s + 0.5 * dt * k1, tx_, ty_)
            k3 = f(s + 0.5 * dt * k2, tx_, ty_)
            k4 = f(s + dt * k3, tx_, ty_)
            s = s + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    m = compute_metrics(
        t_s, pos, ref_s, sc.metric_kind, sc.steady_state_from_s, radius_m=sc.trajectory_params.get('radius')
    )
    return {**m, 'status': 'ok', 'wall_time_s': round(time.monotonic() - started, 3)}


def _eq17_check() -> float:
    """Max relative difference of the eq17 variant from ballplate_sim.simplified at random states."""
    p = PlantParams.paper()
    acc = _model_accel('eq17', plant_mod.param_vector(p), p.m_b, p.r)
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(50):
        q = rng.uniform([-0.1, -0.1, -0.3, -0.3], [0.1, 0.1, 0.3, 0.3])
        qd = rng.uniform(-1, 1, 4)
        tau = rng.uniform(-0.3, 0.3, 2)
        a = acc(np.concatenate([q, qd]), tau[0], tau[1])
        b = simplified_accelerations(q, qd, tau, p)
        worst = max(worst, float(np.max(np.abs(a - b) / (1 + np.abs(b)))))
    return worst


ABLATION_MODELS = [
    ('full', 'full model eq. 16 (the simulator)'),
    ('decoupled', 'per-axis, no cross-axis terms (keeps I_b/r + m_b r and m_b r^2)'),
    ('decoupled-no-r2', 'per-axis, without m_b r^2 (keeps the coupling)'),
    ('decoupled-no-coupling', 'per-axis, without the coupling I_b/r + m_b r (keeps m_b r^2)'),
    ('eq17', 'per-axis, without both = eqs. 17/18 = the design model'),
]


def section_ablation(quick, study):
    runner = study.runs(spec(['circle'], ['afl']))
    runs = []
    for key, label in ABLATION_MODELS:
        cells = [study.call(run_model, key, 'circle', 'afl')]
        if not quick:
            cells += [
                study.call(run_model, key, 'circle', 'aflnn'),
                study.call(run_model, key, 'circle', 'aflnn', BEST),
            ]
        runs.append((label, cells))
    fast = None if quick else study.call(run_model, 'eq17', 'circle', 'afl', None, 0.001)

    def render():
        print(
            '## Why AFL alone errs on the fast circle: plants with terms of eq. 16 removed '
            '(design model = eqs. 17/18 throughout; ideal sensing; seed 0)\n'
        )
        worst = _eq17_check()
        mine = runs[0][1][0].one  # the 'full' model, AFL
        diff = abs(mine['rms_tracking_m'] - runner.one['rms_tracking_m'])
        print(
            f'Checks: eq17 variant vs ballplate_sim.simplified, max rel. diff over 50 random states = '
            f'{worst:.1e}; this loop on the full model vs the runner, |delta RMS tracking| = {diff:.1e} m.\n'
        )
        if worst > 1e-9 or diff > 1e-9:
            raise SystemExit('model ablation self-check failed')
        rows = []
        for label, cells in runs:
            a = cells[0].one
            row = [label, mm(a['rms_radial_m']), mm(a['mean_radial_error_m']), mm(a['rms_tracking_m'])]
            if not quick:
                d, b = cells[1].one, cells[2].one
                row += [mm(d['rms_radial_m']), mm(d['rms_tracking_m']), mm(b['rms_radial_m']), mm(b['rms_tracking_m'])]
            rows.append(row)
        if fast is not None:
            a = fast.one
            rows.append(
                [
                    'eqs. 17/18, control period 1 ms',
                    mm(a['rms_radial_m']),
                    mm(a['mean_radial_error_m']),
                    mm(a['rms_tracking_m']),
                    '',
                    '',
                    '',
                    '',
                ]
            )
        head = ['plant', 'AFL radial', 'AFL mean radial', 'AFL tracking']
        if not quick:
            head += ['AFLNN radial', 'AFLNN tracking', 'best radial', 'best tracking']
        table(head, rows)

    return render


# ----------------------------------------------------------------------------- best-variant search
def search_variants(quick):
    kds = (0.3, 0.5) if quick else (0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 1.2)
    kps = (0.0, 1.0)
    learn = [('eta 0 (fixed PID)', {'nn.eta': 0.0}), ('eta 0.3', {'nn.eta': 0.3})]
    if not quick:
        learn += [
            ('eta 1, input_scale [0.01, 0.01, 0.1]', {'nn.eta': 1.0, 'nn.input_scale': [0.01, 0.01, 0.1]}),
            (
                'eta 1, input_scale, jacobian constant',
                {'nn.eta': 1.0, 'nn.input_scale': [0.01, 0.01, 0.1], 'jacobian.mode': 'constant'},
            ),
        ]
    return [
        (f'(Kp, Ki, Kd)0 = ({kp}, 1, {kd}), {lname}', {**lov, 'pretrain.gains': [kp, 1.0, kd]}, None, None)
        for kp in kps
        for kd in kds
        for lname, lov in learn
    ] + per_axis_variants(quick)


def per_axis_variants(quick):
    """Fixed PIDs (eta 0) whose start gains differ between the axes: (0, 1, Kd_x) on x, (0, 1, Kd_y)
    on y (the equal pairs are rows of the grid above). Entries: label, both axes' keys, x's, y's."""
    kds = (0.3, 0.8) if quick else (0.2, 0.5, 0.8, 1.2)
    return [
        (
            f'x (0, 1, {kx}), y (0, 1, {ky}), eta 0 (fixed PID)',
            {'nn.eta': 0.0},
            {'pretrain.gains': [0.0, 1.0, kx]},
            {'pretrain.gains': [0.0, 1.0, ky]},
        )
        for kx in kds
        for ky in kds
        if kx != ky
    ]


def section_search(quick, study):
    afl = study.runs(spec(['circle'], ['afl']))
    runs = [
        (label, study.runs(spec(['circle'], ['aflnn'], sets=ov, set_x=ox, set_y=oy)))
        for label, ov, ox, oy in search_variants(quick)
    ]

    def render():
        print(
            '## Search for the best AFLNN variant (circle, ideal, seed 0; the same start gains on both '
            'axes, and fixed PIDs with per-axis start gains); top 12 by RMS radial, then top 6 by RMS tracking\n'
        )
        rows = []
        for label, variant in runs:
            m = variant.one
            if m.get('diverged') or status(m):
                rows.append((math.inf, math.inf, label, m))
            else:
                rows.append((m['rms_radial_m'], m['rms_tracking_m'], label, m))
        ok = [r for r in rows if math.isfinite(r[0])]
        print(f'{len(rows)} variants, {len(rows) - len(ok)} left the plate or shut the NN off.\n')
        table(CIRCLE_HEADER, [circle_row(r[2], r[3], afl.one) for r in sorted(ok, key=lambda r: r[0])[:12]])
        table(CIRCLE_HEADER, [circle_row(r[2], r[3], afl.one) for r in sorted(ok, key=lambda r: r[1])[:6]])
        per_axis = {label for label, *_ in per_axis_variants(quick)}
        print('Fixed PIDs with per-axis start gains (all, by RMS radial):\n')
        table(
            CIRCLE_HEADER,
            [circle_row(r[2], r[3], afl.one) for r in sorted(rows, key=lambda r: r[0]) if r[2] in per_axis],
        )

    return render


# ----------------------------------------------------------------------------- hardware profile
HW_EFFECTS = [
    ('levelling offset', dict(level_offset_x=0.0, level_offset_y=0.0)),
    ('rolling resistance', dict(rolling_resistance=0.0)),
    ('joint Coulomb friction', dict(joint_coulomb_friction=0.0)),
    ('joint viscous friction', dict(joint_viscous_friction=0.0)),
    ('actuator lag', dict(actuator_time_constant=0.0)),
    ('motor chain (quantisation, eq. 53)', dict(motor_chain=False)),
    ('measurement delay', dict(measurement_delay=0.0)),
    ('measurement noise', dict(ball_position_noise_std=0.0, ball_velocity_noise_std=0.0)),
]


def section_hardware(quick, study):
    effects = HW_EFFECTS[:2] if quick else HW_EFFECTS
    runs = []
    for label, off in [('all effects (plant_hardware.yaml)', {})] + [(f'without {n}', o) for n, o in effects]:
        values = {k: v for k, v in off.items() if k != 'motor_chain'}
        extra = {MOTOR_CHAIN: off['motor_chain']} if 'motor_chain' in off else None
        doc = spec(['stabilize', 'circle-slow'], ['afl', 'aflnn'], 'hardware', plant_set=values)
        runs.append((label, study.runs(doc, extra)))
    durations = (
        []
        if quick
        else [
            (dur, study.runs(spec(['stabilize'], ['afl', 'aflnn'], 'hardware', duration=dur)))
            for dur in (10.0, 20.0, 40.0)
        ]
    )

    def render():
        print('## Hardware profile: each effect switched off in turn (seed 0)\n')
        rows = []
        for label, cells in runs:
            sa, sn, ca, cn = cells.all
            rows.append(
                [
                    label,
                    pair(sa.get('final_position_m')),
                    pair(sn.get('final_position_m')),
                    mm(ca.get('rms_radial_m')),
                    mm(cn.get('rms_radial_m')),
                    mm(ca.get('rms_tracking_m')),
                    mm(cn.get('rms_tracking_m')),
                ]
            )
        table(
            [
                'hardware plant',
                'AFL final (x, y) m',
                'AFLNN final (x, y) m',
                'circle-slow AFL radial mm',
                'AFLNN radial mm',
                'AFL tracking mm',
                'AFLNN tracking mm',
            ],
            rows,
        )
        if durations:
            print('Stabilise, final position vs run length (seed 0, all effects):\n')
            rows = []
            for dur, cells in durations:
                sa, sn = cells.all
                rows.append(
                    [
                        f'{dur:g} s',
                        str(np.round(sa['final_position_m'], 4).tolist()),
                        str(np.round(sn['final_position_m'], 4).tolist()),
                    ]
                )
            table(['duration', 'AFL final', 'AFLNN final'], rows)

    return render


SECTIONS = {
    'paper': section_paper,
    'bound': section_bound,
    'sensitivity': section_sensitivity,
    'eq44': section_eq44,
    'period': section_period,
    'seeds': section_seeds,
    'ablation': section_ablation,
    'search': section_search,
    'hardware': section_hardware,
}


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f'{value} must be >= 1')
    return value


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or '').split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='reduced study (< 1 min)')
    ap.add_argument('--section', nargs='+', choices=sorted(SECTIONS), help='run only these sections')
    ap.add_argument('--workers', type=_positive_int, help='local cluster size (default: one per core)')
    ap.add_argument('--scheduler', help='a running Dask scheduler, e.g. tcp://HOST:8786 (default: a local cluster)')
    ap.add_argument('--quiet', action='store_true', help='no progress on stderr')
    args = ap.parse_args(argv)
    if args.scheduler and args.workers is not None:
        ap.error('--workers sizes the local cluster; with --scheduler the cluster has its own workers')
    started = time.monotonic()
    study = Study()
    names = args.section or list(SECTIONS)
    renders = []
    for name in names:
        before = study.requested
        renders.append((name, SECTIONS[name](args.quick, study), study.requested - before))
    client, cluster, engine = connect(args.scheduler, args.workers or os.cpu_count() or 1)
    if not args.quiet:
        print(f'reproduce: {len(study.tasks)} runs ({study.requested} named), {engine}', file=sys.stderr, flush=True)
    try:
        study.execute(client, quiet=args.quiet)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    ran = time.monotonic() - started
    failed = [r for r in study.results.values() if r.get('status') == 'error']
    for r in failed:
        print(f'error: a run raised: {r["error"]}', file=sys.stderr)
    print(
        'Best variant (controller_best.yaml) as runner options: '
        + ' '.join(f'--set {k}={v!r}'.replace("'", '') for k, v in BEST.items())
        + '\n'
    )
    for name, render, count in renders:
        render()
        print(f'_(section {name}: {count} runs)_\n')
    where = engine.split(', dashboard')[0]
    print(f'_({len(study.tasks)} distinct runs of the {study.requested} named, on {where}: {ran:.0f} s)_\n', flush=True)
    busy = sum(r.get('wall_time_s') or 0.0 for r in study.results.values())
    total = time.monotonic() - started
    print(f"_(total {total:.0f} s; the runs' own wall times add up to {busy:.0f} s)_", file=sys.stderr)
    return 1 if failed else 0


if __name__ == '__main__':
    raise SystemExit(main())
