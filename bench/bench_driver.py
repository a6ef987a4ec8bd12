"""Driver cycle cost and emulated bus round trip, p50/p99.

compute: DriverCore.cycle on an in-memory bus (conversions, safety, state machine), no I/O;
         set_command for a command answering the latest sample (the stamp gate included)
shutdown: torque off + read back of Torque Enable from both motors over the emulator's pty
bus:     one Sync Read (21 B x 2 motors) + one Sync Write of Goal Current through dynamixel_sdk
         over the emulator's pty -- the pty and the emulator thread, not a 1 Mbps wire
         (a real bus adds ~0.7 ms of wire time at 1 Mbps plus the USB latency timer)

  python bench/bench_driver.py [--cycles 2000] [--usb-latency-ms 4.0]
"""

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ballplate_driver.bus import BusError, DynamixelBus, Feedback
from ballplate_driver.core import DriverConfig, DriverCore, verify_torque_off


class MemoryBus:
    motor_ids = (1, 2)
    is_open = True

    def open(self):
        pass

    def close(self):
        pass

    def start_up(self, *args, **kwargs):
        return {1: 0, 2: 0}

    def read_feedback(self):
        return {i: Feedback(i, 0, 100, 3, 2100, 120, 35) for i in (1, 2)}

    def write_goal_currents(self, units):
        pass

    def read(self, dxl_id, name):
        return 5

    def reboot(self, dxl_id):
        pass

    def rearm_watchdog(self, units):
        pass

    def torque_off(self, attempts=2):
        return []


def pct(samples, q):
    ordered = sorted(samples)
    return ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))]


def report(name, samples):
    ms = [s * 1e3 for s in samples]
    print(f'{name:<34s} n={len(ms):5d}  p50={pct(ms, 50):8.4f} ms  p99={pct(ms, 99):8.4f} ms  max={max(ms):8.4f} ms')


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument('--cycles', type=int, default=2000)
    ap.add_argument(
        '--usb-latency-ms',
        type=float,
        default=4.0,
        help="the driver's usb_latency_ms: reply allowance (default %(default)s, as driver.yaml)",
    )
    args = ap.parse_args(argv)

    core = DriverCore(DriverConfig(), MemoryBus())
    t = 0.0
    core.cycle(t)
    costs, commands = [], []
    for _ in range(args.cycles):
        t += 0.01
        stamp = int(t * 1e9)
        core.note_published(stamp)
        t0 = time.perf_counter()
        core.set_command('plate_x', 0.05, t, stamp)
        commands.append(time.perf_counter() - t0)
        core.set_command('plate_y', -0.05, t, stamp)
        t0 = time.perf_counter()
        core.cycle(t)
        costs.append(time.perf_counter() - t0)
    report('compute: DriverCore.cycle', costs)
    report('compute: DriverCore.set_command', commands)

    with tempfile.TemporaryDirectory() as tmp:
        # the emulator runs in its own process, as in the node tests: in one process the SDK's
        # busy-waiting receive loop and the emulator thread would share the GIL
        link = str(Path(tmp) / 'tty')
        emu = subprocess.Popen(
            [sys.executable, '-m', 'ballplate_driver.emulator', '--link', link], stdout=subprocess.PIPE, text=True
        )
        try:
            assert emu.stdout.readline().strip() == link
            bus = DynamixelBus(link, 1_000_000, (1, 2), args.usb_latency_ms)
            bus.open()
            bus.start_up(371, 5, 0)
            reads, writes, cycles, lost = [], [], [], 0
            for _ in range(args.cycles):
                t0 = time.perf_counter()
                try:
                    bus.read_feedback()
                except BusError:  # a reply later than the allowance (a loaded machine): counted
                    lost += 1
                    continue
                t1 = time.perf_counter()
                bus.write_goal_currents({1: 10, 2: -10})
                t2 = time.perf_counter()
                reads.append(t1 - t0), writes.append(t2 - t1), cycles.append(t2 - t0)
                time.sleep(0.002)
            shutdowns = []
            for _ in range(max(1, args.cycles // 100)):
                bus.start_up(371, 5, 0)
                t0 = time.perf_counter()
                report_ = verify_torque_off(bus, link)
                shutdowns.append(time.perf_counter() - t0)
                assert report_.confirmed, report_.problems()
            bus.close()
        finally:
            emu.terminate()
            emu.wait(5)
    report('bus: sync read (round trip)', reads)
    report('bus: sync write (tx only)', writes)
    report('bus: read + write per cycle', cycles)
    print(f'# sync reads without a reply within the {args.usb_latency_ms} ms allowance: {lost} of {args.cycles}')
    report('shutdown: torque off + read back', shutdowns)
    print(
        f'# wire time at 1 Mbps for the same bytes: '
        f'{(14 + 2 * (11 + 21) + 20) * 10 / 1e6 * 1e3:.3f} ms (10 bits/byte, no return delay)'
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
