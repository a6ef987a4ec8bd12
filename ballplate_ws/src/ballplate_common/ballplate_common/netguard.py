"""Which network addresses a process has sockets on, from /proc (Linux), without rclpy.

The graph's DDS traffic stays on this host: scripts/env.sh loads the project's Fast DDS profile
(``config/fastdds_loopback.xml``: shared memory + UDP on 127.0.0.1). ``run_node`` calls
``check_loopback_only`` once the node exists, so that a profile that did not load (a typo in the
file, an environment without it) is seen at start-up instead of leaving ports open on the LAN
next to the motors. Opening the graph is the user's explicit choice: ``BALLPLATE_DDS_OPEN=1``.

A socket's local address comes from /proc/<pid>/net/{udp,udp6,tcp,tcp6} (every socket of the
network namespace, addresses as little-endian hex words), matched to the process through the
``socket:[inode]`` links in /proc/<pid>/fd.
"""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

#: scripts/env.sh sets this to the profile it loads; the variable Fast DDS 2.x reads
PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
#: set to 1 by a user who opens the graph to other machines on purpose
OPEN_ENV = 'BALLPLATE_DDS_OPEN'
PROFILE_PATH = Path(__file__).resolve().parent / 'config' / 'fastdds_loopback.xml'
#: the same without shared memory, for a real-time loop's process (the file says why)
LOOP_PROFILE_PATH = PROFILE_PATH.with_name('fastdds_loopback_loop.xml')

_TCP_STATES = {'01': 'established', '0A': 'listen'}


@dataclass(frozen=True)
class Socket:
    protocol: str  #: udp, udp6, tcp, tcp6
    address: str  #: local address, e.g. '127.0.0.1', '0.0.0.0', '::'
    port: int
    state: str  #: 'listen', 'established', 'unconnected', ... (TCP state names; UDP 'unconnected')
    inode: int

    @property
    def loopback(self) -> bool:
        ip = ipaddress.ip_address(self.address)
        if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
            ip = ip.ipv4_mapped
        return ip.is_loopback

    def __str__(self) -> str:
        host = f'[{self.address}]' if ':' in self.address else self.address
        return f'{self.protocol} {host}:{self.port} ({self.state})'


def decode_address(hex_address: str) -> tuple[str, int]:
    """'0100007F:1F40' -> ('127.0.0.1', 8000); IPv6 as four little-endian 32-bit words."""
    host_hex, port_hex = hex_address.split(':')
    raw = bytes.fromhex(host_hex)
    if len(raw) == 4:
        host = str(ipaddress.IPv4Address(raw[::-1]))
    elif len(raw) == 16:
        host = str(ipaddress.IPv6Address(b''.join(raw[i : i + 4][::-1] for i in range(0, 16, 4))))
    else:
        raise ValueError(f'not an IPv4/IPv6 address: {hex_address!r}')
    return host, int(port_hex, 16)


def parse_table(text: str, protocol: str) -> dict[int, Socket]:
    """One /proc/net/{udp,tcp}[6] table -> {inode: Socket}."""
    out = {}
    for line in text.splitlines()[1:]:
        cols = line.split()
        if len(cols) < 10:
            continue
        address, port = decode_address(cols[1])
        inode = int(cols[9])
        if protocol.startswith('tcp'):
            state = _TCP_STATES.get(cols[3], f'state {cols[3]}')
        else:
            state = 'unconnected' if cols[3] == '07' else 'connected'
        out[inode] = Socket(protocol, address, port, state, inode)
    return out


def process_sockets(pid: int | str = 'self') -> list[Socket]:
    """The IP sockets process ``pid`` holds open (empty where /proc is not Linux's)."""
    proc = Path('/proc') / str(pid)
    table: dict[int, Socket] = {}
    for protocol in ('udp', 'udp6', 'tcp', 'tcp6'):
        try:
            table.update(parse_table((proc / 'net' / protocol).read_text(), protocol))
        except OSError:
            continue
    found = []
    try:
        fds = list((proc / 'fd').iterdir())
    except OSError:
        return []
    for fd in fds:
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith('socket:['):
            inode = int(target[len('socket:[') : -1])
            if inode in table:
                found.append(table[inode])
    return sorted(found, key=lambda s: (s.protocol, s.address, s.port))


def exposed_sockets(pid: int | str = 'self') -> list[Socket]:
    """The sockets of ``pid`` reachable from another machine: bound to anything but loopback."""
    return [s for s in process_sockets(pid) if not s.loopback]


def loopback_problem(environ=None, pid: int | str = 'self') -> str | None:
    """None when nothing of this process listens beyond loopback (or the user opened the graph),
    else the text of the problem: which sockets, and why the profile did not hold."""
    env = os.environ if environ is None else environ
    if env.get(OPEN_ENV, '') == '1':
        return None
    exposed = exposed_sockets(pid)
    if not exposed:
        return None
    where = ', '.join(str(s) for s in exposed)
    profile = env.get(PROFILE_ENV, '')
    if not profile:
        cause = (
            f'{PROFILE_ENV} is not set: start nodes from the scripts or `source scripts/env.sh` '
            f'(it loads {PROFILE_PATH.name})'
        )
    else:
        cause = (
            f'the Fast DDS profile {profile} did not keep them on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE='
            f'{env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "unset")}; the profile needs SYSTEM_DEFAULT)'
        )
    return (
        f'sockets beyond loopback: {where}; {cause}. To open the graph to other machines on purpose set '
        f'{OPEN_ENV}=1 (docs/reliability.md, "Network")'
    )
