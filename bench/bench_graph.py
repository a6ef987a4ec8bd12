"""Whole-graph benchmark: lockstep real-time factor and real-time command latency.

    python bench/bench_graph.py [--duration S] [--realtime-duration S] [--executors single,events]

Each figure comes from a real scripts/sim.sh run (five processes, DDS on loopback):

* lockstep: simulated seconds per wall second, and the wall time from the simulator publishing a
  sample to it holding both commands for it (p50/p99), per executor (BALLPLATE_EXECUTOR);
* real time: the latency from a sample's stamp to the simulator receiving its command, p50/p99
  over every command of the run (2 per sample at 100 Hz).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SIM_SH = REPO / 'scripts' / 'sim.sh'
FINISHED = re.compile(r'\(([\d.]+)x real time\).*graph answer p50 ([\d.]+) ms, p99 ([\d.]+) ms')


def run(args, env_extra=None, out=None):
    env = dict(os.environ, **(env_extra or {}))
    proc = subprocess.run([str(SIM_SH), *args, '--out', str(out)], env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f'sim.sh failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}')
    return (Path(out) / 'logs' / 'sim.log').read_text()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration', type=float, default=20.0, help='lockstep simulated seconds')
    ap.add_argument(
        '--realtime-duration', type=float, default=30.0, help='real-time run seconds (>= 25 for 5000 commands)'
    )
    ap.add_argument('--executors', default='single,events')
    ap.add_argument('--scenario', default='circle')
    opts = ap.parse_args(argv)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for executor in opts.executors.split(','):
            log = run(
                ['--scenario', opts.scenario, '--controller', 'aflnn', '--duration', str(opts.duration)],
                {'BALLPLATE_EXECUTOR': executor},
                Path(tmp) / f'lockstep_{executor}',
            )
            match = FINISHED.search(log)
            if match is None:
                raise RuntimeError(f'no summary line in the simulator log of the {executor} run:\n{log[-2000:]}')
            factor, p50, p99 = (float(v) for v in match.groups())
            results[f'lockstep_{executor}'] = {'real_time_factor': factor, 'answer_p50_ms': p50, 'answer_p99_ms': p99}
            print(
                f'lockstep, {executor:6s} executor: {factor:.1f}x real time; sample -> both commands '
                f'p50 {p50:.2f} ms, p99 {p99:.2f} ms',
                flush=True,
            )
        report = Path(tmp) / 'latency.json'
        params = Path(tmp) / 'latency.yaml'
        params.write_text(f'sim:\n  ros__parameters:\n    latency_report: {report}\n')
        run(
            [
                '--scenario',
                opts.scenario,
                '--controller',
                'aflnn',
                '--realtime',
                '--duration',
                str(opts.realtime_duration),
                '--params',
                str(params),
            ],
            None,
            Path(tmp) / 'realtime',
        )
        latency = json.loads(report.read_text())
        results['realtime'] = latency
        print(
            f'real time, {os.environ.get("BALLPLATE_EXECUTOR", "events")} executor: stamp -> command at the '
            f'simulator over {latency["samples"]} commands: p50 {latency["p50_ms"]:.2f} ms, '
            f'p90 {latency["p90_ms"]:.2f} ms, p99 {latency["p99_ms"]:.2f} ms, max {latency["max_ms"]:.2f} ms'
        )
    print(json.dumps(results))
    return 0


if __name__ == '__main__':
    sys.exit(main())
