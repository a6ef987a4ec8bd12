"""Reproduction study: every number of docs/reproduction.md.

    python bench/reproduce.py            # full study (~3-5 min on the shared 2-core machine)
    python bench/reproduce.py --quick    # paper table + a few sensitivity rows + 3 seeds (< 1 min)
    python bench/reproduce.py --section paper ablation ...   # selected sections

Sections: paper, sensitivity, period, seeds, ablation, search, hardware.
Every closed-loop run goes through ballplate_bringup.experiment.run (the headless runner) except the
model ablation, which needs plants the simulator does not offer (terms of eq. 16 switched off):
that section runs the same loop (measure at t_k, both AxisControllers, zero-order hold, RK4 at
1 ms) on its own models and first checks that its loop on the full model gives the runner's
numbers to 1e-9 m.

Prints markdown tables (the doc pastes them). All runs are deterministic for a seed.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from ballplate_bringup.experiment import run
from ballplate_common.metrics import compute_metrics
from ballplate_common.params import PlantParams
from ballplate_common.scenarios import axis_seed, get_scenario
from ballplate_control.axis_controller import AxisConfig, AxisController
from ballplate_sim import plant as plant_mod
from ballplate_sim.simplified import simplified_accelerations

REPO = Path(__file__).resolve().parents[1]
BEST_YAML = REPO / 'ballplate_ws/src/ballplate_control/ballplate_control/config/controller_best.yaml'
HARDWARE = PlantParams.named('hardware')


def best_config() -> AxisConfig:
    return AxisConfig.from_yaml(BEST_YAML)


def best_overrides() -> dict:
    """The keys in which controller_best.yaml differs from the defaults (for --set)."""
    default, best = AxisConfig().to_flat(), best_config().to_flat()
    return {k: v for k, v in best.items() if v != default[k]}


# ----------------------------------------------------------------------------- one run
def one(
    scenario='circle',
    controller='aflnn',
    profile='ideal',
    seed=0,
    period=0.01,
    plant=None,
    overrides=None,
    config=None,
    **scenario_overrides,
):
    """Metrics of one headless run (dict), plus the mean gains of the last second."""
    sc = get_scenario(scenario)
    if scenario_overrides:
        sc = sc.with_overrides(**scenario_overrides)
    cfg = config if config is not None else AxisConfig()
    if overrides:
        cfg = cfg.replace(**overrides)
    try:
        res = run(sc, controller, profile, seed, period, plant=plant, config=cfg)
    except ValueError as exc:  # runner: metrics of a run that left the plate before the window
        return {'diverged': True, 'error': str(exc)}
    m = dict(res.metrics)
    last = res.series['t'] >= res.series['t'][-1] - 1.0
    m['gains'] = res.series['gains'][last].mean(axis=(0, 1)).tolist()
    m['nn_on'] = bool(res.series['nn_active'][-1].all()) if controller == 'aflnn' else False
    return m


def mm(v):
    return '—' if v is None or (isinstance(v, float) and not math.isfinite(v)) else f'{1e3 * v:.2f}'


def ratio(a, b):
    return '—' if not a or not b else f'{a / b:.1f}×'


def status(m):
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


def circle_row(label, m, afl):
    g = m.get('gains') or [float('nan')] * 3
    return [
        label,
        mm(m.get('rms_radial_m')),
        ratio(afl['rms_radial_m'], m.get('rms_radial_m')),
        mm(m.get('rms_tracking_m')),
        ratio(afl['rms_tracking_m'], m.get('rms_tracking_m')),
        '(' + ', '.join(f'{v:.3g}' for v in g) + ')',
        status(m),
    ]


CIRCLE_HEADER = [
    'variant',
    'RMS radial mm',
    'AFL/this',
    'RMS tracking mm',
    'AFL/this',
    'mean (Kp, Ki, Kd) last s',
    'note',
]


# ----------------------------------------------------------------------------- sections
def section_paper(quick):
    print('## Paper vs this project (seed 0)\n')
    best = best_config()
    rows = []
    for ctrl, cfg, name in (
        ('afl', None, 'AFL'),
        ('aflnn', None, 'AFLNN (defaults)'),
        ('aflnn', best, 'AFLNN (controller_best.yaml)'),
    ):
        s = one('stabilize', ctrl, config=cfg)
        c = one('circle', ctrl, config=cfg)
        rows.append(
            [name, mm(s['steady_state_error_m']), mm(s['overshoot_m']), mm(c['rms_radial_m']), mm(c['rms_tracking_m'])]
        )
    print(
        'Ideal profile (full model eq. 16, corrected Table 2). Paper: stabilise 1 mm (both); '
        'circle 8.4 mm (AFL) -> 0.6 mm (AFLNN).\n'
    )
    table(['controller', 'stabilise error mm', 'overshoot mm', 'circle RMS radial mm', 'circle RMS tracking mm'], rows)
    rows = []
    for ctrl, cfg, name in (
        ('afl', None, 'AFL'),
        ('aflnn', None, 'AFLNN (defaults)'),
        ('aflnn', best, 'AFLNN (controller_best.yaml)'),
    ):
        s = one('stabilize', ctrl, 'hardware', config=cfg)
        c = one('circle-slow', ctrl, 'hardware', config=cfg)
        fp = s['final_position_m']
        rows.append(
            [
                name,
                f'({fp[0]:.4f}, {fp[1]:.4f})',
                mm(s['steady_state_error_m']),
                mm(c['rms_radial_m']),
                mm(c['mean_radial_error_m']),
                mm(c['rms_tracking_m']),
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


def section_sensitivity(quick):
    print(
        '## Sensitivity, circle R = 0.06 m, omega = 6 rad/s, ideal profile, seed 0, AFLNN '
        '(one parameter changed from the defaults per row)\n'
    )
    afl = one('circle', 'afl')
    rows = [circle_row('AFL alone', afl, afl), circle_row('AFLNN defaults', one(), afl)]
    variants = []
    etas = (0.0, 0.3, 3.0) if quick else (0.0, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)
    variants += [(f'eta = {e}', {'nn.eta': e}) for e in etas]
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
    for label, ov in variants:
        rows.append(circle_row(label, one(overrides=ov), afl))
    table(CIRCLE_HEADER, rows)


def section_period(quick):
    print('## Control period (circle, ideal, seed 0)\n')
    periods = (0.001, 0.01) if quick else (0.001, 0.002, 0.005, 0.01)
    rows = []
    for T in periods:
        afl = one('circle', 'afl', period=T)
        d = one('circle', 'aflnn', period=T)
        b = one('circle', 'aflnn', period=T, config=best_config())
        rows.append(
            [
                f'{1e3 * T:g} ms',
                mm(afl['rms_radial_m']),
                mm(afl['rms_tracking_m']),
                mm(d['rms_radial_m']),
                mm(d['rms_tracking_m']),
                mm(b['rms_radial_m']),
                mm(b['rms_tracking_m']) + (' (' + status(b) + ')' if status(b) else ''),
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


def spread(values):
    v = np.array([x for x in values if x is not None], float) * 1e3
    if v.size == 0:
        return ['—'] * 4
    return [f'{v.mean():.3f}', f'{v.std(ddof=1) if v.size > 1 else 0.0:.3f}', f'{v.min():.3f}', f'{v.max():.3f}']


def section_seeds(quick):
    seeds = range(3) if quick else range(10)
    n = len(seeds)
    print(
        f'## Seed spread ({n} seeds: NN initial weights per axis, and on the hardware profile the '
        f'sensor noise) -- mean, std, min, max, mm\n'
    )
    rows = []
    cases = [
        ('circle', 'ideal', 'aflnn', None, 'AFLNN defaults'),
        ('circle', 'ideal', 'aflnn', best_config(), 'AFLNN best'),
    ]
    if not quick:
        cases += [
            ('circle-slow', 'hardware', 'afl', None, 'AFL'),
            ('circle-slow', 'hardware', 'aflnn', None, 'AFLNN defaults'),
            ('circle-slow', 'hardware', 'aflnn', best_config(), 'AFLNN best'),
            ('stabilize', 'hardware', 'afl', None, 'AFL'),
            ('stabilize', 'hardware', 'aflnn', None, 'AFLNN defaults'),
            ('stabilize', 'hardware', 'aflnn', best_config(), 'AFLNN best'),
        ]
    for scn, prof, ctrl, cfg, name in cases:
        ms = [one(scn, ctrl, prof, seed=s, config=cfg) for s in seeds]
        div = sum(bool(m.get('diverged')) for m in ms)
        if scn == 'stabilize':
            rows.append(
                [scn, prof, name, 'offset |mean p - p_d|'] + spread([m.get('steady_state_error_m') for m in ms]) + [div]
            )
        else:
            rows.append([scn, prof, name, 'RMS radial'] + spread([m.get('rms_radial_m') for m in ms]) + [div])
            rows.append([scn, prof, name, 'RMS tracking'] + spread([m.get('rms_tracking_m') for m in ms]) + [div])
    table(['scenario', 'profile', 'controller', 'metric', 'mean', 'std', 'min', 'max', 'diverged'], rows)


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


def run_model(model, scenario, controller, config=None, period=0.01, dt=1e-3, seed=0, params=None):
    """The runner's loop (ideal sensing) on a plant variant; returns the metrics dict."""
    params = params or PlantParams.paper()
    P = plant_mod.param_vector(params)
    accel = _model_accel(model, P, params.m_b, params.r)
    sc = get_scenario(scenario)
    traj = sc.make_trajectory()
    cfg = config or AxisConfig()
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
    return compute_metrics(
        t_s, pos, ref_s, sc.metric_kind, sc.steady_state_from_s, radius_m=sc.trajectory_params.get('radius')
    )


