"""Studies: a spec's grid of headless closed-loop runs on Dask distributed.

    python -m ballplate_bringup.sweep SPEC.yaml [--workers N] [--scheduler ADDRESS] [--out DIR]
                                               [--resume] [--dry-run] [--quiet]
    ros2 run ballplate_bringup sweep ...        scripts/sweep.sh ...

The spec (ballplate_bringup.sweep_spec, docs/sweeps.md) is checked and expanded into rows before
anything runs. Each row is one task: ``run_row`` runs the headless loop of
ballplate_bringup.experiment for it and returns its result row, a pure function of the row
(seeded sensor noise and NN weights, the plant draw's factors in the row), so the results do not
depend on how many workers ran them or in which order.

Engine: with no --scheduler a LocalCluster on 127.0.0.1 (one single-threaded worker process per
core, or --workers N; the dashboard, where bokeh is installed, on 127.0.0.1 too); with
--scheduler tcp://HOST:8786 the tasks go to a running cluster (docs/sweeps.md, "On a cluster").
A worker that dies is replaced and its task run again (Dask); a task that kills its worker
three times becomes a row with the error.

Output in --out (default studies/out/<spec name>): spec.yaml (the spec as run), rows.jsonl (each
result appended as it arrives: what --resume reads), results.parquet and results.csv (one row per
run, in the spec's order: every axis value, every metric, status ok/diverged/error, error text,
wall time, worker), summary.md and figures (ballplate_bringup.sweep_report). Exit 0 when every
run has a row and none raised (a diverged run is a result); 1 when some run raised; 2 for a bad
spec or option (nothing run).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ballplate_bringup.sweep_spec import Spec, SpecError, expand, load_spec, row_configs, scenario_params

REPO_STUDIES = 'studies/out'
ROWS_FILE = 'rows.jsonl'
#: result columns after the axis columns, in this order
METRIC_COLUMNS = (
    'rms_tracking_m',
    'rms_radial_m',
    'mean_radial_error_m',
    'radius_m',
    'steady_state_error_m',
    'max_error_m',
    'final_x_m',
    'final_y_m',
    'settling_time_s',
    'overshoot_m',
    'n_samples',
    'simulated_s',
)
STATUS_COLUMNS = ('status', 'error', 'wall_time_s', 'worker')
#: how long a study on an external scheduler waits for its first worker
WORKER_WAIT_S = 60.0


# ----------------------------------------------------------------------------- one run
def scaled_plant(plant, absolute: Mapping[str, float], factors: Mapping[str, float]):
    """The plant with some values set and some multiplied. A ball whose mass or radius is drawn and
    whose inertia is not keeps I_b / (m_b r^2): a solid ball stays a solid ball."""
    values = plant.to_mapping()
    values.update(absolute)
    ratio = values['I_b'] / (values['m_b'] * values['r'] ** 2)
    for name, factor in factors.items():
        values[name] = values[name] * factor
    if ('m_b' in factors or 'r' in factors) and 'I_b' not in factors and 'I_b' not in absolute:
        values['I_b'] = ratio * values['m_b'] * values['r'] ** 2
    return type(plant).from_mapping(values)


def run_arguments(row: Mapping[str, Any]) -> dict[str, Any]:
    """The keyword arguments of ballplate_bringup.experiment.run for a row: its scenario with the
    row's duration and parameters, the profile's plant with the row's plant values and drawn
    factors, the controller, seed, period and per-axis configurations."""
    from ballplate_bringup.experiment import plant_for_profile
    from ballplate_common.scenarios import get_scenario

    scenario = get_scenario(row['scenario'])
    if row.get('duration_s') is not None:
        scenario = scenario.with_overrides(duration_s=row['duration_s'])
    scenario = scenario.with_overrides(**scenario_params(row))
    absolute = {k.split('.', 1)[1]: v for k, v in row.items() if k.startswith('plant_set.')}
    factors = {k.split('.', 1)[1]: v for k, v in row.items() if k.startswith('factor.') and v is not None}
    configs = row_configs(row)
    return {
        'scenario': scenario,
        'controller': row['controller'],
        'profile': row['profile'],
        'seed': int(row['seed']),
        'control_period': float(row['control_period_s']),
        'plant': scaled_plant(plant_for_profile(row['profile']), absolute, factors),
        'config_x': configs['x'],
        'config_y': configs['y'],
    }


def run_row(row: Mapping[str, Any]) -> dict[str, Any]:
    """One run of a study: the row with its results. Never raises: an error is the row's status."""
    from ballplate_bringup.experiment import run

    started = time.monotonic()
    out: dict[str, Any] = dict(row)
    out.update({key: None for key in METRIC_COLUMNS})
    status, error = 'ok', None
    try:
        result = run(**run_arguments(row))
        m = result.metrics
        final = m.get('final_position_m') or (None, None)
        out.update({key: m.get(key) for key in METRIC_COLUMNS if key in m})
        out.update(final_x_m=final[0], final_y_m=final[1], simulated_s=float(result.series['t'][-1]))
        if m.get('diverged'):
            status = 'diverged'
            error = f'the ball left the plate at t = {out["simulated_s"]:.2f} s'
    except Exception as exc:  # a run that raises is a row with its error, never a crashed study
        status, error = 'error', f'{type(exc).__name__}: {exc}'
    out.update(
        status=status,
        error=error,
        wall_time_s=round(time.monotonic() - started, 3),
        worker=f'{socket.gethostname()}:{os.getpid()}',
    )
    return out


