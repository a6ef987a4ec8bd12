"""Offline analysis of a recorded run: metrics JSON and figures in the style of Figs. 6-8.

    python -m ballplate_record.analyze BAG [--scenario stabilize|circle|circle-slow]
                                           [--out DIR] [--json] [--steady-from S]
                                           [--target X Y] [--radius R] [--no-figures]

Metrics are ``ballplate_common.metrics.compute_metrics`` on the recorded ball/state (header
stamps, relative to the first sample that has a reference) against the reference interpolated at
those instants, so the keys equal the headless runner's; plus ``scenario``, ``controller``,
``profile``, ``seed`` from the bag's 'ballplate' metadata record when present, ``bag``,
``truncated``, ``missing_topics``, ``start_time_ns`` (t = 0 on the file's clock), ``figures``,
and what the bag lost and whose graph it holds (:func:`integrity`: ``lost_chunks``,
``dds_lost``, ``frames``, ``lost_messages``, ``foreign_nodes``, ``data_complete``).
When the bag has ``ground_truth/ball/state`` the headline metrics are computed on it and the same
metrics on ``ball/state`` go under ``measured``; ``metrics_from`` names the topic used. The
steady-state window defaults to the scenario's (ballplate_common.scenarios).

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
from ballplate_common.interfaces import TOPIC_BALL_STATE, TOPIC_GROUND_TRUTH, TOPIC_JOINT_STATES
from ballplate_common.scenarios import SCENARIOS as SCENARIO_DEFS

from . import census
from .bag import TOPIC_INTERNALS, TOPIC_REFERENCE, BagError, RunData, Series, contract_problems, frame_check, load_run

SCENARIOS = tuple(SCENARIO_DEFS)
METADATA_KEYS = ('scenario', 'controller', 'profile', 'seed')


def scenario_kind(scenario: str) -> str:
    return scenario if scenario in M.KINDS else 'trajectory'


def reference_at(run: RunData, t: np.ndarray) -> np.ndarray | None:
    """(N, 2) reference position at absolute times t (linear interpolation), NaN outside."""
    refs = [r for r in (run.get(TOPIC_REFERENCE[a]) for a in ('x', 'y')) if r is not None and len(r) > 0]
    if len(refs) != 2:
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


def analyse(
    run: RunData,
    scenario: str | None = None,
    *,
    steady_from_s: float | None = None,
    target: tuple[float, float] | None = None,
    radius_m: float | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(metrics dict, aligned series for plotting)."""
    meta = run.metadata.get('ballplate', {})
    scenario = scenario or meta.get('scenario') or infer_scenario(run)
    kind = scenario_kind(scenario)
    if target is None and meta.get('target'):
        target = _parse_target(meta['target'])
    ball = run.get(TOPIC_BALL_STATE)
    if ball is None or len(ball) < 2:
        raise BagError(
            f'{run.path}: fewer than 2 samples on {TOPIC_BALL_STATE}; '
            + (run.describe_missing() or 'nothing to analyse')
        )

    def aligned(series: Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        order = np.argsort(series.t, kind='stable')
        t, p = series.t[order], series['p'][order]
        keep = np.concatenate([[True], np.diff(t) > 0])  # drop duplicate stamps
        t, p = t[keep], p[keep]
        p_d = reference_at(run, t)
        if p_d is None:
            if target is None:
                raise BagError(
                    f'{run.path}: no reference topics ({TOPIC_REFERENCE["x"]}, '
                    f'{TOPIC_REFERENCE["y"]}); give --target for a stabilize run'
                )
            p_d = np.tile(np.asarray(target, dtype=float), (t.size, 1))
        ok = np.all(np.isfinite(p_d), axis=1)
        return t[ok], p[ok], p_d[ok]

    # Headline metrics on the ground truth where the bag has it (what the ball really did; equal
    # to ball/state in an ideal simulation, not behind a camera or a noisy sensor), else on
    # ball/state; the other one goes under 'measured' / 'ground_truth'.
    gt = run.get(TOPIC_GROUND_TRUTH)
    primary = gt if gt is not None and len(gt) >= 2 else ball
    primary_is_truth = primary is not ball
    t, p, p_d = aligned(primary)
    if t.size < 2:
        raise BagError(f'{run.path}: ball state and the reference do not overlap in time')
    t0 = float(t[0])
    context: dict[str, Any] = {k: meta[k] for k in METADATA_KEYS if k in meta}  # compute_metrics' **context
    context['scenario'] = scenario
    if steady_from_s is None and scenario in SCENARIO_DEFS:
        # the scenario's window, scaled like the headless runner's when the run was shortened
        run_s = float(t[-1] - t0)
        sc = SCENARIO_DEFS[scenario]
        if run_s < sc.duration_s - 1e-6:
            sc = sc.with_overrides(duration_s=round(run_s, 6))
        steady_from_s = sc.steady_state_from_s
    result = M.compute_metrics(t - t0, p, p_d, kind, steady_from_s, radius_m=radius_m, **context)
    result['metrics_from'] = TOPIC_GROUND_TRUTH if primary_is_truth else TOPIC_BALL_STATE
    if primary_is_truth:
        tb, pb, pdb = aligned(ball)
        if tb.size >= 2:
            result['measured'] = M.compute_metrics(tb - t0, pb, pdb, kind, steady_from_s, radius_m=radius_m)
    start_ns = run.origin_ns + round(t0 * 1e9)
    result.update(bag=str(run.path), truncated=run.truncated, missing_topics=run.missing, start_time_ns=start_ns)
    result.update(integrity(run, start_ns))
    return result, {'t0': t0, 't': t - t0, 'p': p, 'p_d': p_d, 'kind': kind}


RECORDER_METADATA = 'ballplate_record'


def _json_field(record: dict, key: str, default):
    try:
        return json.loads(record.get(key, '')) if record.get(key) else default
    except ValueError:
        raise BagError(f'metadata {RECORDER_METADATA!r}: {key} is not JSON') from None


def integrity(run: RunData, start_ns: int) -> dict[str, Any]:
    """What the bag lost and whose it is; times in s from ``start_ns`` (the metrics' t = 0).

    - ``lost_chunks``: unreadable chunks, each {from_s, to_s, messages: {topic: n}, error}
      (receive times; the metrics were computed without these samples);
    - ``dds_lost``: per topic, messages DDS reported lost to the recorder (its
      'ballplate_record' record; ``dds_lost_before_start``: reported before the topic's first
      message, i.e. published before the recorder joined, not counted as lost);
      ``recorder_finished``: that record says the recorder finished the file (False for a killed
      recorder or a bag from before the record existed);
    - ``frames``: per camera topic, recorded vs expected from the stamps, the gaps
      [[after_s, before_s, frames]], and what the recorder received;
    - ``lost_messages``: the sum of all the above (+ messages of channels whose definition was lost);
    - ``foreign_nodes``: nodes in the recorded graph that were not this run's (the recorder's
      'ballplate_graph' census; [] when clean or when no census was asked: ``graph_census``);
    - ``data_complete``: not truncated and nothing lost. (Frames missing from the stamps of a
      stream the recorder received whole -- ``received`` == ``recorded``, nothing in ``dds_lost``
      -- were never published: a real-time camera timer that fell behind.)
    """

    def rel(ns):
        return None if ns is None else round((ns - start_ns) * 1e-9, 6)

    lost_chunks = [
        {'from_s': rel(c['from_ns']), 'to_s': rel(c['to_ns']), 'messages': c['messages'], 'error': c['error']}
        for c in run.lost_chunks
    ]
    record = run.metadata.get(RECORDER_METADATA) or {}
    received = _json_field(record, 'received', {})
    dds_lost = {t: int(n) for t, n in _json_field(record, 'lost', {}).items() if int(n)}
    before_start = {t: int(n) for t, n in _json_field(record, 'lost_before_start', {}).items() if int(n)}
    frames = {}
    for topic, stamps in sorted(run.stamps.items()):
        check = frame_check(stamps)
        check['gaps'] = [[rel(round(a * 1e9)), rel(round(b * 1e9)), n] for a, b, n in check['gaps']]
        if topic in received:
            check['received'] = int(received[topic])
        frames[topic] = check
    lost = sum(sum(c['messages'].values()) for c in lost_chunks) + sum(dds_lost.values()) + run.unknown_channel_messages
    graph = census.read_metadata(run.metadata.get(census.METADATA_NAME))
    return {
        'lost_chunks': lost_chunks,
        'dds_lost': dds_lost,
        'dds_lost_before_start': before_start,
        'recorder_finished': record.get('finished') == 'true',
        'frames': frames,
        'lost_messages': int(lost),
        'graph_census': graph is not None and bool(graph['expected']),
        'foreign_nodes': graph['foreign'] if graph else [],
        'foreign_reasons': graph['reasons'] if graph else {},
        'data_complete': not run.truncated and lost == 0,
    }


def integrity_lines(result: dict[str, Any]) -> list[str]:
    """The human summary of :func:`integrity`: one line per finding, a line saying so if none."""
    lines = []
    if result.get('foreign_nodes'):
        reasons = result.get('foreign_reasons', {})
        lines.append(
            'graph: FOREIGN NODES '
            + ', '.join(f'{n} ({reasons.get(n, "not expected")})' for n in result['foreign_nodes'])
            + ": this bag may hold another run's messages"
        )
    elif result.get('graph_census'):
        lines.append("graph: only this run's nodes")
    for chunk in result.get('lost_chunks', []):
        span = 'time unknown' if chunk['from_s'] is None else f't = {chunk["from_s"]:.3f} .. {chunk["to_s"]:.3f} s'
        what = ', '.join(f'{t} {n}' for t, n in chunk['messages'].items()) or 'messages unknown'
        lines.append(f'data: LOST an unreadable chunk, {span} ({what}): {chunk["error"]}')
    for topic, n in result.get('dds_lost', {}).items():
        lines.append(f"data: LOST {n} messages of {topic} in transport (the recorder's count)")
    for topic, f in result.get('frames', {}).items():
        text = f'frames: {topic} {f["recorded"]} recorded of {f["expected"]} expected from the stamps'
        if 'received' in f:
            text += f', {f["received"]} received'
        if f['gaps']:
            text += '; gaps in the stamps: ' + ', '.join(f'{n} after t = {a:.3f} s' for a, _, n in f['gaps'][:10])
            if len(f['gaps']) > 10:
                text += f' (and {len(f["gaps"]) - 10} more)'
            if f.get('received') == f['recorded'] and topic not in result.get('dds_lost', {}):
                text += ' (all received were recorded: those frames were never published)'
        lines.append(text)
    if result.get('truncated'):
        lines.append('data: TRUNCATED file (the recorder did not finish it)')
    if not result.get('data_complete', True):
        lines.append('data: the metrics are computed on what the bag still has')
    return lines


# ----------------------------------------------------------------------------- figures
def run_series(run: RunData, aligned: dict[str, Any]) -> dict[str, np.ndarray]:
    """The bag's topics on the analysed samples' time base, in figures.plot_run's layout."""
    t_abs = aligned['t'] + aligned['t0']
    series = {'t': aligned['t'], 'position': aligned['p'], 'reference': aligned['p_d']}

    def on_t(s: Series, key: str) -> np.ndarray:
        order = np.argsort(s.t, kind='stable')
        values = s[key][order]
        if values.ndim == 1:
            return np.interp(t_abs, s.t[order], values)
        return np.column_stack([np.interp(t_abs, s.t[order], values[:, i]) for i in range(values.shape[1])])

    joints = run.get(TOPIC_JOINT_STATES)
    if joints is not None and len(joints) >= 2:
        series['plate_angle'] = on_t(joints, 'theta')
    internals = [run.get(TOPIC_INTERNALS[a]) for a in 'xy']
    present = [s if s is not None and len(s) >= 2 else None for s in internals]
    if any(s is not None for s in present):
        nan = np.full(t_abs.shape, np.nan)

        def column(i: int, key: str) -> np.ndarray:  # an axis without internals plots as a gap
            s = present[i]
            return on_t(s, key) if s is not None else nan

        series['tau_afl'] = np.column_stack([column(i, 'tau_afl') for i in range(2)])
        series['tau_nn'] = np.column_stack([column(i, 'tau_nn') for i in range(2)])
        series['gains'] = np.stack(
            [np.column_stack([column(i, k) for k in ('kp', 'ki', 'kd')]) for i in range(2)], axis=1
        )
    return series


def make_figures(run: RunData, aligned: dict[str, Any], out: Path, title: str) -> list[str]:
    from .figures import plot_run

    return plot_run(run_series(run, aligned), {}, out, title)


# ----------------------------------------------------------------------------- CLI
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog='python -m ballplate_record.analyze', description='Metrics and figures of a recorded ballplate run.'
    )
    ap.add_argument('bag', type=Path)
    ap.add_argument('--scenario', help=f'{" | ".join(SCENARIOS)} (default: metadata, else inferred)')
    ap.add_argument(
        '--out', type=Path, help='directory for metrics.json and figures (default: <bag>_analysis next to the bag)'
    )
    ap.add_argument('--json', action='store_true', help='print the metrics as one JSON line last')
    ap.add_argument('--steady-from', type=float, help='steady state from this many s after start')
    ap.add_argument('--target', type=float, nargs=2, metavar=('X', 'Y'))
    ap.add_argument('--radius', type=float, help='circle radius (default: from the reference)')
    ap.add_argument('--no-figures', action='store_true')
    opts = ap.parse_args(argv)
    try:
        problems = contract_problems(opts.bag)
        if problems:
            raise BagError(f'{opts.bag}: ' + '; '.join(problems))
        run = load_run(opts.bag)
        if run.missing:
            print(f'note: {run.describe_missing()}', file=sys.stderr)
        result, aligned = analyse(
            run,
            opts.scenario,
            steady_from_s=opts.steady_from,
            target=tuple(opts.target) if opts.target else None,
            radius_m=opts.radius,
        )
        out = opts.out or opts.bag.with_name(opts.bag.stem + '_analysis')
        title = ' / '.join(str(result[k]) for k in ('scenario', 'controller', 'profile') if result.get(k) is not None)
        result['figures'] = [] if opts.no_figures else make_figures(run, aligned, out, title)
        out.mkdir(parents=True, exist_ok=True)
        (out / 'metrics.json').write_text(json.dumps(result, indent=2, allow_nan=False) + '\n')
    except (BagError, ValueError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    for line in integrity_lines(result):
        print(line)
    if opts.json:
        print(json.dumps(result, allow_nan=False))
    else:
        from .summary import lines  # here, not at the top: summary imports report, which imports this module

        for line in lines(result):
            print(line)
    return 0


if __name__ == '__main__':
    sys.exit(main())