def _check_models():
    """eq17 variant = ballplate_sim.simplified at random states; 'full' loop = the runner."""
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
    ref = one('circle', 'afl')
    mine = run_model('full', 'circle', 'afl')
    diff = abs(mine['rms_tracking_m'] - ref['rms_tracking_m'])
    print(
        f'Checks: eq17 variant vs ballplate_sim.simplified, max rel. diff over 50 random states = '
        f'{worst:.1e}; this loop on the full model vs the runner, |delta RMS tracking| = {diff:.1e} m.\n'
    )
    if worst > 1e-9 or diff > 1e-9:
        raise SystemExit('model ablation self-check failed')


def section_ablation(quick):
    print(
        '## Why AFL alone errs on the fast circle: plants with terms of eq. 16 removed '
        '(design model = eqs. 17/18 throughout; ideal sensing; seed 0)\n'
    )
    _check_models()
    models = [
        ('full', 'full model eq. 16 (the simulator)'),
        ('decoupled', 'per-axis, no cross-axis terms (keeps I_b/r + m_b r and m_b r^2)'),
        ('decoupled-no-r2', 'per-axis, without m_b r^2 (keeps the coupling)'),
        ('decoupled-no-coupling', 'per-axis, without the coupling I_b/r + m_b r (keeps m_b r^2)'),
        ('eq17', 'per-axis, without both = eqs. 17/18 = the design model'),
    ]
    rows = []
    best = best_config()
    for key, label in models:
        a = run_model(key, 'circle', 'afl')
        row = [label, mm(a['rms_radial_m']), mm(a['mean_radial_error_m']), mm(a['rms_tracking_m'])]
        if not quick:
            d = run_model(key, 'circle', 'aflnn')
            b = run_model(key, 'circle', 'aflnn', config=best)
            row += [mm(d['rms_radial_m']), mm(d['rms_tracking_m']), mm(b['rms_radial_m']), mm(b['rms_tracking_m'])]
        rows.append(row)
    if not quick:
        a = run_model('eq17', 'circle', 'afl', period=0.001)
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


