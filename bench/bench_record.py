"""Recorder throughput and lag: synthetic publisher -> recorder_node -> MCAP, over loopback DDS.

For each rate (messages/s on each of 3 topics, one best-effort) prints published vs recorded
counts, the delay from publish (header stamp) to write (log time) as p50/p99/max in ms, and the
recorder process's CPU time per recorded message (µs; from /proc, start-up excluded), per
executor the recorder spins (BALLPLATE_EXECUTOR).

    python bench/bench_record.py [--rates 500 1000 2000] [--duration 3] [--executors events,single]
"""
import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ballplate_record.bag import read_records


def cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')   # utime + stime


def run_once(rate: float, duration: float, workdir: Path, executor: str) -> dict:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', BALLPLATE_EXECUTOR=executor,
               ROS_DOMAIN_ID=str(random.randint(100, 200)), PYTHONUNBUFFERED='1')
    bag = workdir / f'bench_{int(rate)}_{executor}.mcap'
    log = workdir / f'recorder_{int(rate)}_{executor}.log'
    rec = subprocess.Popen([sys.executable, '-m', 'ballplate_record.recorder_node', '--ros-args',
                            '-p', f'output:={bag}'], env=env,
                           stdout=subprocess.DEVNULL, stderr=open(log, 'w'))
    try:
        deadline = time.monotonic() + 60
        while 'recording to' not in log.read_text():            # imports and set-up done
            if time.monotonic() > deadline or rec.poll() is not None:
                raise SystemExit(f'recorder did not start: {log.read_text()}')
            time.sleep(0.05)
        cpu_start = cpu_seconds(rec.pid)
        pub = subprocess.run([sys.executable, '-m', 'ballplate_record.synthetic', '--mode', 'count',
                              '--rate', str(rate), '--duration', str(duration), '--linger', '1'],
                             env=env, capture_output=True, text=True, timeout=120)
        lines = [json.loads(x) for x in pub.stdout.splitlines() if x.startswith('{')]
        published = lines[-1]
        started_ns = lines[0]['started_ns']
        cpu = cpu_seconds(rec.pid) - cpu_start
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
            'delay_ms_max': float(d.max()), 'bytes': bag.stat().st_size,
            'cpu_us_per_msg': cpu / max(recorded, 1) * 1e6, 'executor': executor}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rates', type=float, nargs='+', default=[500.0, 1000.0, 2000.0])
    ap.add_argument('--duration', type=float, default=3.0)
    ap.add_argument('--executors', default='events,single')
    opts = ap.parse_args()
    print(f'{"executor":>8} {"rate/topic":>10} {"published":>9} {"recorded":>8} {"lost":>5} {"msg/s":>7} '
          f'{"p50 ms":>7} {"p99 ms":>7} {"max ms":>7} {"CPU us/msg":>10}')
    with tempfile.TemporaryDirectory() as tmp:
        for executor in opts.executors.split(','):
            for rate in opts.rates:
                r = run_once(rate, opts.duration, Path(tmp), executor)
                print(f'{executor:>8} {r["rate_per_topic"]:>10.0f} {r["published"]:>9d} {r["recorded"]:>8d} '
                      f'{r["published"] - r["recorded"]:>5d} {r["achieved_msgs_per_s"]:>7.0f} '
                      f'{r["delay_ms_p50"]:>7.2f} {r["delay_ms_p99"]:>7.2f} {r["delay_ms_max"]:>7.2f} '
                      f'{r["cpu_us_per_msg"]:>10.1f}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
