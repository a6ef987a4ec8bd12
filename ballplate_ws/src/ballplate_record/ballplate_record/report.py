"""A side-by-side report of one or several recorded runs (AFL against AFLNN at a glance).

    python -m ballplate_record.report BAG [BAG ...] [--out DIR] [--labels L ...]
                                      [--scenario S] [--no-run-figures]

For each bag: ``DIR/<label>/metrics.json`` and that run's own figures, exactly what
``python -m ballplate_record.analyze BAG --out DIR/<label>`` writes (the same functions). Then,
comparing the runs, ``DIR/report.md`` (a metrics table, one column per run, and notes) and
figures in the style of the paper's Figs. 6-12, the runs overlaid or side by side:

- ``path.png``: the ball's path against the reference in the plate plane;
- ``xy_time.png``: x and y against time, with the references;
- ``error.png``: the tracking error |p - p_d| against time;
- ``plate_angles.png``: theta_x, theta_y;
- ``torques.png``: the torque split tau, tau_AFL, tau_NN per axis, one column per run;
- ``gains.png``: the NN-PID gains Kp, Ki, Kd over time per axis, one column per run.

Bags from simulated, camera-in-the-loop and hardware runs alike: a figure whose topics no run
has is skipped with a note, a run without them is left out of that figure with a note. A bag cut
short (no footer) is analysed as far as it goes and flagged. A bag that cannot be analysed
(not MCAP, no ball/state, foreign types) gets an error naming what is wrong; the report covers
the others and the exit code is 1. Bags are opened read-only.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ballplate_common.interfaces import TOPIC_JOINT_STATES

from .analyze import analyse, make_figures, run_series
from .bag import TOPIC_INTERNALS, BagError, contract_problems, load_run
from .figures import save_figure

#: metric rows of the table: (key, label, scale); lengths shown in mm
TABLE_ROWS = (
    ('rms_tracking_m', 'RMS tracking error [mm]', 1e3),
    ('rms_radial_m', 'RMS radial error [mm]', 1e3),
    ('mean_radial_error_m', 'mean radial error [mm]', 1e3),
    ('steady_state_error_m', 'steady-state error [mm]', 1e3),
    ('max_error_m', 'max error [mm]', 1e3),
    ('overshoot_m', 'overshoot [mm]', 1e3),
    ('settling_time_s', 'settling time [s]', 1.0),
    ('final_position_m', 'final position [mm]', 1e3),
    ('diverged', 'diverged', None),
    ('duration_s', 'analysed duration [s]', 1.0),
    ('n_samples', 'samples', None),
)
CONTEXT_ROWS = (
    ('scenario', 'scenario'),
    ('controller', 'controller'),
    ('profile', 'profile'),
    ('seed', 'seed'),
    ('metrics_from', 'metrics from'),
)


@dataclass
class RunReport:
    bag: Path
    label: str
    metrics: dict[str, Any] | None = None
    series: dict[str, np.ndarray] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    error: str | None = None


def _slug(text: str) -> str:
    return re.sub(r'[^A-Za-z0-9_.-]+', '_', text).strip('_') or 'run'


def default_labels(bags: list[Path], metadata: list[dict[str, str]]) -> list[str]:
    """controller[/profile] from the bag's metadata, else the bag's directory or file name;
    made unique by suffixes."""
    labels = []
    for bag, meta in zip(bags, metadata, strict=True):
        parts = [meta[k] for k in ('controller', 'profile') if meta.get(k)]
        name = '-'.join(parts) if parts else (bag.parent.name if bag.stem == 'run' else bag.stem)
        labels.append(_slug(name))
    out: list[str] = []
    seen: dict[str, int] = {}  #: label -> how many of its runs are numbered so far
    for label in labels:
        if labels.count(label) > 1:
            seen[label] = seen.get(label, 0) + 1
            label = f'{label}-{seen[label]}'
        out.append(label)
    return out


def analyse_bag(bag: Path, label: str, out: Path, scenario: str | None = None, run_figures: bool = True) -> RunReport:
    """One bag: metrics.json (+ its figures) in out/<label>; errors are recorded, not raised."""
    report = RunReport(bag=bag, label=label)
    try:
        problems = contract_problems(bag)
        if problems:
            raise BagError(f'{bag}: foreign types on contract topics: ' + '; '.join(problems))
        run = load_run(bag)
        metrics, aligned = analyse(run, scenario)
    except (BagError, ValueError) as exc:
        report.error = str(exc)
        return report
    if run.truncated:
        report.notes.append(
            f'truncated (no footer): analysed the first {metrics["duration_s"]:.2f} s, what the file holds'
        )
    if run.missing:
        report.notes.append('no messages on ' + ', '.join(run.missing))
    run_dir = out / label
    title = ' / '.join(str(metrics[k]) for k in ('scenario', 'controller', 'profile') if metrics.get(k) is not None)
    metrics['figures'] = make_figures(run, aligned, run_dir, title) if run_figures else []
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / 'metrics.json').write_text(json.dumps(metrics, indent=2, allow_nan=False) + '\n')
    report.metrics = metrics
    report.series = run_series(run, aligned)
    # which controller internals the run had (torque split and gains need them)
    report.series['_internals'] = np.array([run.get(TOPIC_INTERNALS[a]) is not None for a in 'xy'])
    report.series['_joints'] = np.array(run.get(TOPIC_JOINT_STATES) is not None)
    return report


# ----------------------------------------------------------------------------- figures
def comparison_figures(runs: list[RunReport], out: Path) -> tuple[list[str], list[str]]:
    """(written figure paths, notes on what was skipped)."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    good = [r for r in runs if r.metrics is not None]
    written: list[str] = []
    notes: list[str] = []
    if not good:
        return written, ['no run could be analysed: no figures']
    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    color = {r.label: colors[i % len(colors)] for i, r in enumerate(good)}
    title = ' vs '.join(r.label for r in good)

    def save(fig, name):
        written.append(save_figure(fig, out / name, title))

    # path in the plane and x/y against time (every analysed run has position and reference)
    fig, ax = plt.subplots(figsize=(5.5, 5.2))
    for k, r in enumerate(good):
        s = r.series
        ax.plot(
            s['reference'][:, 0],
            s['reference'][:, 1],
            '--',
            color='k' if k == 0 else color[r.label],
            lw=1,
            alpha=0.8 if k == 0 else 0.4,
            label='reference' if k == 0 else None,
        )
        ax.plot(s['position'][:, 0], s['position'][:, 1], color=color[r.label], lw=1.2, label=r.label)
        ax.plot(*s['position'][0], 'o', color=color[r.label], ms=4)
    ax.set(xlabel='x [m]', ylabel='y [m]', aspect='equal', title='ball path in the plate plane')
    ax.legend(loc='best', fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, 'path.png')

    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for i, (ax, axis) in enumerate(zip(axes, 'xy', strict=True)):
        for k, r in enumerate(good):
            s = r.series
            ax.plot(
                s['t'],
                s['reference'][:, i],
                '--',
                color='k' if k == 0 else color[r.label],
                lw=1,
                alpha=0.8 if k == 0 else 0.4,
                label=f'{axis}_d' if k == 0 else None,
            )
            ax.plot(s['t'], s['position'][:, i], color=color[r.label], lw=1.2, label=r.label)
        ax.set(ylabel=f'{axis} [m]')
        ax.legend(loc='upper right', fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set(xlabel='t [s]')
    save(fig, 'xy_time.png')

    fig, ax = plt.subplots(figsize=(9, 3.5))
    for r in good:
        s = r.series
        ax.plot(
            s['t'],
            1e3 * np.linalg.norm(s['position'] - s['reference'], axis=1),
            color=color[r.label],
            lw=1.1,
            label=r.label,
        )
    ax.set(xlabel='t [s]', ylabel='|p - p_d| [mm]', yscale='log', title='tracking error')
    ax.legend(loc='upper right', fontsize=8)
    ax.grid(alpha=0.3, which='both')
    save(fig, 'error.png')

    with_angles = [r for r in good if 'plate_angle' in r.series]
    for r in good:
        if r not in with_angles:
            notes.append(f'{r.label}: no {TOPIC_JOINT_STATES}: left out of plate_angles.png')
    if with_angles:
        fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
        for i, (ax, name) in enumerate(zip(axes, ('theta_x', 'theta_y'), strict=True)):
            for r in with_angles:
                ax.plot(r.series['t'], r.series['plate_angle'][:, i], color=color[r.label], lw=1, label=r.label)
            ax.set(ylabel=f'{name} [rad]')
            ax.legend(loc='upper right', fontsize=8)
            ax.grid(alpha=0.3)
        axes[-1].set(xlabel='t [s]')
        save(fig, 'plate_angles.png')
    else:
        notes.append(f'plate_angles.png skipped: no run has {TOPIC_JOINT_STATES}')

    with_internals = [r for r in good if 'tau_afl' in r.series]
    for r in good:
        if r not in with_internals:
            notes.append(f'{r.label}: no controller/<axis>/internals: left out of torques.png, gains.png')
        elif not r.series['_internals'].all():
            missing = [a for a, ok in zip('xy', r.series['_internals'], strict=True) if not ok]
            notes.append(
                f'{r.label}: no controller/{",".join(missing)}/internals: that axis is empty in torques.png, gains.png'
            )
    if not with_internals:
        notes.append('torques.png, gains.png skipped: no run has controller/<axis>/internals')
        return written, notes

    n = len(with_internals)
    fig, axes = plt.subplots(2, n, figsize=(4.6 * n + 1, 5.5), sharex='col', squeeze=False)
    for j, r in enumerate(with_internals):
        s = r.series
        for i, axis in enumerate('xy'):
            ax = axes[i, j]
            afl, nn = s['tau_afl'][:, i], s['tau_nn'][:, i]
            ax.plot(s['t'], afl + nn, lw=1, label='tau')
            ax.plot(s['t'], afl, lw=1, label='tau_AFL')
            ax.plot(s['t'], nn, lw=1, label='tau_NN')
            ax.set(ylabel=f'{axis}-ball controller [N m]' if j == 0 else None)
            if i == 0:
                ax.set_title(r.label)
            ax.legend(loc='upper right', fontsize=7)
            ax.grid(alpha=0.3)
        axes[-1, j].set(xlabel='t [s]')
    save(fig, 'torques.png')

    fig, axes = plt.subplots(2, n, figsize=(4.6 * n + 1, 5.5), sharex='col', squeeze=False)
    for j, r in enumerate(with_internals):
        s = r.series
        for i, axis in enumerate('xy'):
            ax = axes[i, j]
            for g, name in enumerate(('Kp', 'Ki', 'Kd')):
                ax.plot(s['t'], s['gains'][:, i, g], lw=1, label=name)
            ax.set(ylabel=f'{axis}-ball gains' if j == 0 else None)
            if i == 0:
                ax.set_title(r.label + ('' if np.any(s['tau_nn'] != 0) else ' (NN inactive)'))
            ax.legend(loc='upper right', fontsize=7)
            ax.grid(alpha=0.3)
        axes[-1, j].set(xlabel='t [s]')
    save(fig, 'gains.png')
    return written, notes


# ----------------------------------------------------------------------------- markdown
def _cell(value: Any, scale: float | None) -> str:
    if value is None:
        return '–'
    if isinstance(value, bool) or scale is None:
        return str(value).lower() if isinstance(value, bool) else str(value)
    if isinstance(value, (list, tuple)):
        return '(' + ', '.join(_cell(v, scale) for v in value) + ')'
    if isinstance(value, (int, float)):
        return f'{value * scale:.4g}'
    return str(value)


def markdown(runs: list[RunReport], figures: list[str], notes: list[str], out: Path) -> str:
    analysed = [(r, r.metrics) for r in runs if r.metrics is not None]
    good = [r for r, _ in analysed]
    table = [m for _, m in analysed]  #: the metrics of the good runs, in their order
    lines = ['# Run report', '']
    if good:
        lines += ['| | ' + ' | '.join(r.label for r in good) + ' |', '|---|' + '---|' * len(good)]
        for key, label in CONTEXT_ROWS:
            lines.append(f'| {label} | ' + ' | '.join(_cell(m.get(key), None) for m in table) + ' |')
        for key, label, scale in TABLE_ROWS:
            if all(m.get(key) is None for m in table):
                continue
            lines.append(f'| {label} | ' + ' | '.join(_cell(m.get(key), scale) for m in table) + ' |')
        lines.append('| truncated | ' + ' | '.join(str(m['truncated']).lower() for m in table) + ' |')
        lines += ['', 'Bags:', '']
        lines += [f'- **{r.label}**: `{r.bag}` (metrics: `{r.label}/metrics.json`)' for r in good]
    failed = [(r.bag, r.error) for r in runs if r.error]
    if failed:
        lines += ['', '## Not analysed', '']
        lines += [f'- `{bag}`: {error.removeprefix(f"{bag}: ")}' for bag, error in failed]
    run_notes = [f'{r.label}: {n}' for r in good for n in r.notes]
    if run_notes or notes:
        lines += ['', '## Notes', '']
        lines += [f'- {n}' for n in run_notes + notes]
    if figures:
        lines += ['', '## Figures', '']
        for path in figures:
            name = Path(path).name
            lines += [f'![{name}]({Path(path).relative_to(out)})', '']
    return '\n'.join(lines).rstrip() + '\n'


def build_report(
    bags: list[Path], out: Path, labels: list[str] | None = None, scenario: str | None = None, run_figures: bool = True
) -> list[RunReport]:
    out.mkdir(parents=True, exist_ok=True)
    if labels is None:
        metadata = []
        for bag in bags:
            try:
                metadata.append(load_metadata(bag))
            except BagError:
                metadata.append({})
        labels = default_labels(bags, metadata)
    elif len(labels) != len(bags) or len(set(labels)) != len(labels):
        raise ValueError(f'--labels needs {len(bags)} distinct labels, got {labels}')
    runs = [analyse_bag(bag, _slug(label), out, scenario, run_figures) for bag, label in zip(bags, labels, strict=True)]
    figures, notes = comparison_figures(runs, out)
    (out / 'report.md').write_text(markdown(runs, figures, notes, out))
    return runs


def load_metadata(bag: Path) -> dict[str, str]:
    """The 'ballplate' metadata record (labels), without decoding messages."""
    from .bag import read_records

    if not Path(bag).is_file():
        raise BagError(f'{bag}: no such file')
    raw, records = read_records(bag, topics=())
    for _ in records:
        pass
    return raw.metadata.get('ballplate', {})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog='python -m ballplate_record.report',
        description='Metrics, a side-by-side table and comparison figures of recorded ballplate runs.',
    )
    ap.add_argument('bags', type=Path, nargs='+', metavar='BAG')
    ap.add_argument('--out', type=Path, default=Path('report'), help='output directory (default ./report)')
    ap.add_argument(
        '--labels',
        nargs='+',
        help='one column label per bag (default: controller-profile from the metadata, else the bag name)',
    )
    ap.add_argument('--scenario', help='override the scenario of every bag (default: metadata)')
    ap.add_argument('--no-run-figures', action='store_true', help="skip each run's own figures")
    opts = ap.parse_args(argv)
    try:
        runs = build_report(opts.bags, opts.out, opts.labels, opts.scenario, not opts.no_run_figures)
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    for r in runs:
        if r.error:
            print(f'error: {r.error}', file=sys.stderr)
        for note in r.notes:
            print(f'note: {r.label}: {note}', file=sys.stderr)
        if r.metrics is not None:
            print(f'{r.label}: {opts.out / r.label / "metrics.json"}')
    print(f'report: {opts.out / "report.md"}')
    return 1 if any(r.error for r in runs) else 0


if __name__ == '__main__':
    sys.exit(main())
