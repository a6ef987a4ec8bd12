"""netguard's /proc parsing against hand-decoded lines and against this process's own sockets."""

import socket

from ballplate_common import netguard


def test_addresses_decode_as_the_kernel_writes_them():
    # /proc/net/udp: IPv4 as one little-endian word, port big-endian hex
    assert netguard.decode_address('0100007F:1F40') == ('127.0.0.1', 8000)
    assert netguard.decode_address('00000000:6824') == ('0.0.0.0', 26660)
    assert netguard.decode_address('020200C0:A2E9') == ('192.0.2.2', 41705)
    # IPv6: four little-endian words; ::1 is 00..01 in network order
    assert netguard.decode_address('00000000000000000000000001000000:0050') == ('::1', 80)
    assert netguard.decode_address('0000000000000000FFFF00000100007F:0050') == ('::ffff:7f00:1', 80)


def test_a_table_line_becomes_a_socket():
    table = (
        '  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode\n'
        ' 1: 0100007F:6824 00000000:0000 07 00000000:00000000 00:00000000 00000000     0        0 4242 2 0\n'
        ' 2: 00000000:A2E9 00000000:0000 07 00000000:00000000 00:00000000 00000000     0        0 4243 2 0\n'
    )
    sockets = netguard.parse_table(table, 'udp')
    assert sockets[4242] == netguard.Socket('udp', '127.0.0.1', 26660, 'unconnected', 4242)
    assert sockets[4242].loopback and not sockets[4243].loopback
    assert netguard.Socket('udp6', '::ffff:7f00:1', 1, 'unconnected', 1).loopback


def test_this_process_sockets_are_found_and_judged():
    inside, outside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        inside.bind(('127.0.0.1', 0))
        outside.bind(('0.0.0.0', 0))
        listener.bind(('0.0.0.0', 0))
        listener.listen(1)
        ports = {s.port: s for s in netguard.process_sockets()}
        assert ports[inside.getsockname()[1]].loopback
        exposed = {(s.protocol, s.port, s.state) for s in netguard.exposed_sockets()}
        assert ('udp', outside.getsockname()[1], 'unconnected') in exposed
        assert ('tcp', listener.getsockname()[1], 'listen') in exposed
        assert ('udp', inside.getsockname()[1], 'unconnected') not in exposed
        problem = netguard.loopback_problem({})
        assert (
            problem and f'0.0.0.0:{outside.getsockname()[1]}' in problem and 'FASTRTPS_DEFAULT_PROFILES_FILE' in problem
        )
        assert netguard.loopback_problem({'BALLPLATE_DDS_OPEN': '1'}) is None
    finally:
        inside.close(), outside.close(), listener.close()
