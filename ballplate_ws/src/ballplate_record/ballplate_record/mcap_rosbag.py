"""Writing MCAP files the way rosbag2's MCAP storage plugin does (pure: no rclpy).

What makes the file open in ``ros2 bag play/info``, Foxglove and the ``mcap`` CLI:

- header profile ``ros2``; one Schema per message type, encoding ``ros2msg``, name
  ``pkg/msg/Type``, data = the full concatenated definition (:func:`full_message_definition`,
  the same text rosbag2's message_definition_cache builds from the ament index);
- one Channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (the YAML
  list rosbag2 writes, :func:`qos_profiles_yaml`) and ``topic_type_hash`` (RIHS01_...);
- a Metadata record ``rosbag2`` with ``serialized_metadata`` (BagMetadata YAML, version 9, with
  ``ros_distro``) and ``ROS_DISTRO``;
- chunked, compressed, message-indexed, with summary, statistics and summary offsets on finish.

Crash safety (:class:`BagWriter`): the current chunk is closed and flushed to the OS at least every
``chunk_interval_s`` (and when it exceeds ``chunk_size`` bytes), so a SIGKILLed recorder leaves a
file whose complete chunks a non-seeking reader recovers (see ``mcap_records.read_records``).
"""

from __future__ import annotations

import os
import re
import sys
import time
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path

import lz4.frame
import yaml
import zstandard
from mcap.records import Chunk, ChunkIndex
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType, Writer

ROS_DISTRO_DEFAULT = 'jazzy'
BAG_METADATA_VERSION = 9  #: Jazzy's rosbag2 BagMetadata version (QoS policies as strings)
DELIMITER = '=' * 80 + '\n'
COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4, 'none': CompressionType.NONE}

# rosbag2's message_definition_cache regexes: a field type at a line start, primitives skipped.
_TYPENAME = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$')
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
PRIMITIVE_TYPES = frozenset(
    {
        'bool',
        'byte',
        'char',
        'float32',
        'float64',
        'int8',
        'uint8',
        'int16',
        'uint16',
        'int32',
        'uint32',
        'int64',
        'uint64',
        'string',
        'wstring',
    }
)


class DefinitionNotFound(LookupError):
    pass


def _share_dirs() -> list[Path]:
    """Share directories of the ament index (AMENT_PREFIX_PATH), then the interpreter's prefix.

    The pip-installed ROS wheels (.venv) put their interface files in <sys.prefix>/share without
    being on AMENT_PREFIX_PATH.
    """
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes += [sys.prefix]
    return [Path(p) / 'share' for p in dict.fromkeys(prefixes)]


def msg_file(type_name: str, share_dirs: Sequence[Path] | None = None) -> Path:
    match = _TYPENAME.match(type_name)
    if not match:
        raise DefinitionNotFound(f'message type name {type_name!r} is not pkg/msg/Type')
    pkg, ns, name = match.group(1), match.group(2) or 'msg', match.group(3)
    for share in share_dirs if share_dirs is not None else _share_dirs():
        path = share / pkg / ns / f'{name}.msg'
        if path.is_file():
            return path
    raise DefinitionNotFound(f'no {pkg}/{ns}/{name}.msg in the ament index (AMENT_PREFIX_PATH); is {pkg} installed?')


def msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text, sorted, as rosbag2 names them (pkg/Type)."""
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        ftype = m.group(1)
        if ftype in PRIMITIVE_TYPES:
            continue
        deps.add(ftype if '/' in ftype else f'{package}/{ftype}')
    return sorted(deps)


def full_message_definition(type_name: str, share_dirs: Sequence[Path] | None = None) -> str:
    """The concatenated .msg text rosbag2 stores as a ros2msg schema.

    The top-level .msg as it is on disk; then, depth first and each type once, a line of 80 '=',
    'MSG: pkg/Type' and that type's .msg text.
    """
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth <= 0:
            raise RuntimeError(f'message definition of {type_name} nests too deeply')
        path = msg_file(name, share_dirs)
        text = path.read_text(encoding='utf-8')
        out = text
        for dep in msg_dependencies(text, path.parent.parent.name):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + DELIMITER + f'MSG: {dep}\n' + expand(dep, depth - 1)
        return out

    return expand(type_name, 50)


# --------------------------------------------------------------------- QoS as rosbag2 writes it
RMW_DURATION_INFINITE_NS = 9_223_372_036_854_775_807


def _rmw_time(ns: int) -> dict[str, int]:
    ns = int(ns)
    if ns < 0 or ns >= RMW_DURATION_INFINITE_NS:
        ns = RMW_DURATION_INFINITE_NS
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_profile_dict(
    *,
    history: str,
    depth: int,
    reliability: str,
    durability: str,
    deadline_ns: int,
    lifespan_ns: int,
    liveliness: str,
    liveliness_lease_duration_ns: int,
    avoid_ros_namespace_conventions: bool,
) -> dict:
    """One offered QoS profile in rosbag2's metadata-version-9 layout (policies as rmw strings)."""
    return {
        'history': history,
        'depth': int(depth),
        'reliability': reliability,
        'durability': durability,
        'deadline': _rmw_time(deadline_ns),
        'lifespan': _rmw_time(lifespan_ns),
        'liveliness': liveliness,
        'liveliness_lease_duration': _rmw_time(liveliness_lease_duration_ns),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }


