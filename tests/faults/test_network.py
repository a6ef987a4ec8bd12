"""Item 5 of the fault list: DDS sockets on every interface.

Two real rclpy processes (a talker and a listener) on one domain, under three environments; their
sockets are read from /proc (ballplate_common.netguard), not from what DDS says of itself:
  * what the scripts did before the profile: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST alone
    -> Fast DDS binds its unicast ports on 0.0.0.0 (reachable from the LAN);
  * the profile with LOCALHOST -> rmw_fastrtps adds a UDP transport of its own without an
    allowlist (sockets on 0.0.0.0 and the external address): why env.sh pairs it with SYSTEM_DEFAULT;
  * scripts/env.sh's pair (the profile + SYSTEM_DEFAULT) -> every socket on 127.0.0.1, and the two
    processes still discover each other and exchange messages (the graph works).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from ballplate_common import netguard
from ballplate_common.testing import graph_env

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]

PEER = textwrap.dedent("""
    import sys, time, rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node(sys.argv[1])
    got = []
    if sys.argv[1] == 'talker':
        pub = node.create_publisher(String, 'probe', 10)
        node.create_timer(0.05, lambda: pub.publish(String(data='hello')))
    else:
        node.create_subscription(String, 'probe', lambda m: got.append(m.data), 10)
    print('up', flush=True)
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(f'received {len(got)}', flush=True)
""")


def run_pair(env: dict, seconds: float = 4.0, listener_env: dict | None = None):
    """Start talker and listener (under `listener_env` when given, else `env`); after 2 s read both
    processes' sockets; return them and the count received."""
    procs = [
        subprocess.Popen(
            [sys.executable, '-c', PEER, role, str(seconds)],
            env=env if role == 'talker' or listener_env is None else listener_env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for role in ('talker', 'listener')
    ]
    try:
        for proc in procs:
            assert proc.stdout.readline().strip() == 'up', proc.stderr.read()
        time.sleep(2.0)
        sockets = [netguard.process_sockets(proc.pid) for proc in procs]
        outs = [proc.communicate(timeout=30)[0] for proc in procs]
    finally:
        for proc in procs:
            proc.kill()
    received = int(outs[1].split('received ')[-1])
    return sockets, received


def environment(profile: bool, discovery_range: str) -> dict:
    env = graph_env()
    env.pop(netguard.OPEN_ENV, None)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = discovery_range
    if profile:
        env[netguard.PROFILE_ENV] = str(netguard.PROFILE_PATH)
    else:
        env.pop(netguard.PROFILE_ENV, None)
    return env


def test_localhost_discovery_alone_binds_every_interface():
    sockets, received = run_pair(environment(profile=False, discovery_range='LOCALHOST'))
    assert received > 0
    for held in sockets:
        exposed = [s for s in held if not s.loopback]
        assert any(s.address == '0.0.0.0' for s in exposed), held


def test_the_profile_under_localhost_still_gets_rmws_own_transport():
    sockets, _ = run_pair(environment(profile=True, discovery_range='LOCALHOST'))
    assert all(any(not s.loopback for s in held) for held in sockets), sockets


def env_of_the_scripts() -> dict:
    """The environment scripts/env.sh gives every node (sourced in bash, as the scripts do)."""
    base = graph_env()
    for name in (netguard.PROFILE_ENV, netguard.OPEN_ENV, 'ROS_AUTOMATIC_DISCOVERY_RANGE'):
        base.pop(name, None)
    out = subprocess.run(
        ['bash', '-c', f'source {REPO}/scripts/env.sh && env -0'], env=base, capture_output=True, check=True
    ).stdout
    return dict(item.split('=', 1) for item in out.decode().split('\0') if '=' in item)


def test_the_scripts_profile_keeps_every_socket_on_loopback_and_the_graph_talks():
    env = env_of_the_scripts()
    assert env.get(netguard.PROFILE_ENV) == str(netguard.PROFILE_PATH)
    sockets, received = run_pair(env)
    assert received >= 10  # 20 Hz for ~2 s after discovery
    for held in sockets:
        assert held, 'no sockets seen: /proc not readable?'
        assert [s for s in held if not s.loopback] == []


def test_a_node_whose_profile_did_not_hold_refuses_to_start():
    """The profile set but defeated (LOCALHOST makes rmw add its open transport): the node names the
    sockets and exits 2 before it spins; the same node under env.sh's environment starts."""
    exe = REPO / 'ballplate_ws' / 'install' / 'ballplate_control' / 'lib' / 'ballplate_control' / 'reference'
    env = environment(profile=True, discovery_range='LOCALHOST')
    proc = subprocess.run([str(exe)], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert 'sockets beyond loopback' in proc.stderr and '0.0.0.0' in proc.stderr, proc.stderr
    started = subprocess.Popen(
        [str(exe)], env=env_of_the_scripts(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        time.sleep(3.0)
        assert started.poll() is None, started.communicate()[0]
    finally:
        started.terminate()
        out = started.communicate(timeout=30)[0]
    assert 'sockets beyond loopback' not in out, out


FRAMES = textwrap.dedent("""
    import sys, time, rclpy
    from sensor_msgs.msg import Image
    rclpy.init()
    node = rclpy.create_node('frames_' + sys.argv[1])
    got = []
    if sys.argv[1] == 'pub':
        pub = node.create_publisher(Image, 'frames', 10)
        msg = Image(height=240, width=320, encoding='bgr8', step=960, data=bytes(230400))
        while pub.get_subscription_count() == 0:
            rclpy.spin_once(node, timeout_sec=0.01)
        print('up', flush=True)
        for _ in range(600):
            pub.publish(msg)
            rclpy.spin_once(node, timeout_sec=0.002)
        time.sleep(1.0)
    else:
        node.create_subscription(Image, 'frames', lambda m: got.append(1), 10)
        end = time.monotonic() + float(sys.argv[2])
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)
        print(f'received {len(got)}', flush=True)
""")


def udp_out_datagrams() -> int:
    lines = [line.split() for line in Path('/proc/net/snmp').read_text().splitlines() if line.startswith('Udp:')]
    return int(lines[1][lines[0].index('OutDatagrams')])


def test_frames_between_processes_go_over_shared_memory():
    """320x240 frames between two processes under env.sh's environment travel over shared memory,
    not UDP on 127.0.0.1: a frame over UDP is >= 4 datagrams (64 KiB each), so 600 frames would be
    >= 2400; over shared memory only discovery and heartbeats use UDP. (A profile that named a
    defaultUnicastLocatorList sent every frame over UDP, and the kernel dropped some of them.)

    The counter is the whole network namespace's: other processes' UDP on this machine (another
    DDS graph: 741 datagrams in the window once, against 600 frames received) adds to it. So the
    traffic of an equal window before the frames is subtracted, and the bound is half of what UDP
    frames would need (2 datagrams a frame), not one."""
    env = env_of_the_scripts()
    sub = subprocess.Popen([sys.executable, '-c', FRAMES, 'sub', '12'], env=env, stdout=subprocess.PIPE, text=True)
    pub = subprocess.Popen([sys.executable, '-c', FRAMES, 'pub'], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert pub.stdout.readline().strip() == 'up'
        before = udp_out_datagrams()
        started = time.monotonic()
        pub.wait(timeout=60)
        after = udp_out_datagrams()
        window = time.monotonic() - started
        received = int(sub.communicate(timeout=60)[0].split('received ')[-1])
        # the same length of time with the pair gone: everybody else's UDP
        quiet = udp_out_datagrams()
        time.sleep(window)
        background = udp_out_datagrams() - quiet
    finally:
        for proc in (sub, pub):
            proc.kill()
    assert received > 100, received
    assert after - before - background < 2 * received, (after - before, background, received)


def test_the_loop_profile_is_the_default_without_shared_memory():
    """config/fastdds_loopback_loop.xml (a real-time loop's process) differs from the default profile
    only by the shared-memory transport (and its name): the same loopback rules hold for it."""
    import xml.etree.ElementTree as ET

    ns = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}

    def shape(path: Path) -> tuple:
        root = ET.parse(path).getroot()
        transports = root.find('f:profiles/f:transport_descriptors', ns)
        kinds = {d.findtext('f:transport_id', namespaces=ns): d.findtext('f:type', namespaces=ns) for d in transports}
        participant = root.find('f:profiles/f:participant', ns)
        used = [t.text for t in participant.find('f:rtps/f:userTransports', ns)]
        for d in list(transports):
            if d.findtext('f:type', namespaces=ns) == 'SHM':
                transports.remove(d)
        users = participant.find('f:rtps/f:userTransports', ns)
        for t in list(users):
            if kinds[t.text] == 'SHM':
                users.remove(t)
        participant.set('profile_name', '')
        return ET.tostring(root), sorted(kinds[t] for t in used)

    default, default_kinds = shape(netguard.PROFILE_PATH)
    loop, loop_kinds = shape(netguard.LOOP_PROFILE_PATH)
    assert default_kinds == ['SHM', 'UDPv4'] and loop_kinds == ['UDPv4']
    assert loop == default


def test_the_loop_profile_keeps_every_socket_on_loopback_and_talks_to_the_default():
    """A talker on the loop profile and a listener on the default one (the simulator and a
    controller): every socket on 127.0.0.1, and they exchange messages (over UDP)."""
    env = env_of_the_scripts()
    sockets, received = run_pair(
        {**env, netguard.PROFILE_ENV: str(netguard.LOOP_PROFILE_PATH)},
        listener_env={**env, netguard.PROFILE_ENV: str(netguard.PROFILE_PATH)},
    )
    assert received >= 10
    for held in sockets:
        assert held and [s for s in held if not s.loopback] == []
