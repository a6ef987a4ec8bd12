"""Judge mode adaptive against issue 14's targets (docs/reproduction.md, "Mode adaptive: how it is
judged") from the results of its sweeps; prints markdown tables.

    scripts/sweep.sh studies/adaptive_test_ideal.yaml --out runs/adaptive_test_ideal
    scripts/sweep.sh studies/adaptive_test_mc.yaml --out runs/adaptive_test_mc
    .venv/bin/python bench/adaptive_study.py runs/adaptive_test_ideal runs/adaptive_test_mc

Each directory's results.csv (ballplate_bringup.sweep): one row per run. Per case (scenario and
its parameters, profile) and variant: AFL, AFLNN (the paper's settings), adaptive with learning
off (the design model's inverse), adaptive, bound (the true plant's inverse). With plant draws,
per case: the worst and the median over the draws of adaptive / AFL, how many draws adaptive is
worse than AFL in, and how many it beats its learning-off twin in. Exit 1 when a file is missing.
"""

from __future__ import annotations

import csv
import json
import math
import statistics
import sys
from collections import defaultdict
from pathlib import Path

VARIANTS = ('afl', 'aflnn', 'twin', 'adaptive', 'bound')
PERIODIC = ('circle', 'circle-slow', 'figure8', 'square')
CASE_COLUMNS = (
    'scenario.radius',
    'scenario.omega',
    'scenario.size',
    'scenario.side',
    'scenario.period',
    'scenario.target',
    'scenario.path_seed',
)


def variant(row: dict) -> str:
    """afl, aflnn, bound, twin (adaptive, learning off), adaptive, or adaptive with the settings
    its row changes (adaptive+non-ideal, adaptive+delay 2, ...)."""
    if row['controller'] != 'adaptive':
        return row['controller']
    if row.get('set.adaptive.learn', '').lower() == 'false':
        return 'twin'
    label = 'adaptive'
    if row.get('set.adaptive.non_ideal', '').lower() == 'true':
        label += '+non-ideal'
    delay = row.get('set.adaptive.ball_delay_holds', '')
    if delay and float(delay) != 0:
        label += f'+delay {int(float(delay))}'
    return label


def case_name(row: dict) -> str:
    parts = [row['scenario']]
    for column in CASE_COLUMNS:
        value = row.get(column) or ''
        if value:
            parts.append(f'{column.split(".", 1)[1]} {value}')
    return ' '.join(parts)


def metric(row: dict) -> float:
    """Tracking RMS, the offset for stabilise (its steady-state error), m; nan when not ok."""
    if row['status'] != 'ok':
        return math.nan
    return float(row['steady_state_error_m'] if row['scenario'] == 'stabilize' else row['rms_tracking_m'])


def target_ratio(scenario: str) -> float | None:
    if scenario in PERIODIC:
        return 0.1
    if scenario == 'wander':
        return 0.3
    return None  # stabilise: no ratio target (AFL's offset on the ideal plant is ~0)


def load(directory: Path) -> dict:
    """(case, profile) -> draw -> variant -> value."""
    path = directory / 'results.csv'
    partial = directory / 'rows.jsonl'  # a study still running (or interrupted): its rows so far
    if path.is_file():
        with open(path, newline='', encoding='utf-8') as stream:
            rows = list(csv.DictReader(stream))
    elif partial.is_file():
        rows = [_as_csv(json.loads(line)) for line in partial.read_text(encoding='utf-8').splitlines() if line]
        print(f'{directory}: no results.csv yet, {len(rows)} rows of rows.jsonl', file=sys.stderr)
    else:
        raise SystemExit(f'{path}: no such file (run the sweep first)')
    table: dict = defaultdict(lambda: defaultdict(dict))
    for row in rows:
        draw = int(float(row['plant_draw'])) if row.get('plant_draw') else -1
        table[(case_name(row), row['profile'], row['scenario'])][draw][variant(row)] = metric(row)
    return table


def _as_csv(row: dict) -> dict:
    """A rows.jsonl row as the CSV reader gives it: text, '' for missing, 'True'/'False'."""
    out = {}
    for key, value in row.items():
        if value is None:
            out[key] = ''
        elif isinstance(value, float) and key.startswith('scenario.') and value.is_integer():
            out[key] = repr(value)
        elif isinstance(value, list):
            out[key] = str(value)
        else:
            out[key] = str(value)
    return out