def qos_profiles_yaml(profiles: Iterable[Mapping]) -> str:
    """The ``offered_qos_profiles`` channel metadata string: a YAML sequence of profiles."""
    profiles = [dict(p) for p in profiles]
    if not profiles:
        return ''
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False)


def bag_metadata_yaml(ros_distro: str, storage_identifier: str = 'mcap') -> str:
    """A minimal, complete BagMetadata (rosbag2_storage yaml.hpp) for the 'rosbag2' record.

    rosbag2 overwrites counts, times and topics from the file's Statistics and Channels when it
    reads the file, so the record only has to parse and carry version and ros_distro.
    """
    return yaml.safe_dump(
        {
            'version': BAG_METADATA_VERSION,
            'storage_identifier': storage_identifier,
            'duration': {'nanoseconds': 0},
            'starting_time': {'nanoseconds_since_epoch': 0},
            'message_count': 0,
            'topics_with_message_count': [],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [],
            'files': [],
            'custom_data': {},
            'ros_distro': ros_distro,
        },
        sort_keys=False,
    )


# --------------------------------------------------------------------- the writer
#: zstd levels :class:`BagWriter` accepts (zstd's own range; negative levels are its fast modes)
ZSTD_LEVELS = (-7, 22)
#: lz4 frame levels (0-2: the fast compressor, 3-16: high compression)
LZ4_LEVELS = (0, 16)


class _LevelWriter(Writer):
    """mcap's Writer with a chosen compression level (mcap 1.6.0 compresses every chunk with
    zstd's and lz4's default levels and has no option for it).

    Overrides Writer's private chunk finaliser: the same records in the same order (Chunk,
    then its MessageIndex records, the ChunkIndex kept for the summary), only the compressor
    differs. The names are mcap 1.6.0's (requirements.txt pins it); test_mcap_rosbag reads
    files written at several levels with mcap's own reader.
    """

    def __init__(self, *args, level: int | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self._compression_type = kwargs.get('compression', CompressionType.ZSTD)
        self._compress: Callable[[bytes], bytes] | None = None  #: None: chunks stored uncompressed
        self.set_level(level)
        self.compress_s = 0.0  #: CPU seconds spent compressing chunks (this thread)

    def set_level(self, level: int | None) -> None:
        """The level of the chunks finished from now on (None: the library's default)."""
        compression = self._compression_type
        if compression == CompressionType.ZSTD:
            self._compress = zstandard.ZstdCompressor(level=level).compress if level is not None else zstandard.compress
        elif compression == CompressionType.LZ4:
            self._compress = (
                (lambda d: lz4.frame.compress(d, compression_level=level)) if level is not None else lz4.frame.compress
            )
        else:
            self._compress = None
        self._compression_name = {CompressionType.ZSTD: 'zstd', CompressionType.LZ4: 'lz4'}.get(compression, '')

    def _Writer__finalize_chunk(self):  # noqa: N802 (overrides Writer.__finalize_chunk)
        builder = self._Writer__chunk_builder
        if not builder or builder.num_messages == 0:
            return
        self._Writer__statistics.chunk_count += 1
        chunk_data = builder.end()
        t0 = time.thread_time()
        compressed = self._compress(chunk_data) if self._compress else chunk_data
        self.compress_s += time.thread_time() - t0
        chunk = Chunk(
            compression=self._compression_name,
            data=compressed,
            message_start_time=builder.message_start_time,
            message_end_time=builder.message_end_time,
            uncompressed_crc=zlib.crc32(chunk_data) if self._Writer__enable_crcs else 0,
            uncompressed_size=len(chunk_data),
        )
        records, stream = self._Writer__record_builder, self._Writer__stream
        self._Writer__flush()
        start = stream.tell()
        chunk.write(records)
        index = ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time,
            chunk_start_offset=start,
            chunk_length=records.count,
            message_index_offsets={},
            message_index_length=0,
            compression=chunk.compression,
            compressed_size=len(compressed),
            uncompressed_size=chunk.uncompressed_size,
        )
        self._Writer__flush()
        index_start = stream.tell()
        if self._Writer__index_types & IndexType.MESSAGE:
            for channel_id, message_index in builder.message_indices.items():
                index.message_index_offsets[channel_id] = index_start + records.count
                message_index.write(records)
        index.message_index_length = records.count
        self._Writer__flush()
        self._Writer__chunk_indices.append(index)
        builder.reset()