# ----------------------------------------------------------------------------- best-variant search
def section_search(quick):
    print(
        '## Search for the best AFLNN variant (circle, ideal, seed 0); top 12 by RMS radial, '
        'then top 6 by RMS tracking\n'
    )
    afl = one('circle', 'afl')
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
    rows = []
    for kp in kps:
        for kd in kds:
            for lname, lov in learn:
                ov = dict(lov)
                ov['pretrain.gains'] = [kp, 1.0, kd]
                m = one(overrides=ov)
                if m.get('diverged') or status(m):
                    rows.append((math.inf, math.inf, f'(Kp, Ki, Kd)0 = ({kp}, 1, {kd}), {lname}', m))
                else:
                    rows.append(
                        (m['rms_radial_m'], m['rms_tracking_m'], f'(Kp, Ki, Kd)0 = ({kp}, 1, {kd}), {lname}', m)
                    )
    ok = [r for r in rows if math.isfinite(r[0])]
    print(f'{len(rows)} variants, {len(rows) - len(ok)} left the plate or shut the NN off.\n')
    table(CIRCLE_HEADER, [circle_row(r[2], r[3], afl) for r in sorted(ok, key=lambda r: r[0])[:12]])
    table(CIRCLE_HEADER, [circle_row(r[2], r[3], afl) for r in sorted(ok, key=lambda r: r[1])[:6]])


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