# ----------------------------------------------------------------------------- the engine
def local_cluster(workers: int):
    """A LocalCluster on loopback: `workers` single-threaded processes (numpy threads pinned to 1
    so that N workers use N cores)."""
    import dask
    from distributed import LocalCluster

    dask.config.set({'distributed.worker.daemon': False})
    return LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host='127.0.0.1',
        # Dask's usual dashboard port where bokeh can serve it; else only its small HTTP endpoint
        # (health, metrics), on a free port. Either way on loopback.
        dashboard_address='127.0.0.1:8787' if _has_dashboard() else '127.0.0.1:0',
        silence_logs=40,  # logging.ERROR: the progress line is the study's output
        env={'OMP_NUM_THREADS': '1', 'OPENBLAS_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1'},
    )


def connect(scheduler: str | None, workers: int):
    """(client, cluster or None, how to describe the engine)."""
    from distributed import Client

    if scheduler:
        client = Client(scheduler, timeout='30s')
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError:
            client.close()
            raise RuntimeError(f'no worker joined the scheduler at {scheduler} within {WORKER_WAIT_S:.0f} s') from None
        n = len(client.scheduler_info(n_workers=-1)['workers'])
        return client, None, f'scheduler {scheduler} ({n} workers now)'
    cluster = local_cluster(workers)
    client = Client(cluster)
    dash = f', dashboard {client.dashboard_link}' if _has_dashboard() else ''
    return client, cluster, f'local cluster on 127.0.0.1, {workers} workers{dash}'


def _has_dashboard() -> bool:
    """Dask serves its dashboard only where bokeh is installed (not a requirement of ballplate)."""
    import importlib.util

    return importlib.util.find_spec('bokeh') is not None


def execute(rows: Sequence[Mapping[str, Any]], client, on_result: Callable[[dict], None]) -> None:
    """Submit every row as a task; call on_result with each result row as it arrives. A task that
    Dask gave up on (it killed workers repeatedly) comes back as an error row."""
    from distributed import as_completed

    futures = {client.submit(run_row, dict(row), key=f'run-{row["run_id"]}', pure=False): row for row in rows}
    for future in as_completed(futures):
        try:
            result = future.result()
        except Exception as exc:  # KilledWorker and the like: the run is a row with the cause
            result = dict(futures[future])
            result.update({key: None for key in METRIC_COLUMNS})
            result.update(status='error', error=f'{type(exc).__name__}: {exc}', wall_time_s=None, worker=None)
        future.release()
        on_result(result)


def run_serially(rows: Iterable[Mapping[str, Any]], on_result: Callable[[dict], None]) -> None:
    """The same rows in this process, one after another (the engine's baseline, bench/bench_sweep.py)."""
    for row in rows:
        on_result(run_row(row))


