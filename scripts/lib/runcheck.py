"""The Python half of scripts/lib/supervise.sh: checks and summaries a run script needs.

    runcheck.py domain-empty DOMAIN              exit 1 (naming them) when this host has participants on it
    runcheck.py conclude SCRIPT METRICS [--bag BAG] [--logs DIR] [--interrupted SIG] [--cause TEXT ...]
                                                 headline metrics in mm, the controllers' zero-torque
                                                 answers (their logs' exit counts), the failures, one
                                                 summary line; exit 0 / 1 / 130
    runcheck.py registers REPORT                 the XM430 emulator's register report; exit 1 if not safe
    runcheck.py driver-diag BAG                  the driver's last bus diagnostics from the bag

Python 3.11 stdlib (+ mcap for driver-diag, in the workspace).
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import re
import sys
from pathlib import Path

# RTPS well-known ports (Fast DDS defaults, the RTPS spec's PB, DG): every participant of domain d
# binds its UDP ports within [PB + DG d, PB + DG (d + 1)) (with the loopback profile too)
PORT_BASE, DOMAIN_GAIN = 7400, 250


def domain_ports_in_use(domain: int) -> dict[int, str]:
    """{port: owner} of this host's UDP sockets in the domain's port range: each one belongs to a
    DDS participant of that domain. Read from /proc: no discovery, no wait."""
    lo, hi = PORT_BASE + DOMAIN_GAIN * domain, PORT_BASE + DOMAIN_GAIN * (domain + 1)
    inodes: dict[str, int] = {}
    for table in ('/proc/net/udp', '/proc/net/udp6'):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            port = int(fields[1].rsplit(':', 1)[1], 16)
            if lo <= port < hi:
                inodes[fields[9]] = port
    # (not the shared-memory port files in /dev/shm: a participant that exited leaves them behind)
    found = {port: 'a process of another user' for port in inodes.values()}
    for proc in Path('/proc').iterdir():  # name the owners where we may read them
        if not proc.name.isdigit() or not inodes:
            continue
        try:
            for fd in (proc / 'fd').iterdir():
                link = os.readlink(fd)
                if link.startswith('socket:[') and link[8:-1] in inodes:
                    cmd = (proc / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace').strip()
                    found[inodes[link[8:-1]]] = f'pid {proc.name}: {cmd[:120]}'
        except OSError:
            continue
    return found


def domain_empty(domain: int) -> int:
    """Another graph on this domain (a run whose domain was set by hand, a colleague's ros2 tool)
    would mix into this run's bag: name the processes that hold the domain's ports."""
    found = domain_ports_in_use(domain)
    if found:
        owners = sorted(set(found.values()))
        print('; '.join(owners[:5]) + (f' (+{len(owners) - 5} more)' if len(owners) > 5 else ''))
        return 1
    return 0


def sig3(x: float) -> str:
    """Three significant digits, no exponent for lengths a person reads in mm."""
    if not math.isfinite(x):
        return str(x)
    return f'{x:.0f}' if abs(x) >= 100 else f'{x:#.3g}'.rstrip('.')


#: (key, label) of the headline, named as in the report's table (ballplate_record.report)
HEADLINE = (
    ('rms_tracking_m', 'RMS tracking error'),
    ('rms_radial_m', 'RMS radial error'),
    ('steady_state_error_m', 'steady-state error'),
    ('max_error_m', 'max error'),
)


def headline(m: dict) -> str:
    parts = [f'{label} {sig3(m[key] * 1e3)} mm' for key, label in HEADLINE if isinstance(m.get(key), (int, float))]
    final = m.get('final_position_m')
    if isinstance(final, list) and len(final) == 2:
        parts.append(f'final position ({sig3(final[0] * 1e3)}, {sig3(final[1] * 1e3)}) mm')
    if 'duration_s' in m:
        parts.append(f'over {sig3(m["duration_s"])} s')
    if m.get('diverged'):
        parts.append('DIVERGED')
    return 'metrics: ' + ', '.join(parts)


def bag_causes(m: dict) -> list[str]:
    """What in the bag's metrics makes the run a failure: the bag of record is incomplete or not
    this run's alone."""
    causes = []
    if m.get('truncated'):
        causes.append(
            f'the bag is truncated (the recorder did not finish it; {sig3(m.get("duration_s", 0))} s analysed)'
        )
    if m.get('foreign_nodes'):
        causes.append(f'the graph held nodes not of this run: {", ".join(map(str, m["foreign_nodes"]))}')
    if m.get('diverged'):
        causes.append('the ball diverged')
    return causes


MCAP_MAGIC = b'\x89MCAP0\r\n'  # a finished MCAP file begins and ends with it


def unfinished(bag: Path) -> bool:
    """A bag without its closing magic: the recorder never finished it (killed, disk full)."""
    try:
        with open(bag, 'rb') as stream:
            stream.seek(-len(MCAP_MAGIC), os.SEEK_END)
            return stream.read() != MCAP_MAGIC
    except OSError:
        return True


#: a controller's exit line: ``controller_x: {'samples': 800, 'zero_torque': 1, ...}``
CONTROLLER_COUNTS = re.compile(r'^(controller_\w+): (\{.*\})$', re.M)


def zero_torque_answers(logs: Path) -> dict[str, tuple[int, int]]:
    """{node: (zero-torque answers, samples)} from each controller log's exit counts. A zero answer
    (stale or missing inputs, a wall-clock sync timeout, a limit) is the controllers' safe choice,
    but in lockstep it makes the run differ from the reproducible one: it must not pass unseen."""
    found = {}
    for log in sorted(logs.glob('controller_*.log')):
        for name, counts in CONTROLLER_COUNTS.findall(log.read_text(errors='replace')):
            try:
                values = ast.literal_eval(counts)
                found[name] = (int(values['zero_torque']), int(values['samples']) + int(values['zero_torque']))
            except (ValueError, SyntaxError, KeyError, TypeError):
                continue
    return found


def conclude(
    script: str,
    metrics_path: Path,
    interrupted: str,
    causes: list[str],
    bag: Path | None = None,
    logs: Path | None = None,
) -> int:
    zero = {name: n for name, n in (zero_torque_answers(logs) if logs else {}).items() if n[0]}
    for name, (n, total) in zero.items():
        print(
            f'{script}: note: {name} answered {n} of {total} samples with zero torque '
            f'(logs/{name}.log says why; in lockstep the run is then not the reproducible one)',
            file=sys.stderr,
        )
    m = None
    if metrics_path.is_file():
        try:
            m = json.loads(metrics_path.read_text())
        except ValueError as exc:
            causes.append(f'{metrics_path} is not JSON ({exc})')
    if m is not None:
        print(headline(m))
        causes += [c for c in bag_causes(m) if c not in causes]
    elif bag is not None and bag.is_file() and bag.stat().st_size and unfinished(bag):
        causes.append('the bag is truncated (no MCAP footer: the recorder did not finish it)')
    code = 130 if interrupted else (1 if causes else 0)
    if interrupted:
        causes.insert(0, f'interrupted (SIG{interrupted})')
    if m is not None:  # the outcome goes with the metrics: a reader of metrics.json sees it too
        m.update(run_exit_code=code, interrupted=bool(interrupted), run_failures=causes)
        m['zero_torque_answers'] = {name: n for name, (n, _) in zero.items()}
        metrics_path.write_text(json.dumps(m, indent=2, allow_nan=False) + '\n')
    if code:
        print(f'{script}: FAILED (exit {code}): ' + '; '.join(causes), file=sys.stderr)
    else:
        print(f'{script}: run complete')
    return code


def registers(path: Path) -> int:
    r = json.loads(path.read_text())
    motors = ', '.join(
        f'ID {i} torque_enable={m["torque_enable"]} goal_current={m["goal_current"]}' for i, m in r['motors'].items()
    )
    print(f'emulated motors at exit: {motors}' + ('' if r['torque_off'] else '  <-- NOT torque-off'))
    print(
        f'emulation: {r["stalls_over_20ms"]} stalls > 20 ms (plant time dropped {r["dropped_s"]:.3f} s), '
        f'longest gap {r["max_gap_ms"]:.1f} ms, {r["bus_packets_in"]} packets, {r["bus_crc_errors_in"]} CRC errors'
    )
    failures = []
    if r['error']:
        failures.append(f'the plant emulation failed: {r["error"]}')
    if not r['torque_off']:
        failures.append('the emulated motors were left torque-on')
    if not r['ball_on_plate']:
        failures.append(f'the ball left the plate at plant t = {r["fell_off_at_s"]:.2f} s')
    for text in failures:
        print(f'FAIL: {text}')
    return 1 if failures else 0


def driver_diag(bag: Path) -> int:
    try:  # a summary line is not worth failing the run for
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        last = None
        with open(bag, 'rb') as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for _, _, _, msg in reader.iter_decoded_messages(topics=['/diagnostics']):
                for s in msg.status:
                    if s.name == 'ballplate_driver: bus':
                        last = {kv.key: kv.value for kv in s.values}
        if last:
            keys = (
                'cycles',
                'round_trip_p50_ms',
                'round_trip_p99_ms',
                'cycle_cost_p99_ms',
                'bus_errors',
                'stale_cycles',
                'watchdog_trips',
            )
            print('driver:  ' + ', '.join(f'{k} = {last[k]}' for k in keys if k in last))
    except Exception as exc:  # noqa: BLE001 - any reader failure only loses this line
        print(f'driver:  (diagnostics not read: {exc})')
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='runcheck.py')
    sub = ap.add_subparsers(dest='cmd', required=True)
    p = sub.add_parser('domain-empty')
    p.add_argument('domain', type=int)
    p = sub.add_parser('conclude')
    p.add_argument('script')
    p.add_argument('metrics', type=Path)
    p.add_argument('--interrupted', default='')
    p.add_argument('--cause', action='append', default=[])
    p.add_argument('--bag', type=Path)
    p.add_argument('--logs', type=Path)
    p = sub.add_parser('registers')
    p.add_argument('report', type=Path)
    p = sub.add_parser('driver-diag')
    p.add_argument('bag', type=Path)
    a = ap.parse_args(argv)
    if a.cmd == 'domain-empty':
        return domain_empty(a.domain)
    if a.cmd == 'conclude':
        return conclude(a.script, a.metrics, a.interrupted, list(a.cause), a.bag, a.logs)
    if a.cmd == 'registers':
        return registers(a.report)
    return driver_diag(a.bag)


if __name__ == '__main__':
    sys.exit(main())
