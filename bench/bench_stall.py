#!/usr/bin/env python3
"""How long a stall of one controller the real-time loop rides out, per stale-command policy.

    python bench/bench_stall.py [--scenarios stabilize circle] [--policies zero:0.1 level:0.1 ...]
                                [--stalls 0.2 0.35 0.5 1 2] [--kind stop|hog] [--hogs 8] [--nice]

Each cell is one real-time `scripts/sim.sh --realtime` run (AFLNN, ideal plant). Once the loop has
run --stall-at seconds, controller_x (it commands plate_y) is stalled for the given time:

* ``stop``: SIGSTOP, then SIGCONT (a process descheduled outright);
With --hw the run is `scripts/hw.sh --emulated` (the real driver on an emulated XM430 bus; the
driver's command_timeout applies, the stall starts --stall-at s after the ball is released).

* ``hog``: controller_x and --hogs busy loops at the same priority are pinned to CPU 0 for the
  stall time (a CPU the controller shares with competing work); with --nice the whole graph runs
  under ``nice -n -10`` (the hogs stay at 0).

A policy is ``POLICY:TIMEOUT[:LOAD]``: the simulator holds the last command for TIMEOUT s
(realtime_command_timeout), then applies realtime_stale_policy POLICY (zero: no torque, main's
rule; level: a PD on the joint state levels the plate, with the running mean of the joint's
commands over LOAD s as feed-forward, level.load_time_constant; 0: the bare PD). ``zero:0.5``
is "hold the last command for a bounded 0.5 s". Printed per cell: the ball kept on the plate (|x|, |y| < 0.15 m, the
plate's half side) and the largest tracking error |p - p_d| from the stall to 3 s after it
(the clean run, stall 0, gives the baseline), from the run's bag (ball truth); and the
simulator's stale-tick count, oldest command held and longest overrun of its own (a simulator
that stalls with the controller does not test the policy: the plant stood still too).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ballplate_common.metrics import DEFAULT_PLATE_HALF_SIZE_M
from ballplate_common.testing import graph_env, node_process

REPO = Path(__file__).resolve().parents[1]
SIM_SH = REPO / 'scripts' / 'sim.sh'
HW_SH = REPO / 'scripts' / 'hw.sh'
PLATE_HALF = DEFAULT_PLATE_HALF_SIZE_M  # m, the plate's half side (emulated_plant's plate_half_size)
AFTER_S = 3.0  # s of run after the stall, and the error window


def wait_for_line(path: Path, text: str, timeout: float, proc) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors='replace'):
            return
        if proc.poll() is not None:
            raise RuntimeError(f'sim.sh ended ({proc.returncode}) before {text!r}')
        time.sleep(0.02)
    raise RuntimeError(f'{text!r} not in {path} after {timeout} s')


def stall(pid: int, kind: str, seconds: float, hogs: int) -> None:
    if kind == 'stop':
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(seconds)
        finally:
            os.kill(pid, signal.SIGCONT)
        return
    subprocess.run(['taskset', '-a', '-p', '0x1', str(pid)], check=True, capture_output=True)
    loops = [subprocess.Popen(['taskset', '0x1', sys.executable, '-c', 'while True: pass']) for _ in range(hogs)]
    try:
        time.sleep(seconds)
    finally:
        for loop in loops:
            loop.kill()
        for loop in loops:
            loop.wait()
        subprocess.run(['taskset', '-a', '-p', f'{(1 << (os.cpu_count() or 1)) - 1:#x}', str(pid)], capture_output=True)


def ball_and_reference(bag: Path):
    from ballplate_record.bag import load_run

    run = load_run(bag)
    ball = run.get('ground_truth/ball/state') or run.get('ball/state')
    refs = [r for r in (run.get(f'reference/{a}') for a in ('x', 'y')) if r is not None]
    if ball is None or len(refs) != 2:
        raise RuntimeError(f'{bag}: no ball state or reference recorded')
    t = ball.t + run.origin_ns * 1e-9  # wall seconds (real-time stamps)
    ref = np.column_stack([np.interp(ball.t, r.t, r['derivatives'][:, 0]) for r in refs])
    return t, ball['p'], ref


def run_cell(scenario: str, spec: str, seconds: float, args, work: Path) -> dict:
    policy, timeout, *load = spec.split(':')
    out = work / f'{scenario}-{spec.replace(":", "-")}-{seconds:g}-{args.kind}{"-nice" if args.nice else ""}'
    out.mkdir(parents=True, exist_ok=True)
    params = out / 'sim.yaml'
    params.write_text(
        f'sim:\n  ros__parameters:\n    realtime_stale_policy: {policy}\n'
        f'    realtime_command_timeout: {float(timeout)}\n'
        + (f'    level.load_time_constant: {float(load[0])}\n' if load else '')
    )
    duration = args.stall_at + seconds + AFTER_S
    if args.hw:
        # the driver's own command_timeout (0.1 s, zero current) applies; the policy is not used
        cmd = [str(HW_SH), '--emulated', '--scenario', scenario, '--duration', f'{duration:.1f}', '--out', str(out)]
        ready = (out / 'logs' / 'plant.log', 'ball released')
    else:
        cmd = [
            str(SIM_SH),
            '--realtime',
            '--scenario',
            scenario,
            '--duration',
            f'{duration:.1f}',
            '--params',
            str(params),
            '--out',
            str(out),
        ]
        ready = (out / 'logs' / 'sim.log', 'graph ready: starting in real time')
    if args.nice:
        cmd = ['nice', '-n', '-10'] + cmd
    env = graph_env()  # a claimed domain, held for the run (sim.sh refuses one another run holds)
    with open(out / 'sim_sh.log', 'w') as log:
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            wait_for_line(*ready, 120, proc)
            time.sleep(args.stall_at)
            start = time.time()
            if seconds > 0:
                stall(node_process(proc.pid, 'controller_x'), args.kind, seconds, args.hogs)
            proc.wait(timeout=duration + 120)
        finally:
            if proc.poll() is None:
                proc.kill()
    t, p, ref = ball_and_reference(out / 'run.mcap')
    window = (t >= start) & (t <= start + seconds + AFTER_S)
    err = np.linalg.norm(p - ref, axis=1)
    summary = ready[0].read_text(errors='replace') if not args.hw else ''
    counts = re.findall(r"'(stale_ticks|max_command_age_ms|max_overrun_ms)': (\d+)", summary)
    return {
        'scenario': scenario,
        'policy': spec,
        'stall_s': seconds,
        'kept': bool(np.all(np.abs(p) < PLATE_HALF)),
        'max_error_mm': float(err[window].max() * 1e3) if window.any() else float('nan'),
        'sim_exit': proc.returncode,
        **{k: int(v) for k, v in counts},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--scenarios', nargs='+', default=['stabilize', 'circle'])
    ap.add_argument(
        '--policies', nargs='+', default=['zero:0.1', 'zero:0.5', 'level:0.1:0', 'level:0.1:1', 'level:0.3:1']
    )
    ap.add_argument('--stalls', nargs='+', type=float, default=[0.0, 0.2, 0.35, 0.5, 1.0, 2.0])
    ap.add_argument('--kind', choices=('stop', 'hog'), default='stop')
    ap.add_argument('--hogs', type=int, default=8, help='busy loops on the stalled CPU (--kind hog)')
    ap.add_argument('--nice', action='store_true', help='run the graph under nice -n -10')
    ap.add_argument(
        '--hw',
        action='store_true',
        help='the emulated hardware (scripts/hw.sh --emulated): '
        "the driver's command_timeout applies, --policies is ignored (give one)",
    )
    ap.add_argument('--stall-at', type=float, default=3.0, help='s after the loop starts')
    ap.add_argument('--work', type=Path, help='keep the runs here (default: a temporary directory)')
    ap.add_argument('--json', action='store_true')
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        print(
            f'{"scenario":10s} {"policy":13s} {"stall s":>7s} {"kept":>5s} {"max err mm":>10s} '
            f'{"stale ticks":>11s} {"oldest cmd ms":>13s} {"sim overrun ms":>14s}',
            flush=True,
        )
        for scenario in args.scenarios:
            for spec in args.policies:
                for seconds in args.stalls:
                    row = run_cell(scenario, spec, seconds, args, work)
                    rows.append(row)
                    print(
                        f'{scenario:10s} {row["policy"]:13s} {seconds:7.2f} {"yes" if row["kept"] else "NO":>5s} '
                        f'{row["max_error_mm"]:10.1f} {row.get("stale_ticks", -1):11d} '
                        f'{row.get("max_command_age_ms", -1):13d} {row.get("max_overrun_ms", -1):14d}',
                        flush=True,
                    )
    if args.json:
        print(json.dumps(rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
