"""What the viewer costs the real-time loop (issue 16): the simulator's sample -> command latency
with a Foxglove client watching and without, in alternating windows of one run.

    python bench/bench_viewer.py [--watch layout,all] [--windows 6] [--window 10] [--settle 4]
                                 [--interleave] [--standalone] [--viewer-param NAME=VALUE]

One real-time ``scripts/sim.sh --view`` run per watch kind (census off): the viewer runs in the
recorder's process, as the scripts start it. Within the run, windows of ``--window`` seconds
alternate: without a client, with one, without, ..., ending without (with no client the viewer
reads nothing). ``--interleave``: one run for all the kinds, whose windows take turns (without,
kind 1, without, kind 2, ...): kinds compared inside one run. ``--viewer-param``: a viewer
parameter for the run (e.g. ``forward_period=0``). ``--standalone``: no viewer in the run; for a
window with it, a viewer process of its own is started with the arguments ``sim.sh --view``
gives it (its ``--dry-run`` line) on the observer's DDS profile (graphs.dds_profile): the form
before the viewer moved into the recorder's process, and the one the ``bare-reader`` kinds and
``none`` need. The client is a Foxglove-protocol client (package ``websockets``, a process of
its own at normal priority):

* ``layout``: subscribed to the channels the shipped layout (docs/viewer_layout.json) shows:
  what watching a run in Foxglove costs;
* ``all``: subscribed to every channel the viewer advertises (every message crosses the bridge);
* ``layout-nosamples``: the layout's channels but the simulator's samples (``/ball/state``,
  ``/plate/joint_states``) and what is drawn from them (scene, transforms): the viewer then adds
  no send to the writes before the controllers' trigger;
* ``layout-noscene``: the layout's channels but the scene and the transforms (the viewer still
  reads the samples, for their own channels);
* ``bare-reader``: no viewer, but a bare subscriber of the simulator's samples in its place
  (rclpy, raw, best-effort, the viewer's DDS profile and idle scheduling), which takes each
  message and drops it: what a reader of the samples costs the loop, whatever it does with them;
  ``bare-reader-2nodes``: two such nodes in one process (one DDS participant); ``bare-reader-2procs``:
  two such processes;
* ``none`` (with --standalone): no client (the viewer alone: it then reads nothing).

``--client-idle`` runs the client under SCHED_IDLE, as the viewer runs: what is left is the
bridge's own cost, without the client's CPU (a Foxglove on another machine, or started idle).
``--settle`` seconds after each start or stop are not measured (a viewer's imports, the
client's subscriptions). CPU: the recorder's process (the viewer in it) over every window, or
the standalone viewer's process. Why one run and not a run per variant: on this 2-vCPU VM the p50 of
identical runs differed by up to x1.6 from run to run (how the processes land on the cores),
far more than the 10 % to resolve; inside one run the same processes are measured on and off.

The latency is the simulator's own series (``latency_report``: from a sample's stamp to its
command's arrival, every command). Printed per window pair: the p50 with a client against the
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
BARE_READY = 'bare reader: reading'
SUBPROTOCOL = 'foxglove.sdk.v1'  #: the one foxglove-sdk 0.30 accepts (docs/viewer.md)
WATCH = (
    'layout',
    'layout-nosamples',
    'layout-noscene',
    'bare-reader',
    'bare-reader-2nodes',
    'bare-reader-2procs',
    'all',
    'none',
)
BARE = {'bare-reader': (1, 1), 'bare-reader-2nodes': (2, 1), 'bare-reader-2procs': (1, 2)}  #: (nodes, processes)
#: what layout-nosamples leaves out: the simulator's samples and the channels drawn from them
SAMPLE_CHANNELS = ('/ball/state', '/plate/joint_states', '/viewer/scene', '/viewer/transforms')
SCENE_CHANNELS = ('/viewer/scene', '/viewer/transforms')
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


def watched_topics(watch: str) -> list[str] | None:
    """The channels a client of `watch` subscribes to (None: every one)."""
    if watch == 'layout':
        return layout_topics()
    if watch == 'layout-nosamples':
        return [t for t in layout_topics() if t not in SAMPLE_CHANNELS]
    if watch == 'layout-noscene':
        return [t for t in layout_topics() if t not in SCENE_CHANNELS]
    return None


# ----------------------------------------------------------------------------- the client
def client_main(url: str, topics: set[str] | None = None) -> int:
    """Watch everything (or the channels of `topics`) until the server closes the connection or
    SIGTERM; print the message count."""
    import websockets
    from websockets.typing import Subprotocol

    received = 0

    async def run() -> None:
        nonlocal received
        task = asyncio.current_task()
        assert task is not None
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, task.cancel)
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

    try:
        asyncio.run(run())
    except asyncio.CancelledError:
        pass
    print(received, flush=True)
    return 0


# ----------------------------------------------------------------------------- one run
def viewer_command(args: list[str], out: Path, env: dict) -> list[str]:
    """The viewer in a process of its own (--standalone), with the arguments ``sim.sh ARGS
    --view`` gives it (its --dry-run line: the observers' process, the viewer's arguments after
    --viewer), on the DDS profile an observer of its own process takes (graphs.dds_profile)."""
    from ballplate_bringup import graphs

    proc = subprocess.run(
        [str(SIM_SH), *args, '--view', '--out', str(out), '--dry-run'], env=env, capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise SystemExit(f'sim.sh --dry-run failed:\n{proc.stdout}{proc.stderr}')
    lines = [shlex.split(line) for line in proc.stdout.splitlines() if graphs.GUEST_ARGS in line.split()]
    if len(lines) != 1 or not lines[0][0].endswith('/' + graphs.OBSERVERS[1]):
        raise SystemExit('no single line of the observers (recorder and viewer) in the dry run:\n' + proc.stdout)
    words = lines[0]
    viewer_exe = words[0][: -len(graphs.OBSERVERS[1])] + 'viewer'
    profile = graphs.LOOP_PROFILE_PATH
    return [
        'env',
        f'FASTRTPS_DEFAULT_PROFILES_FILE={profile}',
        viewer_exe,
        *words[words.index(graphs.GUEST_ARGS) + 1 :],
    ]


def bare_reader_main(nodes: int) -> int:
    """A subscriber of the simulator's samples that drops them (watch kind bare-reader), every
    thread idle-scheduled as the viewer's are, until SIGINT."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from ballplate_bringup.viewer_node import VIEWER_QOS, bytes_type
    from ballplate_common import interfaces as itf

    rclpy.init()
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor()
    for k in range(nodes):
        node = rclpy.create_node(f'bare_reader_{os.getpid()}_{k}')
        executor.add_node(node)
        for topic, kind in (
            (itf.TOPIC_BALL_STATE, 'nav_msgs/msg/Odometry'),
            (itf.TOPIC_JOINT_STATES, 'sensor_msgs/msg/JointState'),
        ):
            node.create_subscription(bytes_type(kind), topic, lambda data: None, VIEWER_QOS, raw=True)

    def lower() -> None:
        for tid in os.listdir('/proc/self/task'):
            if os.sched_getscheduler(int(tid)) != os.SCHED_IDLE:
                os.sched_setscheduler(int(tid), os.SCHED_IDLE, os.sched_param(0))

    lower()
    node.create_timer(1.0, lower)
    print(BARE_READY, flush=True)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return 0


