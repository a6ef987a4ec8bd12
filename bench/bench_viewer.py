"""What the viewer costs the real-time loop (issue 16): the simulator's sample -> command latency
with and without ``--view``, in alternating rounds of one run each.

    python bench/bench_viewer.py [--rounds N] [--duration S] [--scenario circle] [--variants plain,all]

Each round is one real scripts/sim.sh --realtime run per variant, in an order rotated from
round to round (a drift in the machine's load favours none):

* ``plain``: no viewer;
* ``view``: ``--view``, no client (the viewer reads only the scene's four topics, draws nothing);
* ``all``: ``--view`` and a Foxglove-protocol client (package ``websockets``, its own process)
  subscribed to every channel the viewer advertises for the whole run (the expensive case:
  every message crosses the bridge);
* ``all-nice``: the same with the client's process at niceness +10, as the viewer's is (a
  Foxglove on the same machine started with ``nice``): what the bridge itself costs.

The latency is the simulator's own report (``latency_report``: from a sample's stamp to its
command arriving, every command of the run). Printed: per round each variant's p50 and p99 and
its p50 ratio to ``plain``'s, then per variant the median over rounds of the p50 and p99 ratios
(on a shared machine only ratios measured side by side mean anything). The default variants
(plain, all) are issue 16's figure. Exit 1 when a run fails.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SIM_SH = REPO / 'scripts' / 'sim.sh'
URL = re.compile(r'viewer:\s+(ws://\S+)')
SUBPROTOCOL = 'foxglove.sdk.v1'  #: the one foxglove-sdk 0.30 accepts (docs/viewer.md)


VARIANTS = ('plain', 'view', 'all', 'all-nice', 'view-nice', 'all-nice-nice', 'view-none', 'all-none')
#: the viewer's scheduling parameter in a variant (default: its own default, idle)
SCHEDULING = {'view-nice': 'nice', 'all-nice-nice': 'nice', 'view-none': 'none', 'all-none': 'none'}
CLIENT_NICE = 10  #: the all-nice client's niceness, the viewer's own (its parameter nice)


def start_client(url: str, nice: int) -> subprocess.Popen:
    """This script as the client (--client URL), in a process of its own at `nice`."""
    return subprocess.Popen(
        [sys.executable, __file__, '--client', url],
        stdout=subprocess.PIPE,
        text=True,
        preexec_fn=(lambda: os.nice(nice)) if nice else None,  # noqa: PLW1509 - only os.nice
    )


def client_main(url: str) -> int:
    """Watch everything until the server closes the connection; print the message count."""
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
                            new = [c['id'] for c in op['channels'] if c['id'] not in subscribed]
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


def one_run(opts, out: Path, variant: str) -> dict:
    report = out / 'latency.json'
    out.mkdir(parents=True, exist_ok=True)
    params = out / 'latency.yaml'
    text = f'sim:\n  ros__parameters:\n    latency_report: {report}\n'
    if variant in SCHEDULING:
        text += f'viewer:\n  ros__parameters:\n    scheduling: {SCHEDULING[variant]}\n'
    params.write_text(text)
    args = [str(SIM_SH), '--scenario', opts.scenario, '--controller', 'aflnn', '--realtime']
    args += ['--duration', str(opts.duration), '--params', str(params), '--out', str(out / 'run')]
    view = variant != 'plain'
    if view:
        args.append('--view')
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=dict(os.environ))
    received = 0
    lines = []
    client = None
    if view:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60.0
        url = None
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            match = URL.search(line)
            url = match.group(1) if match else None
        if url is None:
            proc.kill()
            raise SystemExit('the --view run printed no viewer URL:\n' + ''.join(lines))
        if variant.startswith('all'):
            client = start_client(url, CLIENT_NICE if variant.startswith('all-nice') else 0)
    rest, _ = proc.communicate()
    if client is not None:
        try:
            got, _ = client.communicate(timeout=15)
            received = int(got.strip() or 0)
        except (subprocess.TimeoutExpired, ValueError):
            client.kill()
            client.communicate()
    if proc.returncode != 0:
        raise SystemExit(f'sim.sh failed ({proc.returncode}):\n{"".join(lines)}{rest}')
    latency = json.loads(report.read_text())
    latency['client_messages'] = received
    return latency


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rounds', type=int, default=3)
    ap.add_argument('--duration', type=float, default=20.0, help='real-time seconds per run')
    ap.add_argument('--scenario', default='circle')
    ap.add_argument('--variants', default='plain,all', help=f'comma-separated, of {", ".join(VARIANTS)}')
    ap.add_argument('--client', metavar='URL', help=argparse.SUPPRESS)  # this script as the client
    opts = ap.parse_args(argv)
    if opts.client:
        return client_main(opts.client)
    variants = [v for v in opts.variants.split(',') if v]
    if 'plain' not in variants or any(v not in VARIANTS for v in variants) or len(set(variants)) != len(variants):
        ap.error(f'--variants: plain and others of {", ".join(VARIANTS)}, each once')
    others = [v for v in variants if v != 'plain']
    ratios: dict[str, tuple[list[float], list[float]]] = {v: ([], []) for v in others}
    rounds = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(opts.rounds):
            # rotate which goes first, so that a drift in the machine's load favours none
            order = variants[k % len(variants) :] + variants[: k % len(variants)]
            got = {v: one_run(opts, Path(tmp) / f'r{k}_{v}', v) for v in order}
            plain = got['plain']
            parts = [f'plain p50 {plain["p50_ms"]:.2f} ms p99 {plain["p99_ms"]:.2f} ms']
            for v in others:
                r50 = got[v]['p50_ms'] / plain['p50_ms']
                ratios[v][0].append(r50)
                ratios[v][1].append(got[v]['p99_ms'] / plain['p99_ms'])
                parts.append(
                    f'{v} p50 {got[v]["p50_ms"]:.2f} ms p99 {got[v]["p99_ms"]:.2f} ms '
                    f'({got[v]["client_messages"]} messages to the client) x{r50:.3f}'
                )
            rounds.append(got)
            print(f'round {k + 1} ({", ".join(order)}): ' + '; '.join(parts), flush=True)
    summary: dict = {'rounds': rounds}
    for v in others:
        r50, r99 = statistics.median(ratios[v][0]), statistics.median(ratios[v][1])
        summary[v] = {'p50_ratio': r50, 'p99_ratio': r99}
        print(
            f'{v}: cost, median over {opts.rounds} rounds: p50 x{r50:.3f}, p99 x{r99:.3f} (target: p50 <= x1.10); '
            f'per round p50 x{min(ratios[v][0]):.2f}-{max(ratios[v][0]):.2f}'
        )
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
