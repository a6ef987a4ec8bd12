"""DYNAMIXEL Protocol 2.0 framing: CRC-16, byte stuffing, instruction and status packets.

Packet (e-Manual, Protocol 2.0)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | (ERR) | PARAM... | CRC_L CRC_H

LEN counts INST, (ERR,) the parameters and the CRC, after byte stuffing. Stuffing: wherever
FF FF FD appears from INST to the last parameter, an extra FD follows it. The CRC (CRC-16,
polynomial 0x8005, initial value 0, MSB first, no final XOR) covers the whole stuffed packet
from the first header byte to the last parameter.

The emulator speaks through this module; the driver speaks through dynamixel_sdk, so the two
implementations check each other in the tests. No rclpy here.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b'\xff\xff\xfd\x00'
BROADCAST_ID = 0xFE

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REG_WRITE = 0x04
INST_ACTION = 0x05
INST_FACTORY_RESET = 0x06
INST_REBOOT = 0x08
INST_CLEAR = 0x10
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93

ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07
ALERT = 0x80

#: Shortest packet: header(4) ID(1) LEN(2) INST(1) CRC(2).
MIN_PACKET = 10


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray) -> int:
    crc = 0
    for byte in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(payload: bytes) -> bytes:
    """Insert an FD after every FF FF FD (payload = INST .. last parameter)."""
    out = bytearray()
    for byte in payload:
        out.append(byte)
        if byte == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(payload: bytes) -> bytes:
    """Drop the FD that follows every FF FF FD."""
    out = bytearray()
    i = 0
    while i < len(payload):
        out.append(payload[i])
        if (
            payload[i] == 0xFD
            and len(out) >= 3
            and out[-3] == 0xFF
            and out[-2] == 0xFF
            and i + 1 < len(payload)
            and payload[i + 1] == 0xFD
        ):
            i += 1  # skip the stuffing byte
        i += 1
    return bytes(out)


def build_packet(dxl_id: int, instruction: int, params: bytes = b'', error: int | None = None) -> bytes:
    """An instruction packet, or a status packet when ``error`` is given (instruction 0x55)."""
    if not 0 <= dxl_id <= 0xFE or dxl_id == 0xFD:
        raise ValueError(f'invalid packet ID {dxl_id}')
    body = bytes([instruction]) + (bytes([error]) if error is not None else b'') + bytes(params)
    body = stuff(body)
    length = len(body) + 2
    packet = HEADER + bytes([dxl_id, length & 0xFF, length >> 8]) + body
    crc = crc16(packet)
    return packet + bytes([crc & 0xFF, crc >> 8])


def build_status(dxl_id: int, error: int, params: bytes = b'') -> bytes:
    return build_packet(dxl_id, INST_STATUS, params, error=error)


@dataclass(frozen=True)
class Packet:
    dxl_id: int
    instruction: int
    params: bytes  #: unstuffed; for a status packet the parameters after the error byte
    error: int | None = None
    crc_ok: bool = True


class PacketParser:
    """Incremental receiver: feed bytes, take complete packets (with their CRC verdict).

    Follows the reception order of the e-Manual: find FF FF FD 00 (not FF FF FD FD), read
    LEN bytes, check the CRC over the stuffed packet, then unstuff.
    """

    def __init__(self, status: bool = False, max_length: int = 1024) -> None:
        self._buffer = bytearray()
        self._status = status
        self._max_length = max_length

    def feed(self, data: bytes) -> list[Packet]:
        self._buffer.extend(data)
        packets: list[Packet] = []
        while True:
            packet = self._take()
            if packet is None:
                return packets
            packets.append(packet)

    def _take(self) -> Packet | None:
        buf = self._buffer
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # keep a possible partial header at the end
                del buf[: max(0, len(buf) - 3)]
                return None
            if start:
                del buf[:start]
            if len(buf) < 7:
                return None
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > self._max_length or buf[4] == 0xFD or buf[4] == 0xFF:
                del buf[:1]  # not a real header: resynchronise
                continue
            total = 7 + length
            if len(buf) < total:
                return None
            raw = bytes(buf[:total])
            del buf[:total]
            crc_ok = crc16(raw[:-2]) == (raw[-2] | (raw[-1] << 8))
            body = unstuff(raw[7:-2])
            if self._status:
                if len(body) < 2:
                    return Packet(raw[4], body[0] if body else 0, b'', None, False)
                return Packet(raw[4], body[0], body[2:], body[1], crc_ok)
            return Packet(raw[4], body[0], body[1:], None, crc_ok)