def bare_command(viewer: list[str], nodes: int) -> list[str]:
    """The bare reader's command line: the viewer's environment (its DDS profile), this script."""
    env = viewer[: viewer.index('env') + 1] + [w for w in viewer if re.match(r'[A-Z_]+=', w)] if 'env' in viewer else []
    return [*env, sys.executable, __file__, '--bare-reader', str(nodes)]


def window_cpu_s(viewer: Viewer | None, host_pid: int | None) -> float:
    """The CPU time so far of what a window measures: the window's viewer process, or the
    recorder's process hosting the run's viewer (every window, with a client or without)."""
    from ballplate_common.testing import cpu_seconds

    if host_pid is not None and (viewer is None or viewer.proc is None):
        return cpu_seconds(host_pid)
    return viewer.cpu_s() if viewer is not None else 0.0


def _idle() -> None:
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


class Viewer:
    """The viewer (and a client) for one window: a process of `command`, or (`url`) the run's
    own viewer, in the recorder's process, and a client only."""

    def __init__(
        self,
        command: list[str] | None,
        env: dict,
        log: Path,
        watch: str,
        client_idle: bool = False,
        url: str | None = None,
    ):
        self.log = log
        self.proc: subprocess.Popen | None = None
        if command is not None:
            with log.open('w') as stream:  # the child keeps its own descriptor
                self.proc = subprocess.Popen(command, env=env, stdout=stream, stderr=subprocess.STDOUT)
        self.client: subprocess.Popen | None = None
        self.received = 0
        deadline = time.monotonic() + 30
        self.extra: list[subprocess.Popen] = []
        if watch in BARE and command is not None:
            for k in range(1, BARE[watch][1]):
                with (log.parent / f'{log.name}.{k}').open('w') as stream:
                    self.extra.append(subprocess.Popen(command, env=env, stdout=stream, stderr=subprocess.STDOUT))
        while watch in BARE and BARE_READY not in log.read_text(errors='replace'):
            assert self.proc is not None
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.proc.kill()
                raise SystemExit(f'the bare reader did not start ({log}):\n{log.read_text()[-2000:]}')
            time.sleep(0.1)
        while url is None and watch not in BARE:
            assert self.proc is not None
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.proc.kill()
                raise SystemExit(f'the viewer printed no URL ({log}):\n{log.read_text()[-2000:]}')
            time.sleep(0.1)
            match = URL.search(log.read_text(errors='replace'))
            url = match.group(1) if match else None
        if watch != 'none' and watch not in BARE:
            assert url is not None
            chosen = watched_topics(watch)
            topics = ['--topics', ','.join(chosen)] if chosen is not None else []
            self.client = subprocess.Popen(
                [sys.executable, __file__, '--client', url, *topics],
                stdout=subprocess.PIPE,
                text=True,
                # --client-idle: the client (what Foxglove would be) under SCHED_IDLE, out of the
                # loop's way: what is left is the bridge's own cost
                preexec_fn=_idle if client_idle else None,  # noqa: PLW1509 - one system call
            )

    def cpu_s(self) -> float:
        """The viewer's process's CPU time so far (0 for the run's own viewer: the window measures
        its host's)."""
        from ballplate_common.testing import cpu_seconds

        return cpu_seconds(self.proc.pid) if self.proc is not None else 0.0

    def stop(self) -> None:
        for proc in [*self.extra, *([self.proc] if self.proc is not None else [])]:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if self.client is not None and self.proc is None:
            self.client.terminate()  # the run's own viewer stays: the client stops (and counts)
        if self.client is not None:
            try:
                got, _ = self.client.communicate(timeout=15)
                self.received = int(got.strip() or 0)
            except (subprocess.TimeoutExpired, ValueError):
                self.client.kill()
                self.client.communicate()


