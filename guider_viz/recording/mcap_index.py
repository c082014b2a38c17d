"""Random access to the messages of one MCAP file through its index.

Opening reads only the summary section (schemas, channels, chunk indexes) and,
per channel on demand, the MessageIndex records that follow each chunk: that
gives every message's log time and position without decompressing anything.
A message's bytes are read by decompressing its chunk once (bounded LRU cache).
Files without a usable summary (unindexed or cut short) fall back to one
linear scan that builds the same index and reports what it had to skip.
"""

from __future__ import annotations

import io
import struct
import threading
import zlib
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, MessageIndex, Schema

from guider_viz.errors import RecordingError

_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")
_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
#: Upper bound on a single record we agree to read (guards against corrupt lengths).
MAX_RECORD_BYTES = 1 << 31
#: Unchunked messages have this chunk number in a :class:`ChannelIndex`.
UNCHUNKED = -1


@dataclass(frozen=True)
class ChannelInfo:
    """A channel (topic) with its schema name and encodings."""

    channel_id: int
    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class ChannelIndex:
    """Where each message of one channel lives, sorted by log time.

    ``chunk[i]`` is an index into the file's chunk list (or :data:`UNCHUNKED`,
    then ``offset[i]`` is a file offset); ``offset[i]`` is the message record's
    offset inside the decompressed chunk.
    """

    log_time_ns: np.ndarray
    chunk: np.ndarray
    offset: np.ndarray

    def __len__(self) -> int:
        return len(self.log_time_ns)


@dataclass(frozen=True)
class _ChunkLocation:
    start_offset: int
    message_index_offsets: dict[int, int]


def _decompress(compression: str, data: bytes, uncompressed_size: int) -> bytes:
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=uncompressed_size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    if compression == "":
        return data
    raise McapError(f"unsupported chunk compression {compression!r}")


