"""What the viewer costs the real-time loop (issue 16): the simulator's sample -> command latency
with and without the viewer, in alternating windows of one run.

    python bench/bench_viewer.py [--watch layout,all,none] [--windows 6] [--window 10] [--settle 4]

One real-time ``scripts/sim.sh`` run per watch kind (census off: the viewer comes and goes).
Within it, windows of ``--window`` seconds alternate: without the viewer, with it, without, ...,
ending without it. For a window with it, the viewer is started with the command line ``sim.sh
--view`` gives it (its ``--dry-run``: the same parameters, DDS profile and idle scheduling), and a
Foxglove-protocol client (package ``websockets``, a process of its own at normal priority)
connects:

* ``layout``: subscribed to the channels the shipped layout (docs/viewer_layout.json) shows:
  what watching a run in Foxglove costs;
* ``all``: subscribed to every channel the viewer advertises (every message crosses the bridge);
* ``none``: no client (the viewer alone: it then reads nothing).

``--client-idle`` runs the client under SCHED_IDLE, as the viewer runs: what is left is the
bridge's own cost, without the client's CPU (a Foxglove on another machine, or started idle).
``--settle`` seconds after each start or stop are not measured (the viewer's imports, the
client's subscriptions). Why one run and not a run per variant: on this 2-vCPU VM the p50 of
identical runs differed by up to x1.6 from run to run (how the processes land on the cores),
far more than the 10 % to resolve; inside one run the same processes are measured on and off.

The latency is the simulator's own series (``latency_report``: from a sample's stamp to its
command's arrival, every command). Printed per window pair: the p50 with the viewer against the
mean of the windows before and after without it (a linear drift cancels); then the median of
those ratios, and the ratio of the pooled p50s (every sample with against every sample without).
Exit 1 when a run fails.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import shlex
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SIM_SH = REPO / 'scripts' / 'sim.sh'
LAYOUT = REPO / 'docs' / 'viewer_layout.json'
URL = re.compile(r'viewer: serving (ws://\S+)')
SUBPROTOCOL = 'foxglove.sdk.v1'  #: the one foxglove-sdk 0.30 accepts (docs/viewer.md)
WATCH = ('layout', 'all', 'none')
LEAD_S = 3.0  #: after the run starts, before the first window
VIEWER_OVERHEAD_S = 10.0
CONTROL_PERIOD_S = 0.01  #: the simulator's sample period  #: allowed for a viewer's start and stop (run length)


def layout_topics() -> list[str]:
    """Every topic the shipped layout's panels name (strings of the layout that are topic names)."""

    def strings(node):
        if isinstance(node, dict):  # the 3D panel's topics are keys
            for key, value in node.items():
                yield key
                yield from strings(value)
        elif isinstance(node, list):
            for value in node:
                yield from strings(value)
        elif isinstance(node, str):
            yield node

    # a panel names a topic alone ('/viewer/scene') or as a message path's start
    # ('/ball/state.pose.pose.position.x', '/controller/x/internals.position[1]')
    found = {m.group(0) for t in strings(json.loads(LAYOUT.read_text())) if (m := re.match(r'(/[a-z_]+)+', t))}
    return sorted(found)


# ----------------------------------------------------------------------------- the client
def client_main(url: str, topics: set[str] | None = None) -> int:
    """Watch everything (or the channels of `topics`) until the server closes the connection;
    print the message count."""
    import websockets
    from websockets.typing import Subprotocol

    async def run() -> int:
        received = 0
        async with websockets.connect(
            url, subprotocols=[Subprotocol(SUBPROTOCOL)], max_size=None, open_timeout=10
        ) as ws:
            subscribed: set[int] = set()
            try:
                async for msg in ws:
                    if isinstance(msg, str):
                        op = json.loads(msg)
                        if op.get('op') == 'advertise':
                            new = [
                                c['id']
                                for c in op['channels']
                                if c['id'] not in subscribed and (topics is None or c['topic'] in topics)
                            ]
                            subscribed.update(new)
                            if new:
                                subs = [{'id': c, 'channelId': c} for c in new]
                                await ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))
                    else:
                        received += 1
            except websockets.ConnectionClosed:
                pass
        return received

    print(asyncio.run(run()), flush=True)
    return 0