def _check_level(compression: str, level: int | None) -> None:
    if level is None:
        return
    levels = {'zstd': ZSTD_LEVELS, 'lz4': LZ4_LEVELS}.get(compression)
    if levels is None:
        raise ValueError(f'compression {compression!r} has no level')
    low, high = levels
    if isinstance(level, bool) or not isinstance(level, int) or not low <= level <= high:
        raise ValueError(f'{compression} level must be an integer in [{low}, {high}], got {level!r}')


class BagWriter:
    """An MCAP writer for raw CDR messages that closes chunks by size *and* by age.

    ``chunk_interval_s`` bounds what a SIGKILL can lose: every complete chunk is on the OS side
    of the file (``Writer.flush`` closes the chunk and flushes the stream). ``clock`` is the
    monotonic clock that ages chunks (injectable for tests).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        compression: str = 'zstd',
        compression_level: int | None = None,
        chunk_size: int = 1024 * 1024,
        chunk_interval_s: float = 0.5,
        ros_distro: str | None = None,
        library: str = 'ballplate_record',
        clock: Callable[[], float] = time.monotonic,
    ):
        if compression not in COMPRESSIONS:
            raise ValueError(f'unknown compression {compression!r}; known: {", ".join(COMPRESSIONS)}')
        _check_level(compression, compression_level)
        if not (chunk_interval_s > 0.0):
            raise ValueError(f'chunk_interval_s must be > 0, got {chunk_interval_s!r}')
        if chunk_size <= 0:
            raise ValueError(f'chunk_size must be > 0, got {chunk_size!r}')
        self.path = Path(path)
        self._stream = open(self.path, 'wb')
        self.compression, self.compression_level = compression, compression_level
        self._writer = _LevelWriter(
            self._stream, chunk_size=chunk_size, compression=COMPRESSIONS[compression], level=compression_level
        )
        self._writer.start(profile='ros2', library=library)
        self._clock = clock
        self._interval = float(chunk_interval_s)
        self._chunk_opened_at: float | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.message_count = 0
        self.finished = False
        distro = ros_distro or os.environ.get('ROS_DISTRO') or ROS_DISTRO_DEFAULT
        self._writer.add_metadata('rosbag2', {'serialized_metadata': bag_metadata_yaml(distro), 'ROS_DISTRO': distro})
        self.flush()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self._stream.flush()

    def add_topic(
        self, topic: str, type_name: str, definition: str, *, offered_qos_profiles: str = '', topic_type_hash: str = ''
    ) -> int:
        """Register a topic (schema once per type); returns its channel id."""
        if topic in self._channels:
            return self._channels[topic]
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._writer.register_schema(type_name, SchemaEncoding.ROS2, definition.encode('utf-8'))
            self._schemas[type_name] = schema_id
        metadata = {'offered_qos_profiles': offered_qos_profiles}
        if topic_type_hash:
            metadata['topic_type_hash'] = topic_type_hash
        channel_id = self._writer.register_channel(topic, MessageEncoding.CDR, schema_id, metadata)
        self._channels[topic] = channel_id
        return channel_id

    def write(
        self, channel_id: int, data: bytes, log_time_ns: int, publish_time_ns: int | None = None, sequence: int = 0
    ) -> None:
        if self.finished:
            raise RuntimeError(f'{self.path} is already finished')
        self._writer.add_message(
            channel_id=channel_id,
            log_time=int(log_time_ns),
            data=data,
            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
            sequence=int(sequence) & 0xFFFFFFFF,
        )
        self.message_count += 1
        if self._chunk_opened_at is None:
            self._chunk_opened_at = self._clock()
        else:
            self.maybe_flush()

    def maybe_flush(self) -> bool:
        """Close the open chunk if it is older than chunk_interval_s; True if it did."""
        if self._chunk_opened_at is not None and self._clock() - self._chunk_opened_at >= self._interval:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        self._writer.flush()  # finishes the chunk in progress and flushes the stream
        self._chunk_opened_at = None

    def set_compression_level(self, level: int | None) -> None:
        """Compress the chunks closed from now on at `level` (the recorder lowers zstd's level
        when an image topic joins)."""
        _check_level(self.compression, level)
        self._writer.set_level(level)
        self.compression_level = level

    @property
    def compress_cpu_s(self) -> float:
        """CPU seconds spent compressing chunks so far."""
        return self._writer.compress_s

    def finish(self) -> None:
        """Write the last chunk, indexes, summary and footer; close the file. Idempotent."""
        if self.finished:
            return
        self.finished = True
        self._writer.finish()
        self._stream.close()