class McapIndex:
    """The index of one MCAP file: channels, per-channel message positions, raw reads.

    Thread-safe for reads. ``warnings`` lists what a fallback scan skipped.
    """

    def __init__(self, path: str | Path, chunk_cache_size: int = 8) -> None:
        self.path = Path(path)
        self.warnings: list[str] = []
        self._lock = threading.Lock()
        self._chunk_cache: OrderedDict[int, bytes] = OrderedDict()
        self._chunk_cache_size = chunk_cache_size
        self._channel_indexes: dict[int, ChannelIndex] = {}
        try:
            self._file = open(self.path, "rb")
        except OSError as exc:
            raise RecordingError(self.path, f"cannot open file: {exc.strerror}") from None
        try:
            if self._file.read(len(_MAGIC)) != _MAGIC:
                raise RecordingError(self.path, "not an MCAP file (bad magic bytes)")
            if not self._load_summary():
                self._scan_linearly()
        except RecordingError:
            self._file.close()
            raise
        except (McapError, struct.error, EOFError, ValueError, OverflowError, MemoryError) as exc:
            self._file.close()
            raise RecordingError(self.path, f"corrupt MCAP file: {exc}") from None

    # -- opening -----------------------------------------------------------------
    def _load_summary(self) -> bool:
        """Read the summary section; False when the file has none we can use."""
        self._file.seek(0)
        reader = SeekingReader(self._file, record_size_limit=MAX_RECORD_BYTES)
        try:
            summary = reader.get_summary()
        except Exception:  # noqa: BLE001 - any failure here means "no usable summary"
            summary = None
        if summary is None or (not summary.chunk_indexes and summary.statistics and summary.statistics.message_count):
            if summary is None:
                self.warnings.append("no summary section: index rebuilt by a linear scan")
            return False
        self.start_time_ns = summary.statistics.message_start_time if summary.statistics else 0
        self.end_time_ns = summary.statistics.message_end_time if summary.statistics else 0
        self.message_counts = dict(summary.statistics.channel_message_counts) if summary.statistics else {}
        self.channels = {cid: self._channel_info(ch, summary.schemas.get(ch.schema_id)) for cid, ch in summary.channels.items()}
        self._chunks = [
            _ChunkLocation(ci.chunk_start_offset, dict(ci.message_index_offsets))
            for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        ]
        if summary.statistics is None:
            self.message_counts = {cid: len(self.channel_index(cid)) for cid in self.channels}
        return True

    @staticmethod
    def _channel_info(channel: Channel, schema: Schema | None) -> ChannelInfo:
        return ChannelInfo(
            channel_id=channel.id,
            topic=channel.topic,
            schema_name=schema.name if schema else "",
            schema_encoding=schema.encoding if schema else "",
            schema_data=schema.data if schema else b"",
            message_encoding=channel.message_encoding,
            metadata=dict(channel.metadata),
        )

    def _scan_linearly(self) -> None:
        """Build channels and the full message index by walking every record once."""
        schemas: dict[int, Schema] = {}
        raw_channels: dict[int, Channel] = {}
        entries: dict[int, list[tuple[int, int, int]]] = {}
        self._chunks = []
        size = self.path.stat().st_size
        pos = len(_MAGIC)

        def take_records(data: bytes, chunk_number: int, base: int) -> None:
            p = 0
            while p + 9 <= len(data):
                opcode, length = _RECORD_HEADER.unpack_from(data, p)
                body = p + 9
                if body + length > len(data):
                    raise McapError("record runs past the end of its container")
                if opcode == Opcode.SCHEMA:
                    s = Schema.read(ReadDataStream(io.BytesIO(data[body : body + length])))
                    schemas[s.id] = s
                elif opcode == Opcode.CHANNEL:
                    c = Channel.read(ReadDataStream(io.BytesIO(data[body : body + length])))
                    raw_channels[c.id] = c
                elif opcode == Opcode.MESSAGE and length >= _MESSAGE_HEADER.size:
                    channel_id, _, log_time, _ = _MESSAGE_HEADER.unpack_from(data, body)
                    where = p if chunk_number != UNCHUNKED else base + p
                    entries.setdefault(channel_id, []).append((log_time, chunk_number, where))
                p = body + length

        while pos + 9 <= size:
            self._file.seek(pos)
            opcode, length = _RECORD_HEADER.unpack(self._file.read(9))
            if opcode == Opcode.FOOTER or length > MAX_RECORD_BYTES or pos + 9 + length > size:
                if opcode != Opcode.FOOTER:
                    self.warnings.append(f"file ends inside a record at byte {pos}: the rest was skipped")
                break
            if opcode == Opcode.CHUNK:
                try:
                    chunk = Chunk.read(ReadDataStream(self._file))
                    data = _decompress(chunk.compression, chunk.data, chunk.uncompressed_size)
                    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
                        raise McapError("chunk CRC mismatch")
                    number = len(self._chunks)
                    take_records(data, number, 0)
                    self._chunks.append(_ChunkLocation(pos, {}))
                except (McapError, struct.error, EOFError, ValueError, zlib.error, RuntimeError) as exc:
                    self.warnings.append(f"chunk at byte {pos} skipped: {exc}")
                    self._chunks.append(_ChunkLocation(pos, {}))
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
                self._file.seek(pos)
                take_records(self._file.read(9 + length), UNCHUNKED, pos)
            pos += 9 + length
        if not raw_channels:
            raise RecordingError(self.path, "no channels found (file empty or truncated before any data)")
        self.channels = {cid: self._channel_info(ch, schemas.get(ch.schema_id)) for cid, ch in raw_channels.items()}
        for cid in self.channels:
            rows = sorted(entries.get(cid, []))
            arr = np.array(rows, dtype=np.int64).reshape(-1, 3)
            self._channel_indexes[cid] = ChannelIndex(arr[:, 0].copy(), arr[:, 1].copy(), arr[:, 2].copy())
        self.message_counts = {cid: len(ix) for cid, ix in self._channel_indexes.items()}
        times = [ix.log_time_ns for ix in self._channel_indexes.values() if len(ix)]
        self.start_time_ns = int(min(t[0] for t in times)) if times else 0
        self.end_time_ns = int(max(t[-1] for t in times)) if times else 0

    # -- index -------------------------------------------------------------------
    def channel_index(self, channel_id: int) -> ChannelIndex:
        """Log time and position of every message of a channel (read from MessageIndex records)."""
        with self._lock:
            cached = self._channel_indexes.get(channel_id)
            if cached is not None:
                return cached
            times: list[int] = []
            chunks: list[int] = []
            offsets: list[int] = []
            for number, chunk in enumerate(self._chunks):
                at = chunk.message_index_offsets.get(channel_id)
                if at is None:
                    continue
                self._file.seek(at)
                opcode, length = _RECORD_HEADER.unpack(self._file.read(9))
                if opcode != Opcode.MESSAGE_INDEX or length > MAX_RECORD_BYTES:
                    raise RecordingError(self.path, f"corrupt message index at byte {at}")
                record = MessageIndex.read(ReadDataStream(io.BytesIO(self._file.read(length))))
                for log_time, offset in record.records:
                    times.append(log_time)
                    chunks.append(number)
                    offsets.append(offset)
            order = np.argsort(np.asarray(times, dtype=np.int64), kind="stable")
            index = ChannelIndex(
                np.asarray(times, dtype=np.int64)[order],
                np.asarray(chunks, dtype=np.int64)[order],
                np.asarray(offsets, dtype=np.int64)[order],
            )
            self._channel_indexes[channel_id] = index
            return index

    # -- reads -------------------------------------------------------------------
    def _chunk_data(self, number: int) -> bytes:
        data = self._chunk_cache.get(number)
        if data is not None:
            self._chunk_cache.move_to_end(number)
            return data
        start = self._chunks[number].start_offset
        self._file.seek(start)
        opcode, length = _RECORD_HEADER.unpack(self._file.read(9))
        if opcode != Opcode.CHUNK or length > MAX_RECORD_BYTES:
            raise RecordingError(self.path, f"corrupt chunk at byte {start}")
        chunk = Chunk.read(ReadDataStream(self._file))
        data = _decompress(chunk.compression, chunk.data, chunk.uncompressed_size)
        self._chunk_cache[number] = data
        if len(self._chunk_cache) > self._chunk_cache_size:
            self._chunk_cache.popitem(last=False)
        return data

    def read_message(self, channel_id: int, position: int, limit: int | None = None) -> bytes:
        """The serialized payload of the ``position``-th message (log-time order) of a channel,
        cut to its first ``limit`` bytes when given."""
        index = self.channel_index(channel_id)
        chunk_number = int(index.chunk[position])
        offset = int(index.offset[position])
        with self._lock:
            try:
                if chunk_number == UNCHUNKED:
                    self._file.seek(offset)
                    opcode, length = _RECORD_HEADER.unpack(self._file.read(9))
                    data, body = self._file.read(length), 0
                else:
                    data = self._chunk_data(chunk_number)
                    opcode, length = _RECORD_HEADER.unpack_from(data, offset)
                    body = offset + 9
            except (McapError, struct.error, EOFError, ValueError, zlib.error) as exc:
                raise RecordingError(self.path, f"cannot read message {position} of channel {channel_id}: {exc}") from None
            if opcode != Opcode.MESSAGE or body + length > len(data) or length < _MESSAGE_HEADER.size:
                raise RecordingError(self.path, f"corrupt message {position} of channel {channel_id}")
            end = body + length if limit is None else min(body + length, body + _MESSAGE_HEADER.size + limit)
            return bytes(data[body + _MESSAGE_HEADER.size : end])

    def close(self) -> None:
        self._file.close()
