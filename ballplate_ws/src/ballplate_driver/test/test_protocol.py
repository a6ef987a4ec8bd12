"""Protocol 2.0 framing against the packets printed in the ROBOTIS e-Manual (Protocol 2.0 page)."""

import pytest

from ballplate_driver import protocol as p2


def h(text):
    return bytes.fromhex(text)


# (id, instruction, params, error, full packet) -- examples of the e-Manual
EXAMPLES = [
    (1, p2.INST_PING, b'', None, 'ff ff fd 00 01 03 00 01 19 4e'),
    (1, p2.INST_STATUS, h('06 04 26'), 0, 'ff ff fd 00 01 07 00 55 00 06 04 26 65 5d'),
    (1, p2.INST_READ, h('84 00 04 00'), None, 'ff ff fd 00 01 07 00 02 84 00 04 00 1d 15'),
    (1, p2.INST_STATUS, h('a6 00 00 00'), 0, 'ff ff fd 00 01 08 00 55 00 a6 00 00 00 8c c0'),
    (1, p2.INST_WRITE, h('74 00 00 02 00 00'), None, 'ff ff fd 00 01 09 00 03 74 00 00 02 00 00 ca 89'),
    (1, p2.INST_STATUS, b'', 0, 'ff ff fd 00 01 04 00 55 00 a1 0c'),
    (1, p2.INST_REBOOT, b'', None, 'ff ff fd 00 01 03 00 08 2f 4e'),
    (0xFE, p2.INST_SYNC_READ, h('84 00 04 00 01 02'), None, 'ff ff fd 00 fe 09 00 82 84 00 04 00 01 02 ce fa'),
    (2, p2.INST_STATUS, h('1f 08 00 00'), 0, 'ff ff fd 00 02 08 00 55 00 1f 08 00 00 ba be'),
    (
        0xFE,
        p2.INST_SYNC_WRITE,
        h('74 00 04 00 01 96 00 00 00 02 aa 00 00 00'),
        None,
        'ff ff fd 00 fe 11 00 83 74 00 04 00 01 96 00 00 00 02 aa 00 00 00 82 87',
    ),
]


@pytest.mark.parametrize('dxl_id, inst, params, error, expected', EXAMPLES)
def test_packets_match_the_emanual(dxl_id, inst, params, error, expected):
    if error is None:
        assert p2.build_packet(dxl_id, inst, params) == h(expected)
    else:
        assert p2.build_status(dxl_id, error, params) == h(expected)


def test_stuffing_inserts_fd_after_ff_ff_fd_and_round_trips():
    payload = h('03 ff ff fd 10 ff ff fd fd')
    stuffed = p2.stuff(payload)
    assert stuffed == h('03 ff ff fd fd 10 ff ff fd fd fd')
    assert p2.unstuff(stuffed) == payload


def test_parser_unstuffs_and_checks_crc_split_feeds_and_garbage():
    params = h('74 00 ff ff fd 00')  # a Write whose data contains the header pattern
    packet = p2.build_packet(1, p2.INST_WRITE, params)
    assert packet[5] == len(params) + 1 + 1 + 2  # LEN counts the stuffing byte
    parser = p2.PacketParser()
    got = parser.feed(b'\x00\xff\x12' + packet[:5])
    got += parser.feed(packet[5:])
    assert len(got) == 1 and got[0].crc_ok and got[0].params == params and got[0].dxl_id == 1
    bad = packet[:-1] + bytes([packet[-1] ^ 1])
    (result,) = parser.feed(bad)
    assert not result.crc_ok


def test_status_parser_separates_error_byte():
    parser = p2.PacketParser(status=True)
    (packet,) = parser.feed(p2.build_status(2, 0x84, h('01 02')))
    assert (packet.dxl_id, packet.instruction, packet.error, packet.params) == (2, 0x55, 0x84, h('01 02'))
