#!/usr/bin/env python3
"""The sweep engine's throughput and overhead (ballplate_bringup.sweep on Dask distributed).

    python bench/bench_sweep.py [--runs 12] [--duration 20] [--repeat 2]

The rows are --runs 20 s circles (the paper's fast circle, AFLNN, one seed each). Measured in
one invocation, side by side:

* serial: ``sweep.run_row`` for every row in this process, one after another (no engine);
* a LocalCluster of 1 and of 2 workers (127.0.0.1, one thread each): its start-up (cluster up and
  every worker warm: imports and the plant's compiled code loaded by one short run each), then the
  rows through ``sweep.execute``, timed from the first submit to the last result.

Printed: runs per second each way, the 2-worker speed-up over 1 worker (target >= 1.8x on 2
cores), and the engine's overhead per run, (1-worker time - serial time) / serial time, as a
fraction of a 20 s circle (target <= 5 %). --repeat alternates the three rounds and reports the
median. Rows must come back identical to the serial ones (checked).
"""

from __future__ import annotations

import argparse
import statistics
import time

from ballplate_bringup import sweep
from ballplate_bringup.sweep_spec import expand, parse_spec


def rows_of(runs: int, duration: float) -> list[dict]:
    spec = parse_spec(
        {
            'scenarios': [{'name': 'circle'}],
            'controllers': ['aflnn'],
            'seeds': list(range(runs)),
            'duration': duration,
        }
    )
    return expand(spec)


def stable(rows) -> list:
    return sorted(
        ({k: v for k, v in r.items() if k not in ('wall_time_s', 'worker')} for r in rows), key=lambda r: r['row']
    )


def serial(rows) -> tuple[float, list]:
    from ballplate_control import axis_controller

    # a fresh worker has pretrained no seed yet: neither has this process (its cache is per process)
    axis_controller._PRETRAIN_CACHE.clear()
    results: list = []
    start = time.perf_counter()
    sweep.run_serially(rows, results.append)
    return time.perf_counter() - start, results


def on_cluster(rows, workers: int) -> tuple[float, float, list]:
    from distributed import Client

    start = time.perf_counter()
    cluster = sweep.local_cluster(workers)
    client = Client(cluster)
    try:
        warm = rows_of(workers, 0.05)  # one short run per worker: imports, compiled plant loaded
        futures = [
            client.submit(sweep.run_row, row, pure=False, workers=[w])
            for row, w in zip(warm, client.scheduler_info()['workers'], strict=False)
        ]
        client.gather(futures)
        startup = time.perf_counter() - start
        results: list = []
        start = time.perf_counter()
        sweep.execute(rows, client, results.append)
        return startup, time.perf_counter() - start, results
    finally:
        client.close()
        cluster.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--runs', type=int, default=12)
    ap.add_argument('--duration', type=float, default=20.0)
    ap.add_argument('--repeat', type=int, default=2)
    args = ap.parse_args()
    rows = rows_of(args.runs, args.duration)
    sweep.run_row(rows_of(1, 0.05)[0])  # this process warm too
    times: dict[str, list[float]] = {'serial': [], '1 worker': [], '2 workers': []}
    startups: dict[str, list[float]] = {'1 worker': [], '2 workers': []}
    reference = None
    for _ in range(args.repeat):
        t, results = serial(rows)
        times['serial'].append(t)
        reference = reference or stable(results)
        for workers in (1, 2):
            name = f'{workers} worker' + ('s' if workers > 1 else '')
            up, t, results = on_cluster(rows, workers)
            assert stable(results) == reference, f'{name}: rows differ from the serial ones'
            times[name].append(t)
            startups[name].append(up)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f'{args.runs} runs of a {args.duration:g} s circle (AFLNN), median of {args.repeat} alternating rounds')
    for name, t in med.items():
        extra = f', start-up {statistics.median(startups[name]):.2f} s' if name in startups else ''
        print(f'  {name:<10} {args.runs / t:6.3f} runs/s ({t / args.runs:.3f} s a run){extra}')
    print(f'  2 workers / 1 worker: {med["1 worker"] / med["2 workers"]:.2f}x (target >= 1.8x)')
    overhead = (med['1 worker'] - med['serial']) / med['serial']
    print(f'  engine overhead per run (1 worker vs serial): {overhead * 100:+.1f} % of a run (target <= 5 %)')
    print('  rows identical to the serial ones: yes')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