def mm(value: float | None) -> str:
    if value is None:
        return '—'  # not run (yet)
    return 'not ok' if math.isnan(value) else f'{value * 1e3:.4f}'


def verdict(goal: float | None, ratio: float) -> str:
    if goal is None or math.isnan(ratio):
        return ''
    return 'yes' if ratio <= goal else f'no ({ratio / goal:.1f}x over)'


def single_plant_table(table: dict) -> list[str]:
    lines = [
        '| case | profile | AFL | AFLNN | adaptive, learning off | **adaptive** | bound '
        '| adaptive / AFL | target | met |',
        '| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |',
    ]
    for (case, profile, scenario), draws in table.items():
        v = draws[-1]
        afl, ada = v.get('afl', math.nan), v.get('adaptive', math.nan)
        ratio = ada / afl if afl > 1e-6 else math.nan
        goal = target_ratio(scenario)
        lines.append(
            f'| {case} | {profile} | '
            + ' | '.join(mm(v.get(name)) for name in VARIANTS)
            + f' | {"" if math.isnan(ratio) else f"{ratio:.2g}"} | {"" if goal is None else f"<= {goal:g}"}'
            + f' | {verdict(goal, ratio)} |'
        )
    return lines


def variants_table(table: dict) -> list[str]:
    """One column per variant found (the hardware variants' study)."""
    names = sorted({name for draws in table.values() for name in draws[-1]})
    lines = ['| case | profile | ' + ' | '.join(names) + ' |', '| --- | --- |' + ' --- |' * len(names)]
    for (case, profile, _scenario), draws in table.items():
        lines.append(f'| {case} | {profile} | ' + ' | '.join(mm(draws[-1].get(n)) for n in names) + ' |')
    return lines


def draws_table(table: dict) -> list[str]:
    lines = [
        '| case | draws | AFL median | adaptive median | twin median | bound median | adaptive / AFL worst '
        '(median) | target | met | draws worse than AFL | draws adaptive beats its twin |',
        '| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |',
    ]
    for (case, _profile, scenario), draws in table.items():
        rows = list(draws.values())
        column = {name: [r.get(name, math.nan) for r in rows] for name in VARIANTS}
        ratios = [a / b if b > 1e-6 else math.nan for a, b in zip(column['adaptive'], column['afl'], strict=True)]
        finite = [r for r in ratios if not math.isnan(r)]
        worst = max(finite) if len(finite) == len(ratios) and finite else math.nan
        worse = sum(1 for a, b in zip(column['adaptive'], column['afl'], strict=True) if not a <= b)
        beats = sum(1 for a, b in zip(column['adaptive'], column['twin'], strict=True) if a < b)
        goal = target_ratio(scenario)

        def med(values: list[float]) -> str:
            kept = [x for x in values if not math.isnan(x)]
            return mm(statistics.median(kept)) if kept and len(kept) == len(values) else 'diverged'

        ratio_text = f'{worst:.2g} ({statistics.median(finite):.2g})' if finite else ''
        lines.append(
            f'| {case} | {len(rows)} | {med(column["afl"])} | {med(column["adaptive"])} | {med(column["twin"])} | '
            f'{med(column["bound"])} | '
            f'{ratio_text} | {"" if goal is None else f"<= {goal:g}"} | {verdict(goal, worst)} | '
            f'{worse} of {len(rows)} | {beats} of {len(rows)} |'
        )
    return lines


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    for directory in map(Path, argv):
        table = load(directory)
        print(f'\n### {directory.name}: tracking RMS (stabilise: offset), mm\n')
        has_draws = any(draw >= 0 for draws in table.values() for draw in draws)
        found = {name for draws in table.values() for values in draws.values() for name in values}
        if has_draws:
            lines = draws_table(table)
        elif found <= set(VARIANTS):
            lines = single_plant_table(table)
        else:
            lines = variants_table(table)
        print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    raise SystemExit(main(sys.argv[1:]))
