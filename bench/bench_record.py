"""Recorder throughput and lag: synthetic publisher -> recorder_node -> MCAP, over loopback DDS.

For each rate (messages/s on each of 3 topics, one best-effort) prints published vs recorded
counts, the delay from publish (header stamp) to write (log time) as p50/p99/max in ms, and the
recorder process's CPU time per recorded message (µs; from /proc, start-up excluded), per
executor the recorder spins (BALLPLATE_EXECUTOR).

    python bench/bench_record.py [--rates 500 1000 2000] [--duration 3] [--executors events,single]

Images (issue 11, item 7): ``--images S`` runs ``scripts/sim.sh --camera --realtime
--record-images --duration S`` once per ``--compressions`` entry (codec[:level], the recorder's
compression parameters through a --params file) and prints frames published (the simulator's
count) and recorded, what DDS reported lost, the bag's MB per simulated second (= MB/s
sustained in real time) and the recorder's CPU per frame (its process CPU from the start gate
to the end, all topics, over the frames; and the part spent compressing).
``--open-loop`` uses ``--camera-open-loop`` (the same frames, the loop on the simulator's
ball/state: a loaded machine makes a real-time camera-in-the-loop run lose the ball, and the
simulator then ends the run). ``--recompress BAG`` re-chunks the camera frames of a recorded bag offline with each
codec,
level and chunk size: the size ratio and the CPU per frame of the compressor alone.

    python bench/bench_record.py --images 60 [--open-loop] --compressions none lz4 zstd:1 zstd:3
    python bench/bench_record.py --recompress out/.../run.mcap
"""

import argparse
import json
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ballplate_common.testing import cpu_seconds, loopback_env
from ballplate_record.bag import read_records


