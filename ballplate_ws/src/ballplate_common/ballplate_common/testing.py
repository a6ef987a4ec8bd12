"""Helpers for tests that start real process trees on DDS (the integration tests): an
environment on loopback with a domain of the test's own, and finding or killing what a run left
behind. Plain Python, no rclpy.

Domains: claim_domain()/graph_env() take the same per-domain locks as scripts/lib/domain.sh,
so a test's graph and every script run on the machine get domains of their own."""

from __future__ import annotations

import fcntl
import os
import signal
import sys
import time
from pathlib import Path

DEFAULT_DOMAIN_IDS = (10, 99)


def domain_lock_dir() -> Path:
    """Where the per-domain lock files live (the same place as scripts/lib/domain.sh's)."""
    explicit = os.environ.get('BALLPLATE_DOMAIN_LOCK_DIR')
    return Path(explicit) if explicit else Path(os.environ.get('XDG_RUNTIME_DIR') or '/tmp') / 'ballplate-domains'


def domain_ids() -> range:
    """The ids to claim from: BALLPLATE_DOMAIN_IDS=LO-HI, default 10-99 (as domain.sh)."""
    text = os.environ.get('BALLPLATE_DOMAIN_IDS', '')
    lo, hi = (int(v) for v in text.split('-')) if text else DEFAULT_DOMAIN_IDS
    return range(lo, hi + 1)


class DomainClaim:
    """A ROS_DOMAIN_ID held with flock(2) on <lock dir>/<id>.lock until release() (or garbage
    collection): no other claim, from Python or from the scripts, gets it meanwhile."""

    def __init__(self, domain: int, fd: int):
        self.domain = domain
        self._fd: int | None = fd  # None once released

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the only descriptor drops the lock
            self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __del__(self):
        self.release()


def try_claim(domain: int, who: str = 'test') -> DomainClaim | None:
    """Claim exactly this domain, or None when another run holds it."""
    directory = domain_lock_dir()
    directory.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(directory / f'{domain}.lock', os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        return None  # another user's file
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    note = f'{who}, pid {os.getpid()}, since {time.strftime("%Y-%m-%d %H:%M:%S")}\n'.encode()
    os.ftruncate(fd, 0)
    os.pwrite(fd, note, 0)
    return DomainClaim(domain, fd)


def ports_in_use(domain: int) -> bool:
    """A UDP socket on this host in the domain's RTPS port range (7400 + 250 d ... + 249, the
    default mapping): a DDS participant that took no lock is on that domain (as domain.sh)."""
    lo = 7400 + 250 * domain
    for table in ('/proc/net/udp', '/proc/net/udp6'):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        if any(lo <= int(line.split()[1].rsplit(':', 1)[1], 16) < lo + 250 for line in lines):
            return True
    return False


def claim_domain(who: str = 'test') -> DomainClaim:
    """The first free domain of domain_ids(), starting at one derived from the PID, skipping ids
    whose ports are in use (as domain.sh)."""
    ids = domain_ids()
    for k in range(len(ids)):
        claim = try_claim(ids[(os.getpid() + k) % len(ids)], who)
        if claim is not None and not ports_in_use(claim.domain):
            return claim
        if claim is not None:
            claim.release()
    raise RuntimeError(
        f'every ROS_DOMAIN_ID in {ids.start}-{ids.stop - 1} is held by another ballplate run (see {domain_lock_dir()})'
    )


class GraphEnv(dict):
    """An environment dict that holds its domain's claim for as long as it is referenced."""

    claim: DomainClaim


def loopback_dds_vars() -> dict:
    """The DDS variables scripts/env.sh sets: the loopback Fast DDS profile, discovery from it."""
    from ballplate_common import netguard

    return {netguard.PROFILE_ENV: str(netguard.PROFILE_PATH), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT'}


def loopback_env(**extra) -> dict:
    """os.environ with DDS on loopback only (no domain claimed: the caller sets ROS_DOMAIN_ID)."""
    from ballplate_common import netguard

    env = {k: v for k, v in os.environ.items() if k != netguard.OPEN_ENV}
    env.update(loopback_dds_vars())
    env.update(extra)
    return env


def graph_env(**extra) -> GraphEnv:
    """os.environ with DDS on loopback only (the project's Fast DDS profile) and a ROS_DOMAIN_ID
    claimed for this environment: held (and marked BALLPLATE_DOMAIN_CLAIMED, so scripts/sim.sh and
    hw.sh do not claim it again) until the returned dict is dropped or env.claim.release() is called."""
    env = GraphEnv(os.environ)
    env.claim = claim_domain(f'graph_env in {Path(sys.argv[0]).name}')
    from ballplate_common import netguard

    env.pop(netguard.OPEN_ENV, None)
    env.update(loopback_dds_vars())
    env['ROS_DOMAIN_ID'] = env['BALLPLATE_DOMAIN_CLAIMED'] = str(env.claim.domain)
    env.update(extra)
    return env


def processes_mentioning(text: str) -> list:
    """PIDs of live processes (other than this one) whose command line contains text."""
    pids = []
    for proc in Path('/proc').iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            cmdline = (proc / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
        except OSError:
            continue
        if text in cmdline:
            pids.append(int(proc.name))
    return pids


def stat_fields(stat: Path) -> list[str]:
    """The fields of a /proc/<pid>/stat (or .../task/<tid>/stat) after the command name: index 0
    is field 3 (state), so field N of proc(5) is index N - 3 (ppid 1, utime 11, stime 12,
    policy 38)."""
    return stat.read_text().rsplit(')', 1)[1].split()


def cpu_seconds(pid: int) -> float:
    """A process's CPU time so far, every thread, user + system, s."""
    fields = stat_fields(Path(f'/proc/{pid}/stat'))
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def children(pid: int) -> list[int]:
    """PIDs of the live processes whose parent is ``pid`` (from /proc/<pid>/stat)."""
    out = []
    for proc in Path('/proc').iterdir():
        if proc.name.isdigit():
            try:
                if int(stat_fields(proc / 'stat')[1]) == pid:
                    out.append(int(proc.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


def node_process(script_pid: int, node: str) -> int:
    """The process of node ``node`` (started with ``-r __node:=<node>``) among a script's children:
    this run's, never another run's on the same machine."""
    for pid in children(script_pid):
        try:
            if f'__node:={node}' in Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode():
                return pid
        except OSError:
            pass
    raise RuntimeError(f'no {node} under pid {script_pid}')


def wait_for(predicate, timeout: float, what: str = 'condition', spin=None):
    """Poll ``predicate`` (calling ``spin`` first each time) until it is truthy; its value, or
    AssertionError naming ``what`` after ``timeout`` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if spin is not None:
            spin()
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f'{what}: not within {timeout} s')


def kill_leftovers(text: str) -> None:
    """SIGKILL whatever still mentions text, so a failed run cannot disturb later tests."""
    for pid in processes_mentioning(text):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
