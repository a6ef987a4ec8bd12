"""Recorder throughput and lag: synthetic publisher -> recorder_node -> MCAP, over loopback DDS.

For each rate (messages/s on each of 3 topics, one best-effort) prints published vs recorded
counts, and the delay from publish (header stamp) to write (log time) as p50/p99/max in ms.

    python bench/bench_record.py [--rates 500 1000 2000] [--duration 3]
"""
import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ballplate_record.bag import read_records


def run_once(rate: float, duration: float, workdir: Path) -> dict:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(random.randint(100, 200)), PYTHONUNBUFFERED='1')
    bag = workdir / f'bench_{int(rate)}.mcap'
    rec = subprocess.Popen([sys.executable, '-m', 'ballplate_record.recorder_node', '--ros-args',
                            '-p', f'output:={bag}'], env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        pub = subprocess.run([sys.executable, '-m', 'ballplate_record.synthetic', '--mode', 'count',
                              '--rate', str(rate), '--duration', str(duration), '--linger', '1'],
                             env=env, capture_output=True, text=True, timeout=120)
        lines = [json.loads(x) for x in pub.stdout.splitlines() if x.startswith('{')]
        published = lines[-1]
        started_ns = lines[0]['started_ns']
    finally:
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=30)
    raw, messages = read_records(bag)
    delays, recorded, first, last = [], 0, None, None
    for _, m in messages:
        recorded += 1
        delays.append((m.log_time - m.publish_time) * 1e-6)
        first = m.publish_time if first is None else min(first, m.publish_time)
        last = m.publish_time if last is None else max(last, m.publish_time)
    d = np.asarray(delays)
    span = (last - started_ns) * 1e-9 if last else float('nan')
    return {'rate_per_topic': rate, 'published': sum(published.values()), 'recorded': recorded,
            'achieved_msgs_per_s': sum(published.values()) / span,
            'delay_ms_p50': float(np.percentile(d, 50)), 'delay_ms_p99': float(np.percentile(d, 99)),
            'delay_ms_max': float(d.max()), 'bytes': bag.stat().st_size}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rates', type=float, nargs='+', default=[500.0, 1000.0, 2000.0])
    ap.add_argument('--duration', type=float, default=3.0)
    opts = ap.parse_args()
    print(f'{"rate/topic":>10} {"published":>9} {"recorded":>8} {"lost":>5} {"msg/s":>7} '
          f'{"p50 ms":>7} {"p99 ms":>7} {"max ms":>7}')
    with tempfile.TemporaryDirectory() as tmp:
        for rate in opts.rates:
            r = run_once(rate, opts.duration, Path(tmp))
            print(f'{r["rate_per_topic"]:>10.0f} {r["published"]:>9d} {r["recorded"]:>8d} '
                  f'{r["published"] - r["recorded"]:>5d} {r["achieved_msgs_per_s"]:>7.0f} '
                  f'{r["delay_ms_p50"]:>7.2f} {r["delay_ms_p99"]:>7.2f} {r["delay_ms_max"]:>7.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