def run_once(rate: float, duration: float, workdir: Path, executor: str) -> dict:
    env = loopback_env(BALLPLATE_EXECUTOR=executor, ROS_DOMAIN_ID=str(random.randint(100, 200)), PYTHONUNBUFFERED='1')
    bag = workdir / f'bench_{int(rate)}_{executor}.mcap'
    log = workdir / f'recorder_{int(rate)}_{executor}.log'
    rec = subprocess.Popen(
        [sys.executable, '-m', 'ballplate_record.recorder_node', '--ros-args', '-p', f'output:={bag}'],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=open(log, 'w'),
    )
    try:
        deadline = time.monotonic() + 60
        while 'recording to' not in log.read_text():  # imports and set-up done
            if time.monotonic() > deadline or rec.poll() is not None:
                raise SystemExit(f'recorder did not start: {log.read_text()}')
            time.sleep(0.05)
        cpu_start = cpu_seconds(rec.pid)
        pub = subprocess.run(
            [
                sys.executable,
                '-m',
                'ballplate_record.synthetic',
                '--mode',
                'count',
                '--rate',
                str(rate),
                '--duration',
                str(duration),
                '--linger',
                '1',
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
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
    return {
        'rate_per_topic': rate,
        'published': sum(published.values()),
        'recorded': recorded,
        'achieved_msgs_per_s': sum(published.values()) / span,
        'delay_ms_p50': float(np.percentile(d, 50)),
        'delay_ms_p99': float(np.percentile(d, 99)),
        'delay_ms_max': float(d.max()),
        'bytes': bag.stat().st_size,
        'cpu_us_per_msg': cpu / max(recorded, 1) * 1e6,
        'executor': executor,
    }


REPO = Path(__file__).resolve().parents[1]
IMAGE_TOPIC = '/camera/image_raw'


def image_run(
    seconds: float, compression: str, workdir: Path, open_loop: bool = False, scenario: str = 'circle'
) -> dict:
    """One sim.sh --camera --realtime --record-images run with the recorder's compression set."""
    codec, _, level = compression.partition(':')
    out = workdir / compression.replace(':', '_')
    params = workdir / f'{out.name}.yaml'
    params.write_text(
        f'recorder:\n  ros__parameters:\n    compression: {codec}\n    compression_level: {int(level or 0)}\n'
    )
    env = loopback_env(ROS_DOMAIN_ID=str(random.randint(100, 200)))
    proc = subprocess.run(
        [
            str(REPO / 'scripts' / 'sim.sh'),
            '--scenario',
            scenario,
            '--duration',
            str(seconds),
            '--camera-open-loop' if open_loop else '--camera',
            '--realtime',
            '--record-images',
            '--params',
            str(params),
            '--out',
            str(out),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=seconds * 10 + 300,
    )
    sim_log = (out / 'logs' / 'sim.log').read_text()
    rec_log = (out / 'logs' / 'recorder.log').read_text()
    published = re.search(r"'frames': (\d+)", sim_log)
    cpu = re.search(r'([\d.]+) s since the start gate opened, ([\d.]+) s of it compressing', rec_log)
    raw, messages = read_records(out / 'run.mcap')
    recorded = sum(1 for ch, _ in messages if ch.topic == IMAGE_TOPIC)
    summary = raw.metadata.get('ballplate_record', {})
    frames = max(recorded, 1)
    return {
        'compression': compression,
        'exit': proc.returncode,
        'published': int(published.group(1)) if published else -1,
        'recorded': recorded,
        'dds_lost': json.loads(summary.get('lost', '{}')).get(IMAGE_TOPIC, 0),
        'mb_per_s': (out / 'run.mcap').stat().st_size / 1e6 / seconds,
        'cpu_ms_per_frame': float(cpu.group(1)) / frames * 1e3 if cpu else float('nan'),
        'compress_ms_per_frame': float(cpu.group(2)) / frames * 1e3 if cpu else float('nan'),
    }


def recompress(bag: Path) -> None:
    import lz4.frame
    import zstandard

    raw, messages = read_records(bag)
    frames = [bytes(m.data) for ch, m in messages if ch.topic == IMAGE_TOPIC]
    if not frames:
        raise SystemExit(f'{bag}: no {IMAGE_TOPIC} (record with --record-images)')
    total = sum(len(f) for f in frames)
    print(f'{len(frames)} frames of {len(frames[0])} bytes; 120 Hz = {len(frames[0]) * 120 / 1e6:.1f} MB/s raw')
    codecs = [
        ('lz4', lz4.frame.compress),
        ('zstd:-3', zstandard.ZstdCompressor(level=-3).compress),
        ('zstd:1', zstandard.ZstdCompressor(level=1).compress),
        ('zstd:3', zstandard.ZstdCompressor(level=3).compress),
        ('zstd:6', zstandard.ZstdCompressor(level=6).compress),
    ]
    print(f'{"chunk":>7} {"codec":>8} {"ratio":>6} {"MB/s at 120 Hz":>15} {"CPU ms/frame":>13}')
    for size in (1 << 20, 4 << 20):
        chunks, current, n = [], [], 0
        for f in frames:
            current.append(f)
            n += len(f)
            if n > size:
                chunks.append(b''.join(current))
                current, n = [], 0
        if current:
            chunks.append(b''.join(current))
        for name, fn in codecs:
            t0 = time.process_time()
            out = sum(len(fn(c)) for c in chunks)
            cpu = time.process_time() - t0
            print(
                f'{size >> 20:>5}Mi {name:>8} {total / out:>6.2f} {out / len(frames) * 120 / 1e6:>15.2f} '
                f'{cpu / len(frames) * 1e3:>13.3f}',
                flush=True,
            )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rates', type=float, nargs='+', default=[500.0, 1000.0, 2000.0])
    ap.add_argument('--duration', type=float, default=3.0)
    ap.add_argument('--executors', default='events,single')
    ap.add_argument('--images', type=float, metavar='S', help='image mode: S s real-time camera runs')
    ap.add_argument('--compressions', nargs='+', default=['none', 'lz4', 'zstd:1', 'zstd:3'])
    ap.add_argument(
        '--open-loop',
        action='store_true',
        help='image mode: --camera-open-loop (the '
        'same frames; a real-time run on a loaded machine that loses the ball ends early)',
    )
    ap.add_argument('--scenario', default='circle', help='image mode: sim.sh --scenario')
    ap.add_argument('--recompress', type=Path, metavar='BAG')
    opts = ap.parse_args()
    if opts.recompress:
        recompress(opts.recompress)
        return 0
    if opts.images:
        print(
            f'{"compression":>11} {"published":>9} {"recorded":>8} {"lost":>5} {"MB/s":>6} '
            f'{"CPU ms/frame":>12} {"compress":>8}  (sim.sh --camera{"-open-loop" if opts.open_loop else ""} '
            f'--realtime --record-images --duration {opts.images:g} --scenario {opts.scenario})'
        )
        with tempfile.TemporaryDirectory() as tmp:
            for compression in opts.compressions:
                r = image_run(opts.images, compression, Path(tmp), opts.open_loop, opts.scenario)
                print(
                    f'{r["compression"]:>11} {r["published"]:>9d} {r["recorded"]:>8d} {r["dds_lost"]:>5d} '
                    f'{r["mb_per_s"]:>6.2f} {r["cpu_ms_per_frame"]:>12.3f} {r["compress_ms_per_frame"]:>8.3f}'
                    + ('' if r['exit'] == 0 else f'  (sim.sh exit {r["exit"]})'),
                    flush=True,
                )
        return 0
    print(
        f'{"executor":>8} {"rate/topic":>10} {"published":>9} {"recorded":>8} {"lost":>5} {"msg/s":>7} '
        f'{"p50 ms":>7} {"p99 ms":>7} {"max ms":>7} {"CPU us/msg":>10}'
    )
    with tempfile.TemporaryDirectory() as tmp:
        for executor in opts.executors.split(','):
            for rate in opts.rates:
                r = run_once(rate, opts.duration, Path(tmp), executor)
                print(
                    f'{executor:>8} {r["rate_per_topic"]:>10.0f} {r["published"]:>9d} {r["recorded"]:>8d} '
                    f'{r["published"] - r["recorded"]:>5d} {r["achieved_msgs_per_s"]:>7.0f} '
                    f'{r["delay_ms_p50"]:>7.2f} {r["delay_ms_p99"]:>7.2f} {r["delay_ms_max"]:>7.2f} '
                    f'{r["cpu_us_per_msg"]:>10.1f}',
                    flush=True,
                )
    return 0


if __name__ == '__main__':
    sys.exit(main())
