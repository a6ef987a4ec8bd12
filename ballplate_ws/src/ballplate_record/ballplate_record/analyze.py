"""Offline analysis of a recorded run: metrics JSON and figures in the style of Figs. 6-8.

    python -m ballplate_record.analyze BAG [--scenario stabilize|circle|circle-slow]
                                           [--out DIR] [--json] [--steady-from S]
                                           [--target X Y] [--radius R] [--no-figures]

Metrics are ``ballplate_common.metrics.compute_metrics`` on the recorded ball/state (header
stamps, relative to the first sample that has a reference) against the reference interpolated at
those instants, so the keys equal the headless runner's; plus ``scenario``, ``controller``,
``profile``, ``seed`` from the bag's 'ballplate' metadata record when present, ``bag``,
``truncated``, ``missing_topics``, ``start_time_ns`` (t = 0 on the file's clock), ``figures`` and, when the bag has ground truth,
``ground_truth`` (the same metrics on ``ground_truth/ball/state``).

The scenario comes from --scenario, else the metadata, else the reference (constant: stabilize,
moving: circle). A stabilize run without reference topics needs --target (or metadata 'target'
as 'x,y'). With --json the last line of stdout is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ballplate_common import metrics as M
from ballplate_common.interfaces import (TOPIC_BALL_STATE, TOPIC_EFFORT_COMMAND, TOPIC_GROUND_TRUTH,
                                         TOPIC_JOINT_STATES)

from .bag import TOPIC_INTERNALS, TOPIC_REFERENCE, BagError, RunData, Series, load_run

SCENARIOS = ('stabilize', 'circle', 'circle-slow')
METADATA_KEYS = ('scenario', 'controller', 'profile', 'seed')


def scenario_kind(scenario: str) -> str:
    return scenario if scenario in M.KINDS else 'trajectory'


def reference_at(run: RunData, t: np.ndarray) -> np.ndarray | None:
    """(N, 2) reference position at absolute times t (linear interpolation), NaN outside."""
    refs = [run.get(TOPIC_REFERENCE[a]) for a in ('x', 'y')]
    if any(r is None or len(r) == 0 for r in refs):
        return None
    cols = []
    for ref in refs:
        order = np.argsort(ref.t, kind='stable')
        rt, rv = ref.t[order], ref['derivatives'][order, 0]
        col = np.interp(t, rt, rv)
        col[(t < rt[0]) | (t > rt[-1])] = np.nan
        cols.append(col)
    return np.column_stack(cols)


def infer_scenario(run: RunData) -> str:
    ref = run.get(TOPIC_REFERENCE['x'])
    if ref is None or len(ref) == 0:
        return 'stabilize'
    moving = np.ptp(ref['derivatives'][:, 0]) > 1e-9 or np.any(ref['derivatives'][:, 1] != 0.0)
    return 'circle' if moving else 'stabilize'


def _parse_target(text: str) -> tuple[float, float]:
    parts = [float(v) for v in str(text).replace(',', ' ').split()]
    if len(parts) != 2:
        raise ValueError(f'target {text!r} is not "x,y"')
    return parts[0], parts[1]


def analyse(run: RunData, scenario: str | None = None, *, steady_from_s: float | None = None,
            target: tuple[float, float] | None = None, radius_m: float | None = None
            ) -> tuple[dict[str, Any], dict[str, Any]]:
    """(metrics dict, aligned series for plotting)."""
    meta = run.metadata.get('ballplate', {})
    scenario = scenario or meta.get('scenario') or infer_scenario(run)
    kind = scenario_kind(scenario)
    if target is None and meta.get('target'):
        target = _parse_target(meta['target'])
    ball = run.get(TOPIC_BALL_STATE)
    if ball is None or len(ball) < 2:
        raise BagError(f'{run.path}: fewer than 2 samples on {TOPIC_BALL_STATE}; '
                       + (run.describe_missing() or 'nothing to analyse'))

    def aligned(series: Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        order = np.argsort(series.t, kind='stable')
        t, p = series.t[order], series['p'][order]
        keep = np.concatenate([[True], np.diff(t) > 0])      # drop duplicate stamps
        t, p = t[keep], p[keep]
        p_d = reference_at(run, t)
        if p_d is None:
            if target is None:
                raise BagError(f'{run.path}: no reference topics ({TOPIC_REFERENCE["x"]}, '
                               f'{TOPIC_REFERENCE["y"]}); give --target for a stabilize run')
            p_d = np.tile(np.asarray(target, dtype=float), (t.size, 1))
        ok = np.all(np.isfinite(p_d), axis=1)
        return t[ok], p[ok], p_d[ok]

    t, p, p_d = aligned(ball)
    if t.size < 2:
        raise BagError(f'{run.path}: ball/state and the reference do not overlap in time')
    t0 = float(t[0])
    context = {k: meta[k] for k in METADATA_KEYS if k in meta}
    context['scenario'] = scenario
    kwargs = dict(radius_m=radius_m) if radius_m is not None else {}
    result = M.compute_metrics(t - t0, p, p_d, kind, steady_from_s, **kwargs, **context)
    gt = run.get(TOPIC_GROUND_TRUTH)
    if gt is not None and len(gt) >= 2:
        tg, pg, pdg = aligned(gt)
        if tg.size >= 2:
            result['ground_truth'] = M.compute_metrics(tg - t0, pg, pdg, kind, steady_from_s,
                                                       **kwargs)
    result.update(bag=str(run.path), truncated=run.truncated, missing_topics=run.missing,
                  start_time_ns=run.origin_ns + round(t0 * 1e9))
    return result, {'t0': t0, 't': t - t0, 'p': p, 'p_d': p_d, 'kind': kind}


# ----------------------------------------------------------------------------- figures
def make_figures(run: RunData, aligned: dict[str, Any], out: Path, title: str) -> list[str]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    t0 = aligned['t0']
    written = []

    def save(fig, name):
        fig.suptitle(title)
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(str(path))

    # Fig. 6/7 style: x and y against the reference, and the path in the plate plane
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for i, axis in enumerate('xy'):
        axes[i].plot(aligned['t'], aligned['p_d'][:, i], 'k--', lw=1, label=f'{axis}_d')
        axes[i].plot(aligned['t'], aligned['p'][:, i], lw=1.2, label=axis)
        axes[i].set(xlabel='t [s]', ylabel=f'{axis} [m]')
        axes[i].legend(loc='upper right')
        axes[i].grid(alpha=0.3)
    axes[2].plot(aligned['p_d'][:, 0], aligned['p_d'][:, 1], 'k--', lw=1, label='reference')
    axes[2].plot(aligned['p'][:, 0], aligned['p'][:, 1], lw=1.2, label='ball')
    axes[2].set(xlabel='x [m]', ylabel='y [m]', aspect='equal')
    axes[2].legend(loc='upper right')
    axes[2].grid(alpha=0.3)
    save(fig, 'position.png')

    joints = run.get(TOPIC_JOINT_STATES)
    if joints is not None and len(joints):
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for i, name in enumerate(('theta_x', 'theta_y')):
            ax.plot(joints.t - t0, joints['theta'][:, i], lw=1, label=name)
        ax.set(xlabel='t [s]', ylabel='plate angle [rad]')
        ax.legend()
        ax.grid(alpha=0.3)
        save(fig, 'plate_angles.png')

    internals = {a: run.get(TOPIC_INTERNALS[a]) for a in 'xy'}
    if any(s is not None and len(s) for s in internals.values()):
        # Fig. 8 style: torque split and NN gains per axis
        fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
        for ax, a in zip(axes, 'xy'):
            s = internals[a]
            if s is None or not len(s):
                continue
            for key, label in (('tau', 'tau'), ('tau_afl', 'tau_AFL'), ('tau_nn', 'tau_NN')):
                ax.plot(s.t - t0, s[key], lw=1, label=label)
            ax.set(ylabel=f'{a}-ball controller [N m]')
            ax.legend(loc='upper right')
            ax.grid(alpha=0.3)
        axes[-1].set(xlabel='t [s]')
        save(fig, 'torques.png')
        fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
        for ax, a in zip(axes, 'xy'):
            s = internals[a]
            if s is None or not len(s):
                continue
            for key, label in (('kp', 'Kp'), ('ki', 'Ki'), ('kd', 'Kd')):
                ax.plot(s.t - t0, s[key], lw=1, label=label)
            ax.set(ylabel=f'{a}-ball gains')
            ax.legend(loc='upper right')
            ax.grid(alpha=0.3)
        axes[-1].set(xlabel='t [s]')
        save(fig, 'gains.png')
    else:
        commands = [k for k in run.series if k.startswith(TOPIC_EFFORT_COMMAND + ':')]
        if commands:
            fig, ax = plt.subplots(figsize=(7, 3.5))
            for key in sorted(commands):
                s = run.series[key]
                ax.plot(s.t - t0, s['effort'], lw=1, label=key.split(':', 1)[1])
            ax.set(xlabel='t [s]', ylabel='commanded torque [N m]')
            ax.legend()
            ax.grid(alpha=0.3)
            save(fig, 'torques.png')
    return written


# ----------------------------------------------------------------------------- CLI
def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f'{v:.6g}'
    if isinstance(v, list):
        return '[' + ', '.join(_fmt(x) for x in v) + ']'
    return str(v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='python -m ballplate_record.analyze',
                                 description='Metrics and figures of a recorded ballplate run.')
    ap.add_argument('bag', type=Path)
    ap.add_argument('--scenario', help=f'{" | ".join(SCENARIOS)} (default: metadata, else inferred)')
    ap.add_argument('--out', type=Path, help='directory for metrics.json and figures '
                                             '(default: <bag>_analysis next to the bag)')
    ap.add_argument('--json', action='store_true', help='print the metrics as one JSON line last')
    ap.add_argument('--steady-from', type=float, help='steady state from this many s after start')
    ap.add_argument('--target', type=float, nargs=2, metavar=('X', 'Y'))
    ap.add_argument('--radius', type=float, help='circle radius (default: from the reference)')
    ap.add_argument('--no-figures', action='store_true')
    opts = ap.parse_args(argv)
    try:
        run = load_run(opts.bag)
        if run.missing:
            print(f'note: {run.describe_missing()}', file=sys.stderr)
        result, aligned = analyse(run, opts.scenario, steady_from_s=opts.steady_from,
                                  target=tuple(opts.target) if opts.target else None,
                                  radius_m=opts.radius)
        out = opts.out or opts.bag.with_name(opts.bag.stem + '_analysis')
        title = ' / '.join(str(result[k]) for k in ('scenario', 'controller', 'profile')
                           if result.get(k) is not None)
        result['figures'] = [] if opts.no_figures else make_figures(run, aligned, out, title)
        out.mkdir(parents=True, exist_ok=True)
        (out / 'metrics.json').write_text(json.dumps(result, indent=2, allow_nan=False) + '\n')
    except (BagError, ValueError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    if opts.json:
        print(json.dumps(result, allow_nan=False))
    else:
        for key, value in result.items():
            if key != 'ground_truth':
                print(f'{key:22s} {_fmt(value)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