# ----------------------------------------------------------------------------- one run
def viewer_command(args: list[str], out: Path, env: dict) -> list[str]:
    """The viewer's command line as ``sim.sh ARGS --view`` starts it (its --dry-run line)."""
    proc = subprocess.run(
        [str(SIM_SH), *args, '--view', '--out', str(out), '--dry-run'], env=env, capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise SystemExit(f'sim.sh --dry-run failed:\n{proc.stdout}{proc.stderr}')
    lines = [line for line in proc.stdout.splitlines() if re.search(r'(/|\s)viewer(\s|$)', line.split('--ros-args')[0])]
    if len(lines) != 1:
        raise SystemExit('no single viewer line in the dry run:\n' + proc.stdout)
    return shlex.split(lines[0])


def _idle() -> None:
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


class Viewer:
    """The viewer (and a client) for one window."""

    def __init__(self, command: list[str], env: dict, log: Path, watch: str, client_idle: bool = False):
        self.log = log
        with log.open('w') as stream:  # the child keeps its own descriptor
            self.proc = subprocess.Popen(command, env=env, stdout=stream, stderr=subprocess.STDOUT)
        self.client: subprocess.Popen | None = None
        self.received = 0
        deadline = time.monotonic() + 30
        url = None
        while url is None:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.proc.kill()
                raise SystemExit(f'the viewer printed no URL ({log}):\n{log.read_text()[-2000:]}')
            time.sleep(0.1)
            match = URL.search(log.read_text(errors='replace'))
            url = match.group(1) if match else None
        if watch != 'none':
            topics = ['--topics', ','.join(layout_topics())] if watch == 'layout' else []
            self.client = subprocess.Popen(
                [sys.executable, __file__, '--client', url, *topics],
                stdout=subprocess.PIPE,
                text=True,
                # --client-idle: the client (what Foxglove would be) under SCHED_IDLE, out of the
                # loop's way: what is left is the bridge's own cost
                preexec_fn=_idle if client_idle else None,  # noqa: PLW1509 - one system call
            )

    def cpu_s(self) -> float:
        """The viewer's CPU time so far (user + system, every thread), s."""
        fields = Path(f'/proc/{self.proc.pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.client is not None:
            try:
                got, _ = self.client.communicate(timeout=15)
                self.received = int(got.strip() or 0)
            except (subprocess.TimeoutExpired, ValueError):
                self.client.kill()
                self.client.communicate()


def one_run(opts, tmp: Path, watch: str) -> dict:
    from ballplate_common.testing import graph_env

    # the viewer comes and goes: no census. Kept as it is: the domain's claim lives as long as it
    env = graph_env(BALLPLATE_EXPECTED_NODES='0')
    report = tmp / 'latency.json'
    params = tmp / 'params.yaml'
    params.write_text(
        f'sim:\n  ros__parameters:\n    latency_report: {report}\nviewer:\n  ros__parameters:\n    port: 0\n'
    )
    windows = 2 * opts.windows + 1  # without, with, ..., without
    # and for each window with the viewer its start (until its URL) and stop (some seconds each):
    # the run must outlast the last window (the simulator's end is the run's end)
    duration = LEAD_S + windows * (opts.settle + opts.window) + opts.windows * VIEWER_OVERHEAD_S + 10.0
    args = ['--scenario', opts.scenario, '--controller', 'aflnn', '--realtime', '--params', str(params)]
    command = viewer_command([*args, '--duration', f'{duration:.1f}'], tmp / 'dry', env)
    out = tmp / 'run'
    run = subprocess.Popen(
        [str(SIM_SH), *args, '--duration', f'{duration:.1f}', '--out', str(out)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        return _windows(opts, tmp, watch, env, command, run, out, report, windows, duration)
    finally:  # a failure leaves no run behind (sim.sh stops its nodes on SIGTERM)
        if run.poll() is None:
            run.terminate()
            run.communicate(timeout=60)


def _windows(opts, tmp: Path, watch: str, env, command, run, out: Path, report: Path, windows: int, duration: float):
    """The windows of one run (one_run's), and their latencies."""
    sim_log = out / 'logs' / 'sim.log'
    deadline = time.monotonic() + 90
    while not (sim_log.exists() and 'graph ready' in sim_log.read_text(errors='replace')):
        if time.monotonic() > deadline or run.poll() is not None:
            run.kill()
            raise SystemExit('the run did not start:\n' + (run.communicate()[0] or ''))
        time.sleep(0.1)
    time.sleep(LEAD_S)
    # (with the viewer, start ns, end ns, client messages, the viewer's CPU in cores)
    spans: list[tuple[bool, int, int, int, float]] = []
    for k in range(windows):
        with_viewer = k % 2 == 1
        viewer = Viewer(command, env, tmp / f'viewer{k}.log', watch, opts.client_idle) if with_viewer else None
        try:
            time.sleep(opts.settle)
            start = time.time_ns()
            cpu_start = viewer.cpu_s() if viewer is not None else 0.0
            time.sleep(opts.window)
            end = time.time_ns()
            cpu = (viewer.cpu_s() - cpu_start) / ((end - start) / 1e9) if viewer is not None else 0.0
        finally:
            if viewer is not None:
                viewer.stop()
        received = viewer.received if viewer is not None else 0
        spans.append((with_viewer, start, end, received, cpu))
    text, _ = run.communicate(timeout=duration + 120)
    if run.returncode != 0:
        raise SystemExit(f'sim.sh failed ({run.returncode}):\n{text}')
    series = json.loads(report.read_text())
    stamps, latencies = np.array(series['stamps_ns']), np.array(series['latencies_ns']) * 1e-6
    rows = []
    for with_viewer, start, end, received, cpu in spans:
        inside = latencies[(stamps >= start) & (stamps < end)]
        expected = 2 * (end - start) / 1e9 / CONTROL_PERIOD_S  # two joints' commands
        if inside.size < 0.9 * expected:
            raise SystemExit(f'a window held {inside.size} of {expected:.0f} commands: the run did not cover it')
        rows.append(
            dict(
                viewer=with_viewer,
                samples=int(inside.size),
                p50_ms=float(np.percentile(inside, 50)),
                p99_ms=float(np.percentile(inside, 99)),
                client_messages=received,
                viewer_cpu=cpu,
            )
        )
    return {'watch': watch, 'windows': rows, 'spans': spans}


def summarise(result: dict) -> dict:
    rows = result['windows']
    r50, r99 = [], []
    for k in range(1, len(rows), 2):  # each window with the viewer against its neighbours without
        before, on, after = rows[k - 1], rows[k], rows[k + 1]
        r50.append(on['p50_ms'] / ((before['p50_ms'] + after['p50_ms']) / 2))
        r99.append(on['p99_ms'] / ((before['p99_ms'] + after['p99_ms']) / 2))
    return {
        'p50_ratios': r50,
        'p99_ratios': r99,
        'p50_ratio': statistics.median(r50),
        'p99_ratio': statistics.median(r99),
        'off_p50_ms': statistics.median(r['p50_ms'] for r in rows if not r['viewer']),
        'on_p50_ms': statistics.median(r['p50_ms'] for r in rows if r['viewer']),
        'client_messages': statistics.median(r['client_messages'] for r in rows if r['viewer']),
        'viewer_cpu': statistics.median(r['viewer_cpu'] for r in rows if r['viewer']),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--watch', default='layout,all,none', help=f'comma-separated, of {", ".join(WATCH)}')
    ap.add_argument('--windows', type=int, default=6, help='windows with the viewer per run')
    ap.add_argument('--window', type=float, default=10.0, help='measured seconds per window')
    ap.add_argument('--settle', type=float, default=4.0, help='seconds after each start or stop, not measured')
    ap.add_argument('--scenario', default='circle')
    ap.add_argument(
        '--client-idle', action='store_true', help="the client's process under SCHED_IDLE (the bridge's own cost)"
    )
    ap.add_argument('--client', metavar='URL', help=argparse.SUPPRESS)  # this script as the client
    ap.add_argument('--topics', help=argparse.SUPPRESS)  # the client's channels (default: all)
    opts = ap.parse_args(argv)
    if opts.client:
        return client_main(opts.client, set(opts.topics.split(',')) if opts.topics else None)
    kinds = [w for w in opts.watch.split(',') if w]
    if not kinds or any(w not in WATCH for w in kinds) or opts.windows < 1:
        ap.error(f'--watch: some of {", ".join(WATCH)}; --windows >= 1')
    summary = {}
    for watch in kinds:
        with tempfile.TemporaryDirectory() as tmp:
            result = one_run(opts, Path(tmp), watch)
        s = summarise(result)
        summary[watch] = {**s, 'windows': result['windows']}
        for row in result['windows']:
            print(
                f'{watch}: {"with   " if row["viewer"] else "without"} p50 {row["p50_ms"]:.3f} ms '
                f'p99 {row["p99_ms"]:.3f} ms ({row["samples"]} commands'
                + (
                    f', {row["client_messages"]} messages to the client, viewer CPU {100 * row["viewer_cpu"]:.1f} %)'
                    if row['viewer']
                    else ')'
                ),
                flush=True,
            )
        print(
            f'{watch}: cost, median over {opts.windows} windows: p50 x{s["p50_ratio"]:.3f}, p99 x{s["p99_ratio"]:.3f} '
            f'(target: p50 <= x1.10); per window p50 x{min(s["p50_ratios"]):.2f}-{max(s["p50_ratios"]):.2f}; '
            f'p50 {s["off_p50_ms"]:.3f} ms without, {s["on_p50_ms"]:.3f} ms with; '
            f'viewer CPU {100 * s["viewer_cpu"]:.1f} % of a core',
            flush=True,
        )
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