def section_hardware(quick):
    print('## Hardware profile: each effect switched off in turn (seed 0)\n')
    effects = HW_EFFECTS[:2] if quick else HW_EFFECTS
    rows = []
    for label, off in [('all effects (plant_hardware.yaml)', {})] + [(f'without {n}', o) for n, o in effects]:
        p = HARDWARE.replace(**off)
        sa = one('stabilize', 'afl', 'hardware', plant=p)
        sn = one('stabilize', 'aflnn', 'hardware', plant=p)
        ca = one('circle-slow', 'afl', 'hardware', plant=p)
        cn = one('circle-slow', 'aflnn', 'hardware', plant=p)
        fa, fn = sa['final_position_m'], sn['final_position_m']
        rows.append(
            [
                label,
                f'({fa[0]:.4f}, {fa[1]:.4f})',
                f'({fn[0]:.4f}, {fn[1]:.4f})',
                mm(ca['rms_radial_m']),
                mm(cn['rms_radial_m']),
                mm(ca['rms_tracking_m']),
                mm(cn['rms_tracking_m']),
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
    if not quick:
        print('Stabilise, final position vs run length (seed 0, all effects):\n')
        rows = []
        for dur in (10.0, 20.0, 40.0):
            sa = one('stabilize', 'afl', 'hardware', duration_s=dur)
            sn = one('stabilize', 'aflnn', 'hardware', duration_s=dur)
            rows.append(
                [
                    f'{dur:g} s',
                    str(np.round(sa['final_position_m'], 4).tolist()),
                    str(np.round(sn['final_position_m'], 4).tolist()),
                ]
            )
        table(['duration', 'AFL final', 'AFLNN final'], rows)


SECTIONS = {
    'paper': section_paper,
    'sensitivity': section_sensitivity,
    'period': section_period,
    'seeds': section_seeds,
    'ablation': section_ablation,
    'search': section_search,
    'hardware': section_hardware,
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='reduced study (< 1 min)')
    ap.add_argument('--section', nargs='+', choices=sorted(SECTIONS), help='run only these sections')
    args = ap.parse_args(argv)
    started = time.monotonic()
    print(
        'Best variant (controller_best.yaml) as runner options: '
        + ' '.join(f'--set {k}={v!r}'.replace("'", '') for k, v in best_overrides().items())
        + '\n'
    )
    for name in args.section or list(SECTIONS):
        t0 = time.monotonic()
        SECTIONS[name](args.quick)
        print(f'_(section {name}: {time.monotonic() - t0:.0f} s)_\n', flush=True)
    print(f'_(total {time.monotonic() - started:.0f} s)_', file=sys.stderr)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
