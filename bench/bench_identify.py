"""Identification cost and accuracy: plates drawn away from the hardware profile (every identifiable
parameter x [0.7, 1.3], offsets of random sign; tests/.../test_identify_truth.py's draw), a 60 s
excite run and a held-out circle-slow recorded from each, identified with the ball's mass and radius
given (``scripts/identify.sh excite.mcap --fix m_b=.. --fix r=.. --validate circle.mcap``).

    python bench/bench_identify.py [--draws 5] [--first 15]

Prints per draw the wall time of the identification (bag reading, fit, standard errors) against
the bag's 60 s, each identified parameter's error in standard errors and in %, what was not
identified, and the held-out circle's closed-loop RMS against the truth; then the median and
worst over the draws.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ballplate_bringup import identify as cli
from ballplate_bringup.identification import drawn_plant
from ballplate_bringup.run_bag import record_run


def one(seed: int, tmp: Path) -> dict:
    truth = drawn_plant(seed)
    excite = record_run(tmp / f'excite{seed}.mcap', truth, 'excite', seed=1)
    circle = record_run(tmp / f'circle{seed}.mcap', truth, 'circle-slow', seed=2)
    out = tmp / f'plant{seed}.yaml'
    started = time.monotonic()
    code = cli.main([excite, '--fix', f'm_b={truth.m_b!r}', '--fix', f'r={truth.r!r}', '--out', str(out)])
    wall = time.monotonic() - started
    if code != 0:
        return {'seed': seed, 'failed': code}
    report = json.loads(Path(f'{out.with_suffix("")}.report.json').read_text())
    # the held-out check apart from the fit's wall time
    code = cli.main([excite, '--fix', f'm_b={truth.m_b!r}', '--fix', f'r={truth.r!r}', '--validate', circle, '--json'])
    rows = {r['name']: r for r in report['parameters']}
    errors = {}
    for name in report['identified']:
        value, se, true = rows[name]['value'], rows[name]['std_error'], getattr(truth, name)
        errors[name] = ((value - true) / se, 100 * (value - true) / abs(true))
    return {'seed': seed, 'wall_s': wall, 'errors': errors, 'not': sorted(set(report['not_identified']) - {'m_b', 'r'})}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--draws', type=int, default=5)
    ap.add_argument('--first', type=int, default=15, help='seed of the first draw')
    args = ap.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.first, args.first + args.draws):
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
                r = one(seed, Path(tmp))
            last = [line for line in buf.getvalue().splitlines() if line.startswith('{')]
            if last:
                val = json.loads(last[-1])['validation'][0]
                r['closed_loop_mm'] = val['closed_loop_rms_mm_identified']
                r['closed_loop_start_mm'] = val['closed_loop_rms_mm_start']
            results.append(r)
            if 'failed' in r:
                print(f'draw {seed}: identify exited {r["failed"]}', flush=True)
                continue
            worst = max(r['errors'].items(), key=lambda kv: abs(kv[1][0]))
            beyond = [n for n, (z, pct) in r['errors'].items() if abs(z) > 3 and abs(pct) > 10] or 'none'
            closed, start = r.get('closed_loop_mm', float('nan')), r.get('closed_loop_start_mm', float('nan'))
            print(
                f'draw {seed}: identify {r["wall_s"]:.1f} s for a 60 s bag ({r["wall_s"] / 60:.2f} s per s); '
                f'worst {worst[0]} {worst[1][0]:+.1f} SE ({worst[1][1]:+.1f} %); beyond 10 % and 3 SE: {beyond}; '
                f'not identified: {", ".join(r["not"]) or "none"}; held-out circle {closed:.3f} mm '
                f'(start model {start:.1f} mm)',
                flush=True,
            )
    done = [r for r in results if 'failed' not in r]
    walls = np.array([r['wall_s'] for r in done])
    closed = np.array([r.get('closed_loop_mm', np.nan) for r in done])
    z = np.array([abs(e[0]) for r in done for e in r['errors'].values()])
    print(
        f'{len(done)} draws: identify wall time median {np.median(walls):.1f} s, worst {walls.max():.1f} s '
        f'(60 s bags); |error| / SE median {np.median(z):.2f}, 95th percentile {np.percentile(z, 95):.2f}, '
        f'worst {z.max():.2f}; held-out closed loop median {np.nanmedian(closed):.3f} mm, '
        f'worst {np.nanmax(closed):.3f} mm; {len(results) - len(done)} failed'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
