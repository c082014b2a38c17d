"""Random access to the messages of one MCAP file through its index.

Opening reads only the summary section (schemas, channels, chunk indexes),
after checking its CRC, and, per channel on demand, the MessageIndex records
that follow each chunk: that gives every message's log time and position
without decompressing anything. A message's bytes are read by decompressing
its chunk once (bounded LRU cache, CRC checked). Files without a usable
summary (unindexed, cut short, corrupt) fall back to one linear scan that
builds the same index and reports what it had to skip; its chunks decompress
within a budget proportional to the file's size. Every length read from the
file is checked against the file size before anything is allocated.
"""

from __future__ import annotations

import io
import struct
import threading
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Schema

from guider_viz.errors import RecordingError
from guider_viz.recording.decompress import (
    BudgetExceeded,
    ChunkCache,
    DecompressError,
    ScanBudget,
    UnreadableChunk,
    check_size,
    decompress,
)
from guider_viz.recording.source import MAX_RECORD_BYTES, ChannelIndex, ChannelInfo, FileSource

__all__ = ["MAX_RECORD_BYTES", "UNCHUNKED", "McapIndex"]

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")
_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_FIXED = struct.Struct("<QQQI")  # start time, end time, uncompressed size, uncompressed crc
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, summary crc
_MESSAGE_INDEX_ENTRY = struct.Struct("<QQ")
#: Unchunked messages have this chunk number in a :class:`ChannelIndex`.
UNCHUNKED = -1
_PARSE_ERRORS = (struct.error, EOFError, ValueError, OverflowError, MemoryError, UnicodeDecodeError, KeyError)


class _Corrupt(ValueError):
    """A record that does not parse; the text says where and why."""


@dataclass(frozen=True)
class _ChunkLocation:
    start_offset: int
    message_index_offsets: dict[int, int]


@dataclass(frozen=True)
class _ChunkBody:
    compression: str
    uncompressed_size: int
    uncompressed_crc: int
    records: memoryview


def _parse_chunk(body: bytes) -> _ChunkBody:
    """The fields of a Chunk record body, each length checked against the body."""
    view = memoryview(body)
    if len(view) < _CHUNK_FIXED.size + 4:
        raise _Corrupt("chunk record is too short")
    _, _, size, crc = _CHUNK_FIXED.unpack_from(view, 0)
    pos = _CHUNK_FIXED.size
    (name_len,) = struct.unpack_from("<I", view, pos)
    pos += 4
    if pos + name_len + 8 > len(view):
        raise _Corrupt("chunk compression name runs past the record")
    compression = bytes(view[pos : pos + name_len]).decode("utf-8", errors="replace")
    pos += name_len
    (records_len,) = struct.unpack_from("<Q", view, pos)
    pos += 8
    if pos + records_len > len(view):
        raise _Corrupt("chunk data runs past the record")
    return _ChunkBody(compression, size, crc, view[pos : pos + records_len])


def _records(data: bytes | bytearray) -> Iterator[tuple[int, int, int]]:
    """(opcode, record start, body length) of the records packed in ``data``."""
    p = 0
    while p + 9 <= len(data):
        opcode, length = _RECORD_HEADER.unpack_from(data, p)
        if opcode == 0:
            raise _Corrupt(f"record at {p} of its chunk has the invalid opcode 0")
        if p + 9 + length > len(data):
            raise _Corrupt(f"record at {p} runs past the end of its chunk")
        yield opcode, p, length
        p += 9 + length


