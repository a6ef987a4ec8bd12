"""A study's summary (markdown) and figures from its result rows (ballplate_bringup.sweep).

A *case* is everything a row says about the task and the plant family: the scenario and its
parameters, the profile, the control period, the duration and the plant_set values. A *variant*
is what is compared within a case: the controller with its ``set`` values. Each variant's runs
of a case (its seeds x plant draws) give per metric the median, the 90th percentile and the
worst, and the ratio of its median to AFL's in the same case (below 1: better than AFL). A run
that diverged or raised counts in ``not ok`` and has no metrics; a variant with such runs shows
its worst as "diverged".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ballplate_bringup.sweep_spec import Spec, case_label

VARIANT_PREFIXES = ('set.', 'set_x.', 'set_y.')
#: AFL's median below this (1 um: AFL on the ideal plant holds a point to ~1e-8 m) makes a ratio
#: to it noise, not a comparison: none is given
RATIO_FLOOR_M = 1e-6
NOT_CASE = ('row', 'run_id', 'controller', 'seed', 'plant_draw')
NOT_CASE_PREFIXES = VARIANT_PREFIXES + ('factor.',)


def is_axis(column: str) -> bool:
    from ballplate_bringup.sweep import METRIC_COLUMNS, STATUS_COLUMNS

    return column not in METRIC_COLUMNS and column not in STATUS_COLUMNS


def case_of(row: Mapping[str, Any]) -> tuple:
    return tuple(
        (k, _hashable(v))
        for k, v in row.items()
        if is_axis(k) and k not in NOT_CASE and not k.startswith(NOT_CASE_PREFIXES)
    )


def variant_of(row: Mapping[str, Any]) -> str:
    # set.nn.eta=0.1 reads nn.eta=0.1; set_x.nn.eta=0 reads x:nn.eta=0
    sets = [
        (k[4:] if k.startswith('set.') else k[4] + ':' + k[6:]) + (f'={v:g}' if isinstance(v, float) else f'={v}')
        for k, v in row.items()
        if k.startswith(VARIANT_PREFIXES) and v is not None
    ]
    return ' '.join([row['controller']] + sets)


def _hashable(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def case_name(case: tuple, varying: frozenset[str] | None = None) -> str:
    """The case for people: the scenario with its parameters, then the other case axes that vary
    in the study (all of them when `varying` is None)."""
    row = dict(case)
    include = [
        k
        for k, v in case
        if k != 'scenario' and not k.startswith('scenario.') and v is not None and (varying is None or k in varying)
    ]
    return case_label(row, include)


def varying_axes(rows: Sequence[Mapping[str, Any]]) -> frozenset[str]:
    columns = set().union(*(r.keys() for r in rows)) if rows else set()
    return frozenset(c for c in columns if is_axis(c) and len({_hashable(r.get(c)) for r in rows}) > 1)


def statistics(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {'median': float(np.median(a)), 'p90': float(np.percentile(a, 90)), 'worst': float(a.max())}


def summarise(spec: Spec, rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One entry per case x variant: n, not_ok, and per metric median/p90/worst/ratio to AFL."""
    groups: dict[tuple, dict[str, list]] = {}
    for row in rows:
        groups.setdefault(case_of(row), {}).setdefault(variant_of(row), []).append(row)
    varying = varying_axes(rows)
    out = []
    for case, variants in groups.items():
        afl = variants.get('afl')
        for variant, members in variants.items():
            ok = [r for r in members if r['status'] == 'ok']
            entry: dict[str, Any] = {'case': case_name(case, varying), 'variant': variant, 'n': len(members)}
            entry['not_ok'] = len(members) - len(ok)
            for metric in spec.metrics:
                values = [r[metric] for r in ok if r.get(metric) is not None]
                if not values:
                    entry[metric] = None
                    continue
                stats: dict[str, float | None] = dict(statistics(values))
                if entry['not_ok']:
                    stats['worst'] = math.inf  # a run that left the plate is worse than any number
                base = [r[metric] for r in (afl or []) if r['status'] == 'ok' and r.get(metric) is not None]
                floor = RATIO_FLOOR_M if metric.endswith('_m') else 0.0
                stats['ratio_to_afl'] = (
                    float(np.median(values)) / float(np.median(base))
                    if base and float(np.median(base)) > floor
                    else None
                )
                entry[metric] = stats
            out.append(entry)
    return out


def _mm(metric: str, value: float | None) -> str:
    if value is None:
        return '–'
    if math.isinf(value):
        return 'diverged'
    if not metric.endswith('_m'):
        return f'{value:.3g}'
    mm = value * 1e3  # two decimals from 1 mm up, three significant digits below (the bound's microns)
    return f'{mm:.2f}' if abs(mm) >= 1.0 else f'{mm:.3g}'


