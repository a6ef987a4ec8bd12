"""Run metrics for a person: lengths in mm to three significant digits, named as in the report.

The headless runner (``ballplate_bringup.experiment``) and ``python -m ballplate_record.analyze``
print their metrics through these functions; the names and scales are the rows of the report's
table (:data:`ballplate_record.report.TABLE_ROWS`), so a number reads the same on the terminal
and in report.md. The run scripts' ``metrics:`` line (scripts/lib/runcheck.py, stdlib only,
outside the workspace) prints the same headline in the same format. What is written as JSON
(``--json``, metrics.json) keeps the raw SI values.
"""

from __future__ import annotations

import math
import re
from typing import Any

from .report import TABLE_ROWS

#: the headline of a run, in this order (as scripts/lib/runcheck.py HEADLINE)
HEADLINE_KEYS = ('rms_tracking_m', 'rms_radial_m', 'steady_state_error_m', 'max_error_m', 'final_position_m')
#: the context rows of the report's table (report.CONTEXT_ROWS), before the metrics
CONTEXT = (
    ('scenario', 'scenario'),
    ('controller', 'controller'),
    ('profile', 'profile'),
    ('seed', 'seed'),
    ('metrics_from', 'metrics from'),
)
#: analysis details with a summary elsewhere (analyze.integrity_lines, the measured headline)
NOT_LISTED = frozenset(
    {'ground_truth', 'measured', 'frames', 'foreign_reasons', 'lost_chunks', 'dds_lost_before_start'}
)


def sig3(x: float) -> str:
    """Three significant digits without an exponent: 13.59 -> '13.6', 0.05 -> '0.0500',
    1.2e-5 -> '0.0000120', 0 -> '0.00'; from 100 on the integer part whole (1234.4 -> '1234': a
    person reads 1230 as a measured 1230), as scripts/lib/runcheck.py sig3."""
    if not math.isfinite(x):
        return str(x)
    if x == 0:
        return '0.00'
    rounded = float(f'{x:.3g}')  # round first: 9.996 -> '10.0', not '10.00'
    if abs(rounded) >= 100:
        return f'{x:.0f}'
    return f'{rounded:.{2 - math.floor(math.log10(abs(rounded)))}f}'


def _label_and_unit(label: str) -> tuple[str, str]:
    """'RMS tracking error [mm]' -> ('RMS tracking error', 'mm')."""
    m = re.fullmatch(r'(.*) \[(.*)\]', label)
    return (m.group(1), m.group(2)) if m else (label, '')


def quantity(value: Any, scale: float | None, unit: str) -> str:
    """A value of the report's table for a person: scaled, three digits, with its unit."""
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    if value is None:
        return '-'
    if isinstance(value, (list, tuple)):
        return '(' + ', '.join(quantity(v, scale, '') for v in value) + ')' + (f' {unit}' if unit else '')
    if isinstance(value, float) or (isinstance(value, int) and scale not in (None, 1.0)):
        return sig3(value * (scale or 1.0)) + (f' {unit}' if unit else '')
    return str(value) + (f' {unit}' if unit else '')


def rows(m: dict[str, Any], keys: tuple[str, ...] | None = None) -> list[tuple[str, str]]:
    """(name, value with unit) of the report's metric rows that m has (only keys, in that order,
    when given)."""
    table = {key: (label, scale) for key, label, scale in TABLE_ROWS}
    out = []
    for key in keys if keys is not None else tuple(table):
        if key in m and key in table:
            label, scale = table[key]
            name, unit = _label_and_unit(label)
            out.append((name, quantity(m[key], scale, unit)))
    return out


def headline(m: dict[str, Any]) -> str:
    """One line: the headline metrics, 'over N s', and DIVERGED when the ball left the plate."""
    parts = [f'{name} {value}' for name, value in rows(m, HEADLINE_KEYS)]
    if isinstance(m.get('duration_s'), (int, float)):
        parts.append(f'over {sig3(m["duration_s"])} s')
    if m.get('diverged'):
        parts.append('DIVERGED')
    return ', '.join(parts)


def _other(key: str, value: Any) -> tuple[str, str]:
    """A key outside the report's table: lengths (_m) in mm, times (_s) in s, words for the name."""
    for suffix, scale, unit in (('_m', 1e3, 'mm'), ('_s', 1.0, 's')):
        if key.endswith(suffix) and (isinstance(value, (int, float, list)) and not isinstance(value, bool)):
            return key[: -len(suffix)].replace('_', ' '), quantity(value, scale, unit)
    if isinstance(value, list):
        return key.replace('_', ' '), ', '.join(map(str, value)) if value else '-'
    if isinstance(value, dict):
        return key.replace('_', ' '), ', '.join(f'{k} {v}' for k, v in value.items()) if value else '-'
    return key.replace('_', ' '), quantity(value, None, '')


def lines(m: dict[str, Any]) -> list[str]:
    """Every metric of an analysed run, one a line: the report's context and metric rows first,
    then the headline of the measured ball/state (when truth was analysed), then the rest."""
    table_keys = {key for key, _, _ in TABLE_ROWS}
    context = [(name, str(m[key])) for key, name in CONTEXT if m.get(key) is not None]
    named = context + rows(m)
    done = table_keys | {key for key, _ in CONTEXT}
    rest = [_other(key, value) for key, value in m.items() if key not in done and key not in NOT_LISTED]
    width = max((len(name) for name, _ in named + rest), default=0)
    out = [f'{name:{width}s}  {value}' for name, value in named]
    if isinstance(m.get('measured'), dict):
        out.append(f'{"measured":{width}s}  {headline(m["measured"])} (ball/state, as the controllers saw it)')
    out += [f'{name:{width}s}  {value}' for name, value in rest]
    return out