class McapIndex(FileSource):
    """The index of one MCAP file: channels, per-channel message positions, raw reads."""

    format_name = "MCAP"

    def __init__(self, path: str | Path, chunk_cache_size: int = 8) -> None:
        super().__init__(path)
        self._lock = threading.RLock()
        self._chunk_cache = ChunkCache(chunk_cache_size)
        self._scan_budget = ScanBudget(self.file_size)  # for every chunk whose records are parsed one by one
        self._channel_indexes: dict[int, ChannelIndex] = {}
        self._chunks: list[_ChunkLocation] = []
        self._chunk_sizes: dict[int, int] = {}
        self._open_and_index()

    def _index(self) -> None:
        if self._file.read(len(MAGIC)) != MAGIC:
            raise self.error("not an MCAP file (bad magic bytes)")
        if not self._load_summary():
            self._scan_linearly()

    # -- opening -----------------------------------------------------------------
    def _summary_is_intact(self) -> bool:
        """Whether the footer points at a summary whose CRC (when written) matches."""
        size = self.file_size
        if size < len(MAGIC) * 2 + _FOOTER.size:
            self.warn("no footer (file cut short): index rebuilt by a linear scan")
            return False
        self._file.seek(size - len(MAGIC) - _FOOTER.size)
        tail = self._file.read(_FOOTER.size + len(MAGIC))
        opcode, length, summary_start, _, summary_crc = _FOOTER.unpack_from(tail)
        if tail[_FOOTER.size :] != MAGIC or opcode != Opcode.FOOTER or length != _FOOTER.size - 9:
            self.warn("no footer (file cut short or corrupt): index rebuilt by a linear scan")
            return False
        if summary_start == 0:
            self.warn("no summary section: index rebuilt by a linear scan")
            return False
        crc_end = size - len(MAGIC) - 4
        if not len(MAGIC) <= summary_start < crc_end:
            self.warn("footer points outside the file: index rebuilt by a linear scan")
            return False
        if summary_crc:
            self._file.seek(summary_start)
            crc, remaining = 0, crc_end - summary_start
            while remaining:
                block = self._file.read(min(remaining, 1 << 20))
                crc = zlib.crc32(block, crc)
                remaining -= len(block)
            if crc != summary_crc:
                self.warn("summary section fails its CRC: index rebuilt by a linear scan")
                return False
        return True

    def _load_summary(self) -> bool:
        """Read the summary section; False when the file has none we can use."""
        if not self._summary_is_intact():
            return False
        self._file.seek(0)
        try:
            summary = SeekingReader(self._file, record_size_limit=self.record_limit).get_summary()
        except Exception:  # noqa: BLE001 - any failure here means "no usable summary"
            summary = None
        if summary is None:
            self.warn("summary section unreadable: index rebuilt by a linear scan")
            return False
        stats = summary.statistics
        if not summary.chunk_indexes and (stats is None or stats.message_count):
            return False  # unchunked or unindexed: only a scan finds the messages
        for ci in summary.chunk_indexes:
            offsets = [ci.chunk_start_offset, *ci.message_index_offsets.values()]
            if ci.compression not in ("", "zstd", "lz4") or not all(len(MAGIC) <= o < self.file_size for o in offsets):
                self.warn(
                    f"chunk index for byte {ci.chunk_start_offset} is implausible: index rebuilt by a linear scan"
                )
                return False
        self.channels = {
            cid: self._channel_info(ch, summary.schemas.get(ch.schema_id)) for cid, ch in summary.channels.items()
        }
        ordered = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        self._chunks = [_ChunkLocation(ci.chunk_start_offset, dict(ci.message_index_offsets)) for ci in ordered]
        self._chunk_sizes = {n: ci.uncompressed_size for n, ci in enumerate(ordered)}
        if stats is not None and stats.message_start_time <= stats.message_end_time:
            self.start_time_ns, self.end_time_ns = stats.message_start_time, stats.message_end_time
        else:
            self._span_from_indexes()
        return True

    @staticmethod
    def _channel_info(channel: Channel, schema: Schema | None) -> ChannelInfo:
        return ChannelInfo(
            channel_id=channel.id,
            topic=channel.topic,
            schema_name=schema.name if schema else "",
            schema_encoding=schema.encoding if schema else "",
            schema_data=bytes(schema.data) if schema else b"",
            message_encoding=channel.message_encoding,
            metadata=dict(channel.metadata),
        )

    def _read_record(self, pos: int) -> tuple[int, bytes]:
        """Opcode and body of the record at file offset ``pos``, its length checked first."""
        self._file.seek(pos)
        head = self._file.read(9)
        if len(head) < 9:
            raise _Corrupt(f"file ends inside the record at byte {pos}")
        opcode, length = _RECORD_HEADER.unpack(head)
        if length > self.record_limit or pos + 9 + length > self.file_size:
            raise _Corrupt(f"record at byte {pos} runs past the end of the file")
        return opcode, self._file.read(length)

    def _scan_linearly(self) -> None:
        """Build channels and the full message index by walking every record once."""
        schemas: dict[int, Schema] = {}
        raw_channels: dict[int, Channel] = {}
        rows: dict[int, list[tuple[int, int, int]]] = {}
        self._chunks = []

        def take(data: bytes | bytearray, chunk_number: int, base: int) -> None:
            """Add the records of ``data`` (paid for from the scan budget), once all of them parsed."""
            found: dict[int, list[tuple[int, int, int]]] = {}
            for opcode, p, length in self._scan_budget.counted(_records(data)):
                body = data[p + 9 : p + 9 + length]
                if opcode == Opcode.SCHEMA:
                    s = Schema.read(ReadDataStream(io.BytesIO(body)))
                    schemas[s.id] = s
                elif opcode == Opcode.CHANNEL:
                    c = Channel.read(ReadDataStream(io.BytesIO(body)))
                    raw_channels[c.id] = c
                elif opcode == Opcode.MESSAGE and length >= _MESSAGE_HEADER.size:
                    channel_id, _, log_time, _ = _MESSAGE_HEADER.unpack_from(body)
                    found.setdefault(channel_id, []).append(
                        (log_time, chunk_number, p if chunk_number != UNCHUNKED else base + p)
                    )
            for channel_id, found_rows in found.items():
                rows.setdefault(channel_id, []).extend(found_rows)

        pos = len(MAGIC)
        while pos + 9 <= self.file_size:
            try:
                opcode, body = self._read_record(pos)
            except _Corrupt as exc:
                self.warn(f"{exc} (file cut short or corrupt): the rest was skipped")
                break
            if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                break  # the summary section repeats what the data section holds, unchecked
            try:
                if opcode == Opcode.CHUNK:
                    number = len(self._chunks)
                    self._chunks.append(_ChunkLocation(pos, {}))
                    take(self._decompress_chunk(body, self._scan_budget), number, 0)
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
                    take(_RECORD_HEADER.pack(opcode, len(body)) + body, UNCHUNKED, pos)
            except BudgetExceeded as exc:
                self.warn(f"chunk at byte {pos}: {exc}: the rest was skipped")
                break
            except (_Corrupt, DecompressError, *_PARSE_ERRORS) as exc:
                self.warn(f"{'chunk' if opcode == Opcode.CHUNK else 'record'} at byte {pos} skipped: {exc}")
            pos += 9 + len(body)
        if not raw_channels:
            raise self.error("no channels found (file empty, truncated or corrupt before any data)")
        self.channels = {cid: self._channel_info(ch, schemas.get(ch.schema_id)) for cid, ch in raw_channels.items()}
        for cid in self.channels:
            self._channel_indexes[cid] = self._make_index(cid, rows.get(cid, []))
        self._span_from_indexes()

    # -- chunks ------------------------------------------------------------------
    def _decompress_chunk(self, body: bytes, budget: ScanBudget | None = None) -> bytearray:
        chunk = _parse_chunk(body)
        if budget is not None:
            check_size(chunk.compression, len(chunk.records), chunk.uncompressed_size)
            budget.take(chunk.uncompressed_size)
        data = decompress(chunk.compression, chunk.records, chunk.uncompressed_size)
        if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
            raise _Corrupt("chunk CRC mismatch")
        return data

    def _load_chunk(self, start: int) -> bytearray:
        opcode, body = self._read_record(start)
        if opcode != Opcode.CHUNK:
            raise _Corrupt("no chunk record there")
        return self._decompress_chunk(body)

    def _chunk_data(self, number: int) -> bytes | bytearray:
        """The decompressed records of chunk ``number`` (cached); RecordingError once it proved unreadable."""
        start = self._chunks[number].start_offset
        try:
            return self._chunk_cache.get(
                number,
                lambda: self._load_chunk(start),
                (_Corrupt, DecompressError, *_PARSE_ERRORS),
                lambda why: self.warn(f"chunk at byte {start} skipped: {why}"),
            )
        except UnreadableChunk as exc:
            raise self.error(f"chunk at byte {start} is unreadable: {exc}") from None

    # -- index -------------------------------------------------------------------
    def _message_index(self, number: int, channel_id: int, at: int) -> list[tuple[int, int, int]]:
        """Rows of one chunk's MessageIndex record for a channel; the chunk itself is scanned when the record is
        corrupt."""
        limit = self._chunk_sizes.get(number, 0)
        try:
            opcode, body = self._read_record(at)
            if opcode != Opcode.MESSAGE_INDEX or len(body) < 6:
                raise _Corrupt("not a message index record")
            record_channel, length = struct.unpack_from("<HI", body)
            if record_channel != channel_id or 6 + length > len(body) or length % _MESSAGE_INDEX_ENTRY.size:
                raise _Corrupt("message index record does not fit")
            rows = [(t, number, o) for t, o in _MESSAGE_INDEX_ENTRY.iter_unpack(body[6 : 6 + length])]
            if any(o + 9 > limit for _, _, o in rows):
                raise _Corrupt("message index points outside its chunk")
            return rows
        except (_Corrupt, *_PARSE_ERRORS) as exc:
            self.warn(f"message index at byte {at} is corrupt ({exc}): its chunk was scanned instead")
        try:
            self._scan_budget.take(self._chunk_sizes.get(number, 0))
            data = self._chunk_data(number)
            return [
                (_MESSAGE_HEADER.unpack_from(data, p + 9)[2], number, p)
                for opcode, p, length in self._scan_budget.counted(_records(data))
                if opcode == Opcode.MESSAGE
                and length >= _MESSAGE_HEADER.size
                and _MESSAGE_HEADER.unpack_from(data, p + 9)[0] == channel_id
            ]
        except (_Corrupt, DecompressError, *_PARSE_ERRORS) as exc:
            self.warn(f"chunk at byte {self._chunks[number].start_offset} skipped: {exc}")
        except RecordingError:
            pass  # an unreadable chunk: already reported
        return []

    def channel_index(self, channel_id: int) -> ChannelIndex:
        """Log time and position of every message of a channel (read from MessageIndex records)."""
        with self._lock:
            cached = self._channel_indexes.get(channel_id)
            if cached is not None:
                return cached
            rows: list[tuple[int, int, int]] = []
            for number, chunk in enumerate(self._chunks):
                at = chunk.message_index_offsets.get(channel_id)
                if at is not None:
                    rows.extend(self._message_index(number, channel_id, at))
            index = self._channel_indexes[channel_id] = self._make_index(channel_id, rows)
            return index

    # -- reads -------------------------------------------------------------------
    def read_message(self, channel_id: int, position: int, limit: int | None = None) -> bytes:
        index = self.channel_index(channel_id)
        chunk_number = int(index.chunk[position])
        offset = int(index.offset[position])
        where = f"message {position} of {self.channels[channel_id].topic}"
        with self._lock:
            try:
                data: bytes | bytearray
                if chunk_number == UNCHUNKED:
                    opcode, body = self._read_record(offset)
                    data, start, length = body, 0, len(body)
                else:
                    data = self._chunk_data(chunk_number)
                    opcode, length = _RECORD_HEADER.unpack_from(data, offset)
                    start = offset + 9
            except (_Corrupt, *_PARSE_ERRORS) as exc:
                raise self.error(f"cannot read {where}: {exc}") from None
            if opcode != Opcode.MESSAGE or start + length > len(data) or length < _MESSAGE_HEADER.size:
                raise self.error(f"{where} is corrupt")
            if _MESSAGE_HEADER.unpack_from(data, start)[0] != channel_id:
                raise self.error(f"{where} is corrupt (it belongs to another channel)")
            end = start + length if limit is None else min(start + length, start + _MESSAGE_HEADER.size + limit)
            return bytes(data[start + _MESSAGE_HEADER.size : end])