def one_run(opts, tmp: Path, kinds: list[str]) -> dict:
    from ballplate_common.testing import graph_env

    # the viewer comes and goes: no census. Kept as it is: the domain's claim lives as long as it
    env = graph_env(BALLPLATE_EXPECTED_NODES='0')
    report = tmp / 'latency.json'
    params = tmp / 'params.yaml'
    params.write_text(
        f'sim:\n  ros__parameters:\n    latency_report: {report}\nviewer:\n  ros__parameters:\n    port: 0\n'
        + ''.join(f'    {name}: {value}\n' for name, value in (kv.split('=', 1) for kv in opts.viewer_param))
    )
    windows = 2 * opts.windows * len(kinds) + 1  # without, with (each kind in turn), ..., without
    # and for each window with the viewer its start (until its URL) and stop (some seconds each):
    # the run must outlast the last window (the simulator's end is the run's end)
    duration = LEAD_S + windows * (opts.settle + opts.window) + windows // 2 * VIEWER_OVERHEAD_S + 10.0
    args = ['--scenario', opts.scenario, '--controller', 'aflnn', '--realtime', '--params', str(params)]
    command = viewer_command([*args, '--duration', f'{duration:.1f}'], tmp / 'dry', env)
    out = tmp / 'run'
    # composed (the default): the run's own viewer, in the recorder's process, as sim.sh --view
    # starts it; a window with it is a window with a client
    view = [] if opts.standalone else ['--view']
    run = subprocess.Popen(
        [str(SIM_SH), *args, *view, '--duration', f'{duration:.1f}', '--out', str(out)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        return _windows(opts, tmp, kinds, env, command, run, out, report, windows, duration)
    finally:  # a failure leaves no run behind (sim.sh stops its nodes on SIGTERM)
        if run.poll() is None:
            run.terminate()
            run.communicate(timeout=60)


def _windows(
    opts, tmp: Path, kinds: list[str], env, command, run, out: Path, report: Path, windows: int, duration: float
):
    """The windows of one run (one_run's), and their latencies."""
    sim_log = out / 'logs' / 'sim.log'
    deadline = time.monotonic() + 90
    while not (sim_log.exists() and 'graph ready' in sim_log.read_text(errors='replace')):
        if time.monotonic() > deadline or run.poll() is not None:
            run.kill()
            raise SystemExit('the run did not start:\n' + (run.communicate()[0] or ''))
        time.sleep(0.1)
    url, host_pid = None, None
    if not opts.standalone:  # the run's viewer: its URL in the recorder's log, its process's pid
        host_log = out / 'logs' / 'recorder.log'
        while (match := URL.search(host_log.read_text(errors='replace'))) is None:
            if time.monotonic() > deadline or run.poll() is not None:
                raise SystemExit(f'the run printed no viewer URL ({host_log})')
            time.sleep(0.1)
        url = match.group(1)
        pids = dict(line.split() for line in (out / 'logs' / 'pids').read_text().splitlines() if line.strip())
        host_pid = int(pids['recorder'])
    time.sleep(LEAD_S)
    # (watch kind or None without the viewer (or its client), start ns, end ns, client messages,
    # the viewer's CPU in cores: its own process's, or the recorder's process hosting it)
    spans: list[tuple[str | None, int, int, int, float]] = []
    for k in range(windows):
        watch = kinds[(k // 2) % len(kinds)] if k % 2 == 1 else None
        chosen: list[str] | None
        if watch in BARE:
            chosen, at = bare_command(command, BARE[watch][0]), None
        else:
            chosen, at = (command, None) if opts.standalone else (None, url)
        viewer = Viewer(chosen, env, tmp / f'viewer{k}.log', watch, opts.client_idle, at) if watch else None

        try:
            time.sleep(opts.settle)
            start = time.time_ns()
            cpu_start = window_cpu_s(viewer, host_pid)
            time.sleep(opts.window)
            end = time.time_ns()
            cpu = (window_cpu_s(viewer, host_pid) - cpu_start) / ((end - start) / 1e9)
        finally:
            if viewer is not None:
                viewer.stop()
        received = viewer.received if viewer is not None else 0
        spans.append((watch, start, end, received, cpu))
    text, _ = run.communicate(timeout=duration + 120)
    if run.returncode != 0:
        raise SystemExit(f'sim.sh failed ({run.returncode}):\n{text}')
    series = json.loads(report.read_text())
    stamps, latencies = np.array(series['stamps_ns']), np.array(series['latencies_ns']) * 1e-6
    rows = []
    for watch, start, end, received, cpu in spans:
        inside = latencies[(stamps >= start) & (stamps < end)]
        expected = 2 * (end - start) / 1e9 / CONTROL_PERIOD_S  # two joints' commands
        if inside.size < 0.9 * expected:
            raise SystemExit(f'a window held {inside.size} of {expected:.0f} commands: the run did not cover it')
        rows.append(
            dict(
                viewer=watch is not None,
                watch=watch,
                samples=int(inside.size),
                p50_ms=float(np.percentile(inside, 50)),
                p99_ms=float(np.percentile(inside, 99)),
                client_messages=received,
                viewer_cpu=cpu,
            )
        )
    return {'windows': rows, 'spans': spans}


def summarise(result: dict, watch: str) -> dict:
    """The cost of `watch`: its windows with the viewer, each against its neighbours without."""
    every = result['windows']
    r50, r99 = [], []
    for k in range(1, len(every), 2):
        if every[k]['watch'] != watch:
            continue
        before, on, after = every[k - 1], every[k], every[k + 1]
        r50.append(on['p50_ms'] / ((before['p50_ms'] + after['p50_ms']) / 2))
        r99.append(on['p99_ms'] / ((before['p99_ms'] + after['p99_ms']) / 2))
    on_rows = [r for r in every if r['watch'] == watch]
    return {
        'p50_ratios': r50,
        'p99_ratios': r99,
        'p50_ratio': statistics.median(r50),
        'p99_ratio': statistics.median(r99),
        'off_p50_ms': statistics.median(r['p50_ms'] for r in every if not r['viewer']),
        'on_p50_ms': statistics.median(r['p50_ms'] for r in on_rows),
        'client_messages': statistics.median(r['client_messages'] for r in on_rows),
        'viewer_cpu': statistics.median(r['viewer_cpu'] for r in on_rows),
        'off_cpu': statistics.median(r['viewer_cpu'] for r in every if not r['viewer']),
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
    ap.add_argument(
        '--standalone',
        action='store_true',
        help='the viewer in a process of its own, started and stopped per window (as before it ran in the '
        "recorder's); default: the run's viewer (sim.sh --view), a client per window",
    )
    ap.add_argument(
        '--viewer-param', action='append', default=[], metavar='NAME=VALUE', help='a viewer parameter (its YAML value)'
    )
    ap.add_argument('--interleave', action='store_true', help="one run, the kinds' windows taking turns")
    ap.add_argument('--client', metavar='URL', help=argparse.SUPPRESS)  # this script as the client
    ap.add_argument('--topics', help=argparse.SUPPRESS)
    ap.add_argument(
        '--bare-reader', type=int, metavar='NODES', help=argparse.SUPPRESS
    )  # this script as one  # the client's channels (default: all)
    opts = ap.parse_args(argv)
    if opts.bare_reader:
        return bare_reader_main(opts.bare_reader)
    if opts.client:
        return client_main(opts.client, set(opts.topics.split(',')) if opts.topics else None)
    kinds = [w for w in opts.watch.split(',') if w]
    if not kinds or any(w not in WATCH for w in kinds) or opts.windows < 1:
        ap.error(f'--watch: some of {", ".join(WATCH)}; --windows >= 1')
    summary = {}
    runs = [kinds] if opts.interleave else [[w] for w in kinds]
    for run_kinds in runs:
        with tempfile.TemporaryDirectory() as tmp:
            result = one_run(opts, Path(tmp), run_kinds)
        for row in result['windows']:
            print(
                f'{row["watch"] or "without":>16}: p50 {row["p50_ms"]:.3f} ms '
                f'p99 {row["p99_ms"]:.3f} ms ({row["samples"]} commands'
                + (
                    f', {row["client_messages"]} messages to the client, CPU {100 * row["viewer_cpu"]:.1f} %)'
                    if row['viewer']
                    else f', CPU {100 * row["viewer_cpu"]:.1f} %)'
                ),
                flush=True,
            )
        for watch in run_kinds:
            s = summarise(result, watch)
            summary[watch] = {**s, 'windows': [r for r in result['windows'] if r['watch'] in (watch, None)]}
            print(
                f'{watch}: cost, median over {opts.windows} windows: p50 x{s["p50_ratio"]:.3f}, '
                f'p99 x{s["p99_ratio"]:.3f} (target: p50 <= x1.10); per window p50 '
                f'x{min(s["p50_ratios"]):.2f}-{max(s["p50_ratios"]):.2f}; '
                f'p50 {s["off_p50_ms"]:.3f} ms without, {s["on_p50_ms"]:.3f} ms with; '
                f'CPU {100 * s["viewer_cpu"]:.1f} % of a core with, {100 * s["off_cpu"]:.1f} % without '
                + ("(the viewer's process)" if opts.standalone else "(the recorder's process, the viewer in it)"),
                flush=True,
            )
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