def markdown(spec: Spec, rows: Sequence[Mapping[str, Any]]) -> str:
    entries = summarise(spec, rows)
    n_ok = sum(r['status'] == 'ok' for r in rows)
    lines = [
        f'# Study {spec.name}',
        '',
        f'{len(rows)} runs: {n_ok} ok, {sum(r["status"] == "diverged" for r in rows)} diverged, '
        f'{sum(r["status"] == "error" for r in rows)} errors. Per case and variant, over its seeds'
        + (f' and {spec.draws} plant draws' if spec.draws else '')
        + ": median / p90 / worst (mm for lengths), and the median over AFL's in the same case.",
        '',
    ]
    for metric in spec.metrics:
        lines += [
            f'## {metric}',
            '',
            '| case | variant | runs | not ok | median | p90 | worst | median / AFL |',
            '|---|---|---|---|---|---|---|---|',
        ]
        for e in entries:
            s = e.get(metric)
            if s is None:
                lines.append(f'| {e["case"]} | {e["variant"]} | {e["n"]} | {e["not_ok"]} | – | – | – | – |')
                continue
            ratio = '–' if s['ratio_to_afl'] is None else f'{s["ratio_to_afl"]:.3f}'
            lines.append(
                f'| {e["case"]} | {e["variant"]} | {e["n"]} | {e["not_ok"]} | {_mm(metric, s["median"])} | '
                f'{_mm(metric, s["p90"])} | {_mm(metric, s["worst"])} | {ratio} |'
            )
        lines.append('')
    failed = [r for r in rows if r['status'] != 'ok']
    varying = varying_axes(rows)
    if failed:
        lines += [
            '## Runs not ok',
            '',
            '| row | case | variant | seed | draw | status | error |',
            '|---|---|---|---|---|---|---|',
        ]
        for r in failed[:50]:
            lines.append(
                f'| {r["row"]} | {case_name(case_of(r), varying)} | {variant_of(r)} | {r["seed"]} | '
                f'{"–" if r.get("plant_draw") is None else r["plant_draw"]} | {r["status"]} | {r["error"]} |'
            )
        if len(failed) > 50:
            lines.append(f'| … | {len(failed) - 50} more in results.csv | | | | | |')
        lines.append('')
    return '\n'.join(lines)


def swept_columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Numeric axes that take more than one value (the drawn factors included)."""
    out = []
    for column in rows[0] if rows else ():
        if not is_axis(column) or column in ('row', 'seed', 'plant_draw'):
            continue
        values = {
            r.get(column)
            for r in rows
            if isinstance(r.get(column), (int, float)) and not isinstance(r.get(column), bool)
        }
        if len(values) > 1:
            out.append(column)
    return out


def figures(spec: Spec, rows: Sequence[Mapping[str, Any]], out: Path) -> list[Path]:
    """distribution_<metric>.png (each case, one box per variant) for the first metric, and
    <metric>_vs_<axis>.png for each swept numeric axis."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    metric = spec.metrics[0]
    cases: dict[tuple, list] = {}
    for row in rows:
        cases.setdefault(case_of(row), []).append(row)
    paths = []
    varying = varying_axes(rows)
    scale = 1e3 if metric.endswith('_m') else 1.0
    unit = ' (mm)' if metric.endswith('_m') else ''
    n = len(cases)
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.6 * n + 0.6), squeeze=False)
    for ax, (case, members) in zip(axes[:, 0], cases.items(), strict=True):
        variants = sorted({variant_of(r) for r in members})
        data = [
            [
                r[metric] * scale
                for r in members
                if variant_of(r) == v and r['status'] == 'ok' and r.get(metric) is not None
            ]
            for v in variants
        ]
        ax.boxplot([d if d else [math.nan] for d in data], tick_labels=variants, showfliers=True)
        lost = [sum(1 for r in members if variant_of(r) == v and r['status'] != 'ok') for v in variants]
        for i, k in enumerate(lost):
            if k:
                ax.annotate(
                    f'{k} not ok', (i + 1, 0.98), xycoords=('data', 'axes fraction'), ha='center', va='top', color='C3'
                )
        ax.set_title(case_name(case, varying), fontsize=9)
        ax.set_ylabel(metric + unit, fontsize=8)
    fig.tight_layout()
    path = out / f'distribution_{metric}.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths.append(path)
    for column in swept_columns(rows):
        fig, ax = plt.subplots(figsize=(7, 4))
        groups: dict[tuple, list] = {}
        for r in rows:
            if r['status'] == 'ok' and r.get(metric) is not None and r.get(column) is not None:
                others = tuple((k, v) for k, v in case_of(r) if k != column)
                groups.setdefault((variant_of(r), others), []).append((r[column], r[metric] * scale))
        for (variant, others), points in sorted(groups.items(), key=lambda kv: str(kv[0])):
            points.sort()
            xs, ys = zip(*points, strict=True)
            ax.plot(xs, ys, 'o', ms=3, alpha=0.7, label=f'{variant} | {case_name(others, varying)}')
        ax.set_xlabel(column)
        ax.set_ylabel(metric + unit)
        if len(groups) <= 12:
            ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / f'{metric}_vs_{column.replace(".", "_")}.png'
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def write_report(spec: Spec, rows: Sequence[Mapping[str, Any]], out: Path) -> list[Path]:
    path = out / 'summary.md'
    path.write_text(markdown(spec, rows) + '\n')
    return [path] + (figures(spec, rows, out) if rows else [])
