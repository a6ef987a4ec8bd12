"""Reading an MCAP file record by record, surviving damage (pure: mcap, no rclpy).

The file is opened read-only and scanned record by record, so a file cut short by a crash
(SIGKILL, power loss) yields every complete record before the cut: :func:`read_records` stops at
the last whole record instead of failing, and says ``truncated``. A chunk that does not
decompress or fails its CRC is skipped and listed (``RawBag.lost_chunks``: its time range and
messages per topic, from the chunk header and the message indexes after it); every other chunk
is read. What the messages mean (the topic contract) is ``bag``'s.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import get_chunk_data_stream

MAGIC = b'\x89MCAP0\r\n'


class BagError(RuntimeError):
    pass


# ----------------------------------------------------------------------------- raw records
def complete_prefix(f) -> tuple[int, bool]:
    """(byte length of the header magic + whole records, True if the file ends with a footer).

    Walks the 9-byte record headers (opcode u8, length u64) without reading bodies.
    """
    f.seek(0, io.SEEK_END)
    size = f.tell()
    f.seek(0)
    if f.read(8) != MAGIC:
        raise BagError('not an MCAP file (bad magic)')
    offset = 8
    while offset + 9 <= size:
        f.seek(offset)
        opcode, length = struct.unpack('<BQ', f.read(9))
        end = offset + 9 + length
        if end > size:
            break
        offset = end
        if opcode == Opcode.FOOTER:
            f.seek(0)
            return size, True
    f.seek(0)
    return offset, False


@dataclass
class LostChunk:
    """A chunk that could not be read (corrupted data, bad CRC, unknown compression, broken
    framing), with what the file still says about it: the receive-time range and, from the
    message index records that follow a chunk, how many messages of each channel it held."""

    offset: int  #: file offset of the record (or of the damage)
    error: str
    start_ns: int | None = None  #: log_time range (the chunk header, else the index)
    end_ns: int | None = None
    messages: dict[int, int] = field(default_factory=dict)  #: channel id -> messages lost
    length: int = 0  #: bytes skipped

    def describe(self, channels: dict[int, Channel] | None = None) -> str:
        # the end can be unknown while the start is not: a lost chunk closed by the next chunk
        # (not by a message) spans from the last message read to an unknown time
        end = '?' if self.end_ns is None else f'{self.end_ns * 1e-9:.3f}'
        span = 'times unknown' if self.start_ns is None else f'log time {self.start_ns * 1e-9:.3f}-{end} s'
        known = channels or {}

        def name(c: int) -> str:
            channel = known.get(c)
            return channel.topic if channel else f'channel {c}'

        counts = ', '.join(f'{name(c)}: {n}' for c, n in sorted(self.messages.items()))
        return (
            f'unreadable chunk at byte {self.offset} ({span}; '
            + (f'{sum(self.messages.values())} messages: {counts}' if self.messages else 'message count unknown')
            + f'): {self.error}'
        )


@dataclass
class RawBag:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    statistics: Statistics | None = None
    truncated: bool = False
    lost_chunks: list[LostChunk] = field(default_factory=list)
    #: messages of a channel whose definition was in a lost chunk (and not in the summary)
    unknown_channel_messages: int = 0


_FOOTER_BODY = 8 + 8 + 4  # summary_start, summary_offset_start, summary_crc
_FOOTER_RECORD = 1 + 8 + _FOOTER_BODY
# Each record type's reader, from its body: a Message's data runs to the end of the body, so its
# reader needs the length; the other types' readers take the stream only.
_RECORD_READERS: dict[int, Callable[[ReadDataStream, int], McapRecord]] = {
    Opcode.HEADER: lambda s, _: Header.read(s),
    Opcode.SCHEMA: lambda s, _: Schema.read(s),
    Opcode.CHANNEL: lambda s, _: Channel.read(s),
    Opcode.MESSAGE: Message.read,
    Opcode.CHUNK: lambda s, _: Chunk.read(s),
    Opcode.MESSAGE_INDEX: lambda s, _: MessageIndex.read(s),
    Opcode.CHUNK_INDEX: lambda s, _: ChunkIndex.read(s),
    Opcode.METADATA: lambda s, _: Metadata.read(s),
    Opcode.METADATA_INDEX: lambda s, _: MetadataIndex.read(s),
    Opcode.STATISTICS: lambda s, _: Statistics.read(s),
    Opcode.ATTACHMENT: lambda s, _: Attachment.read(s),
    Opcode.ATTACHMENT_INDEX: lambda s, _: AttachmentIndex.read(s),
    Opcode.SUMMARY_OFFSET: lambda s, _: SummaryOffset.read(s),
    Opcode.DATA_END: lambda s, _: DataEnd.read(s),
    Opcode.FOOTER: lambda s, _: Footer.read(s),
}


def _parse(opcode: int, body: bytes):
    return _RECORD_READERS[opcode](ReadDataStream(io.BytesIO(body)), len(body))


def _footer(f, size: int) -> tuple[int, int] | None:
    """(summary_start, footer offset) if the file ends with a well-formed footer and magic."""
    if size < 2 * len(MAGIC) + _FOOTER_RECORD:
        return None
    at = size - len(MAGIC) - _FOOTER_RECORD
    f.seek(at)
    tail = f.read(_FOOTER_RECORD + len(MAGIC))
    opcode, length = struct.unpack_from('<BQ', tail)
    if tail[-len(MAGIC) :] != MAGIC or opcode != Opcode.FOOTER or length != _FOOTER_BODY:
        return None
    (summary_start,) = struct.unpack_from('<Q', tail, 9)
    return (summary_start if len(MAGIC) <= summary_start <= at else 0), at


def _summary(f, start: int, end: int) -> tuple[dict, dict, list, Statistics | None]:
    """Schemas, channels, chunk offsets and statistics from the summary section; empty if it is
    damaged."""
    schemas, channels, chunk_offsets, statistics = {}, {}, [], None
    f.seek(start)
    data = f.read(end - start)
    pos = 0
    try:
        while pos + 9 <= len(data):
            opcode, length = struct.unpack_from('<BQ', data, pos)
            body = data[pos + 9 : pos + 9 + length]
            pos += 9 + length
            if opcode == Opcode.SCHEMA:
                r = _parse(opcode, body)
                schemas[r.id] = r
            elif opcode == Opcode.CHANNEL:
                r = _parse(opcode, body)
                channels[r.id] = r
            elif opcode == Opcode.CHUNK_INDEX:
                chunk_offsets.append(_parse(opcode, body).chunk_start_offset)
            elif opcode == Opcode.STATISTICS:
                statistics = _parse(opcode, body)
    except Exception:  # noqa: BLE001 - a damaged summary only costs the shortcut
        return {}, {}, [], None
    return schemas, channels, sorted(chunk_offsets), statistics


def _chunk_records(chunk: Chunk) -> list:
    """The records of a chunk, decompressed and CRC-checked; raises on any damage."""
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    if chunk.uncompressed_crc == 0 and size != chunk.uncompressed_size:
        raise BagError(f'chunk decompressed to {size} bytes, header says {chunk.uncompressed_size}')
    records = []
    while stream.count < size:
        opcode = stream.read1()
        length = stream.read8()
        if opcode in (Opcode.MESSAGE, Opcode.CHANNEL, Opcode.SCHEMA):
            records.append(_parse(opcode, stream.read(length)))
        else:
            stream.read(length)
    return records


def read_records(
    path: str | Path, topics: Iterable[str] | None = None
) -> tuple[RawBag, Iterator[tuple[Channel, Message]]]:
    """Open `path` read-only; return the bag's bookkeeping and an iterator of (channel, message).

    Messages come in file order (chunks are time-ordered as the recorder writes them). The
    iterator must be consumed before ``raw.statistics``, ``raw.lost_chunks`` and the metadata
    written after the last message are filled in.

    What it survives: a file cut short (stops at the last whole record, ``truncated``); a chunk
    whose data does not decompress or fails its CRC (skipped, listed in ``lost_chunks`` with its
    time range and, from the message indexes after it, the messages per channel it held; the
    channels it defined come from the summary when the file has one); a record whose length is
    damaged (the reader resumes at the next chunk the summary's chunk index names, else stops
    there as at a cut).
    """
    wanted = None if topics is None else set(topics)
    raw = RawBag()
    f = open(path, 'rb')
    f.seek(0, io.SEEK_END)
    size = f.tell()
    f.seek(0)
    if f.read(len(MAGIC)) != MAGIC:
        f.close()
        raise BagError(f'{path}: not an MCAP file (bad magic)')
    footer = _footer(f, size)
    raw.truncated = footer is None
    chunk_offsets: list[int] = []
    data_end = size
    if footer is not None:
        summary_start, footer_at = footer
        data_end = summary_start or footer_at
        if summary_start:
            raw.schemas, raw.channels, chunk_offsets, raw.statistics = _summary(f, summary_start, footer_at)

    def iterate() -> Iterator[tuple[Channel, Message]]:
        offset = len(MAGIC)
        lost: LostChunk | None = None  # the lost chunk whose message indexes may follow
        last_ns: int | None = None  # log time of the last message read

        def take(record: McapRecord) -> Channel | None:
            """A Channel or Schema goes into raw; a Message -> its channel when it is to be yielded
            (None for an unknown channel, counted, or an unwanted topic)."""
            nonlocal last_ns
            if isinstance(record, Channel):
                raw.channels[record.id] = record
            elif isinstance(record, Schema):
                raw.schemas[record.id] = record
            elif isinstance(record, Message):
                channel = raw.channels.get(record.channel_id)
                if channel is None:
                    raw.unknown_channel_messages += 1
                    return None
                last_ns = record.log_time
                if wanted is None or channel.topic in wanted:
                    return channel
            return None

        def close_lost(next_ns: int | None) -> None:
            nonlocal lost
            if lost is not None and lost.start_ns is None:
                lost.start_ns, lost.end_ns = last_ns, next_ns
            lost = None

        try:
            while offset + 9 <= data_end:
                f.seek(offset)
                opcode, length = struct.unpack('<BQ', f.read(9))
                end = offset + 9 + length
                if opcode not in _RECORD_READERS or end > data_end:
                    resume = next((o for o in chunk_offsets if o > offset), None)
                    if footer is None and resume is None:
                        break  # a cut: truncated, as before
                    close_lost(None)
                    lost = LostChunk(
                        offset,
                        f'damaged record framing (opcode {opcode:#x}, length {length})',
                        length=(resume or data_end) - offset,
                    )
                    raw.lost_chunks.append(lost)
                    if resume is None:
                        break
                    offset = resume
                    continue
                body = f.read(length)
                offset = end
                if opcode == Opcode.MESSAGE_INDEX:
                    if lost is not None:
                        try:
                            index = _parse(opcode, body)
                        except Exception:  # noqa: BLE001
                            continue
                        times = [t for t, _ in index.records]
                        if times:
                            lost.messages[index.channel_id] = len(times)
                            if lost.start_ns is None:
                                lost.start_ns, lost.end_ns = min(times), max(times)
                            else:
                                lost.start_ns = min(lost.start_ns, min(times))
                                lost.end_ns = max(lost.end_ns, max(times))
                    continue
                if opcode == Opcode.CHUNK:
                    close_lost(None)
                    try:
                        chunk = _parse(opcode, body)
                    except Exception as exc:  # noqa: BLE001
                        lost = LostChunk(offset - 9 - length, f'chunk header: {exc!r}', length=length)
                        raw.lost_chunks.append(lost)
                        continue
                    try:
                        records = _chunk_records(chunk)
                    except Exception as exc:  # noqa: BLE001 (zstd, lz4, CRC, struct)
                        sane = chunk.message_start_time <= chunk.message_end_time
                        lost = LostChunk(
                            offset - 9 - length,
                            f'{chunk.compression or "uncompressed"} data: {exc}',
                            chunk.message_start_time if sane else None,
                            chunk.message_end_time if sane else None,
                            length=length,
                        )
                        raw.lost_chunks.append(lost)
                        continue
                    for record in records:
                        channel = take(record)
                        if channel is not None:
                            yield channel, record
                    continue
                try:
                    record = _parse(opcode, body)
                except Exception as exc:  # noqa: BLE001
                    if opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
                        raw.lost_chunks.append(
                            LostChunk(offset - 9 - length, f'{Opcode(opcode).name} record: {exc!r}', length=length)
                        )
                    continue
                if isinstance(record, Message):
                    close_lost(record.log_time)
                    channel = take(record)
                    if channel is not None:
                        yield channel, record
                elif isinstance(record, (Channel, Schema)):
                    take(record)
                elif isinstance(record, Metadata):
                    raw.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Statistics):
                    raw.statistics = record
                elif isinstance(record, DataEnd):
                    break
        finally:
            f.close()

    return raw, iterate()