class Progress:
    """A progress bar on stderr: redrawn in place on a terminal, a line every 10 % otherwise."""

    def __init__(self, total: int, done: int = 0, quiet: bool = False) -> None:
        self.total, self.done, self.failed, self.quiet = total, done, 0, quiet
        self.started = time.monotonic()
        self.tty = sys.stderr.isatty()
        self.last_tenth = -1
        self.first = done

    def step(self, result: Mapping[str, Any]) -> None:
        self.done += 1
        self.failed += result.get('status') != 'ok'
        if self.quiet:
            return
        fraction = self.done / self.total if self.total else 1.0
        if not self.tty and int(fraction * 10) == self.last_tenth and self.done < self.total:
            return
        self.last_tenth = int(fraction * 10)
        elapsed = time.monotonic() - self.started
        ran = self.done - self.first
        eta = elapsed / ran * (self.total - self.done) if ran else math.nan
        bar = '#' * int(fraction * 30)
        text = f'[{bar:<30}] {self.done}/{self.total} runs, {self.failed} not ok, {elapsed:.0f} s' + (
            f', ~{eta:.0f} s left' if self.done < self.total else ''
        )
        print(('\r' + text) if self.tty else text, end='' if self.tty else '\n', file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty and not self.quiet:
            print(file=sys.stderr)


# ----------------------------------------------------------------------------- results
def read_rows(path: Path) -> dict[str, dict]:
    """Result rows of an earlier (maybe interrupted) study, by run_id; a torn last line is ignored."""
    done: dict[str, dict] = {}
    if not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # the line being written when the study was stopped
        done[row['run_id']] = row
    return done


def columns_of(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    axes = list(rows[0]) if rows else []
    axes = [c for c in axes if c not in METRIC_COLUMNS and c not in STATUS_COLUMNS]
    return axes + list(METRIC_COLUMNS) + list(STATUS_COLUMNS)


def write_tables(rows: Sequence[Mapping[str, Any]], out: Path) -> list[Path]:
    """results.parquet and results.csv, one row per run in the spec's order (floats exact in both:
    the CSV holds Python's shortest round-trip repr)."""
    import csv

    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = columns_of(rows)
    data = {c: [_cell(r.get(c)) for r in rows] for c in columns}
    table = pa.table({c: pa.array(v, type=_arrow_type(v)) for c, v in data.items()})
    pq.write_table(table, out / 'results.parquet')
    with open(out / 'results.csv', 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(columns)
        for r in rows:
            writer.writerow(['' if r.get(c) is None else _csv(r.get(c)) for c in columns])
    return [out / 'results.parquet', out / 'results.csv']


def _cell(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, (list, tuple, dict)) else value


def _csv(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    return json.dumps(value) if isinstance(value, (list, tuple, dict)) else str(value)


def _arrow_type(values: list):
    import pyarrow as pa

    kinds = {type(v) for v in values if v is not None}
    if not kinds:
        return pa.null()
    if kinds <= {bool}:
        return pa.bool_()
    if kinds <= {int}:
        return pa.int64()
    if kinds <= {int, float}:
        return pa.float64()
    return pa.string()


def read_table(path: Path) -> list[dict]:
    """The rows of a results.parquet, as dicts (lists decoded), for reports and tests."""
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


# ----------------------------------------------------------------------------- the study
def study(
    spec: Spec,
    spec_text: str,
    out: Path,
    *,
    workers: int,
    scheduler: str | None = None,
    resume: bool = False,
    quiet: bool = False,
    report: bool = True,
) -> dict[str, Any]:
    """Run a checked spec into `out`; the study's facts (also out/study.json)."""
    rows = expand(spec)
    out.mkdir(parents=True, exist_ok=True)
    rows_path = out / ROWS_FILE
    earlier = read_rows(rows_path)
    if earlier and not resume:
        raise SpecError(
            f'{out} holds results of a study ({len(earlier)} runs): --resume to continue it, or another --out'
        )
    (out / 'spec.yaml').write_text(spec_text)
    by_id = {row['run_id']: row for row in rows}
    results: dict[str, dict] = {rid: r for rid, r in earlier.items() if rid in by_id}
    todo = [row for row in rows if row['run_id'] not in results]
    progress = Progress(len(rows), len(results), quiet)
    started = time.monotonic()
    engine = 'nothing to run'
    with open(rows_path, 'a') as sink:

        def keep(result: dict) -> None:
            sink.write(json.dumps(result, allow_nan=True) + '\n')
            sink.flush()
            results[result['run_id']] = result
            progress.step(result)

        if todo:
            client, cluster, engine = connect(scheduler, workers)
            if not quiet:
                print(
                    f'sweep: {len(rows)} runs ({len(results)} already done), {engine}',
                    file=sys.stderr,
                    flush=True,
                )
            try:
                execute(todo, client, keep)
            finally:
                progress.close()
                client.close()
                if cluster is not None:
                    cluster.close()
    ordered = [results[row['run_id']] for row in rows]
    files = write_tables(ordered, out)
    counts = {s: sum(r['status'] == s for r in ordered) for s in ('ok', 'diverged', 'error')}
    facts: dict[str, Any] = {
        'spec': spec.name,
        'runs': len(rows),
        'reused': len(rows) - len(todo),
        'counts': counts,
        'engine': engine,
        'wall_time_s': round(time.monotonic() - started, 2),
        'files': [str(f) for f in files],
    }
    if report:
        from ballplate_bringup.sweep_report import write_report

        facts['files'] += [str(f) for f in write_report(spec, ordered, out)]
    (out / 'study.json').write_text(json.dumps(facts, indent=2) + '\n')
    return facts


def default_out(spec: Spec) -> Path:
    return Path(REPO_STUDIES) / spec.name


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog='python -m ballplate_bringup.sweep', description='Run a study (a spec of closed-loop runs) on Dask.'
    )
    ap.add_argument('spec', help='the study, YAML (docs/sweeps.md)')
    ap.add_argument(
        '--workers', type=_positive_int, default=os.cpu_count() or 1, help='local cluster size (default: one per core)'
    )
    ap.add_argument('--scheduler', help='a running Dask scheduler, e.g. tcp://HOST:8786 (default: a local cluster)')
    ap.add_argument('--out', type=Path, help=f'output directory (default: {REPO_STUDIES}/<spec name>)')
    ap.add_argument('--resume', action='store_true', help='continue a study in --out: skip the runs it has')
    ap.add_argument('--dry-run', action='store_true', help='check the spec and print its runs; run nothing')
    ap.add_argument('--quiet', action='store_true', help='no progress on stderr')
    return ap


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not an integer') from None
    if value < 1:
        raise argparse.ArgumentTypeError(f'{value} must be >= 1')
    return value


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.scheduler and '--workers' in (argv if argv is not None else sys.argv[1:]):
        print(
            'error: --workers sizes the local cluster; with --scheduler the cluster has its own workers',
            file=sys.stderr,
        )
        return 2
    try:
        spec = load_spec(args.spec)
        rows = expand(spec)
    except SpecError as exc:
        print(f'error: {args.spec}: {exc}', file=sys.stderr)
        return 2
    if args.dry_run:
        for row in rows:
            print(json.dumps({k: v for k, v in row.items() if v is not None}))
        print(f'{len(rows)} runs', file=sys.stderr)
        return 0
    out = args.out or default_out(spec)
    try:
        facts = study(
            spec,
            Path(args.spec).read_text(),
            out,
            workers=args.workers,
            scheduler=args.scheduler,
            resume=args.resume,
            quiet=args.quiet,
        )
    except SpecError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        kept = len(read_rows(out / ROWS_FILE))
        print(
            f'\nsweep: interrupted; {kept} of {len(rows)} runs kept in {out / ROWS_FILE}: '
            f'--resume --out {out} continues the study',
            file=sys.stderr,
        )
        return 130
    except (RuntimeError, OSError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    c = facts['counts']
    done = f'{c["ok"]} ok, {c["diverged"]} diverged, {c["error"]} errors'
    print(f'sweep: {facts["runs"]} runs ({facts["reused"]} reused): {done}')
    for path in facts['files']:
        print(f'wrote {path}')
    if c['error']:
        bad = [r for r in read_table(out / 'results.parquet') if r['status'] == 'error']
        print(f'error: {len(bad)} runs raised; the first: row {bad[0]["row"]}: {bad[0]["error"]}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
