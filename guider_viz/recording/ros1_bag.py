"""Random access to the messages of one ROS 1 bag (format 2.0).

Opening reads the index section at the end of the bag (connections with their
message definitions, chunk infos) and the IndexData records after each chunk:
every message's time and place without decompressing anything. Bags without
a usable index (recording interrupted, file cut short, corrupt index) fall
back to one linear scan of the chunks that builds the same index and reports
what it skipped. Connections of one topic (several publishers) form one
channel. Every length read from the file is checked against the file size
before anything is allocated, and chunks decompress within a bound.

The reader is our own rather than ``rosbags.rosbag1.Reader`` because that one
refuses unindexed bags and trusts the lengths it reads.
"""

from __future__ import annotations

import struct
import threading
from dataclasses import dataclass
from pathlib import Path

from guider_viz.errors import RecordingError
from guider_viz.recording.decompress import (
    RECORD_BATCH,
    BudgetExceeded,
    ChunkCache,
    DecompressError,
    ScanBudget,
    UnreadableChunk,
    check_size,
    decompress,
)
from guider_viz.recording.messages import normalize_type_name
from guider_viz.recording.source import ChannelIndex, ChannelInfo, FileSource

MAGIC = b"#ROSBAG V2.0\n"
_OP_MESSAGE, _OP_BAG_HEADER, _OP_INDEX, _OP_CHUNK, _OP_CHUNK_INFO, _OP_CONNECTION = 2, 3, 4, 5, 6, 7
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_TIME = struct.Struct("<II")
_INDEX_ENTRY = struct.Struct("<III")  # sec, nsec, offset in the uncompressed chunk
_PARSE_ERRORS = (struct.error, ValueError, UnicodeDecodeError, KeyError, OverflowError)


class _Corrupt(ValueError):
    """A record that does not parse; the text says where and why."""


def parse_header(data: bytes | bytearray | memoryview) -> dict[str, bytes]:
    """The ``name=value`` fields of a record header."""
    fields: dict[str, bytes] = {}
    pos = 0
    while pos < len(data):
        if pos + 4 > len(data):
            raise _Corrupt("header field length cut short")
        (size,) = _U32.unpack_from(data, pos)
        pos += 4
        if pos + size > len(data):
            raise _Corrupt("header field runs past its header")
        name, sep, value = bytes(data[pos : pos + size]).partition(b"=")
        if not sep:
            raise _Corrupt("header field without '='")
        fields[name.decode("utf-8", errors="replace")] = value
        pos += size
    return fields


def _op(header: dict[str, bytes]) -> int:
    value = header.get("op", b"")
    if len(value) != 1:
        raise _Corrupt("record header has no op code")
    return value[0]


def _u32(header: dict[str, bytes], name: str) -> int:
    value = header.get(name, b"")
    if len(value) != 4:
        raise _Corrupt(f"record header field {name!r} is missing or malformed")
    return _U32.unpack(value)[0]


def _u64(header: dict[str, bytes], name: str) -> int:
    value = header.get(name, b"")
    if len(value) != 8:
        raise _Corrupt(f"record header field {name!r} is missing or malformed")
    return _U64.unpack(value)[0]


def _time_ns(value: bytes) -> int:
    if len(value) != 8:
        raise _Corrupt("malformed time field")
    sec, nsec = _TIME.unpack(value)
    return sec * 1_000_000_000 + nsec


def _record_in(data: bytes | bytearray | memoryview, pos: int) -> tuple[dict[str, bytes], int, int, int]:
    """Header, data start, data length and end of the record at ``pos`` of an in-memory buffer."""
    if pos + 4 > len(data):
        raise _Corrupt(f"record at {pos} cut short")
    (header_len,) = _U32.unpack_from(data, pos)
    data_len_at = pos + 4 + header_len
    if data_len_at + 4 > len(data):
        raise _Corrupt(f"record header at {pos} runs past its container")
    header = parse_header(data[pos + 4 : data_len_at])
    (data_len,) = _U32.unpack_from(data, data_len_at)
    start = data_len_at + 4
    if start + data_len > len(data):
        raise _Corrupt(f"record data at {pos} runs past its container")
    return header, start, data_len, start + data_len


@dataclass(frozen=True)
class _Chunk:
    data_offset: int
    data_length: int
    compression: str
    size: int


@dataclass(frozen=True)
class _Connection:
    conn: int
    topic: str
    type_name: str
    md5sum: str
    msgdef: bytes
    callerid: str
    latching: str


class Ros1BagIndex(FileSource):
    """The index of one ROS 1 bag: channels (one per topic), message positions, raw reads."""

    format_name = "ROS 1 bag"

    def __init__(self, path: str | Path, chunk_cache_size: int = 4) -> None:
        super().__init__(path)
        self._lock = threading.Lock()
        self._chunk_cache = ChunkCache(chunk_cache_size)
        self._chunks: list[_Chunk] = []
        self._connections: dict[int, _Connection] = {}
        self._channel_of: dict[int, int] = {}
        self._indexes: dict[int, ChannelIndex] = {}
        self._open_and_index()

    # -- low-level reads ---------------------------------------------------------
    def _read_exact(self, pos: int, size: int) -> bytes:
        if size < 0 or pos + size > self.file_size or size > self.record_limit:
            raise _Corrupt(f"record at byte {pos} runs past the end of the file")
        self._file.seek(pos)
        data = self._file.read(size)
        if len(data) != size:
            raise _Corrupt(f"file ends inside the record at byte {pos}")
        return data

    def _record_header(self, pos: int) -> tuple[dict[str, bytes], int, int]:
        """Header, data start and data length of the file record at ``pos`` (the data is not read)."""
        (header_len,) = _U32.unpack(self._read_exact(pos, 4))
        header = parse_header(self._read_exact(pos + 4, header_len))
        (data_len,) = _U32.unpack(self._read_exact(pos + 4 + header_len, 4))
        start = pos + 8 + header_len
        if start + data_len > self.file_size:
            raise _Corrupt(f"record at byte {pos} runs past the end of the file")
        return header, start, data_len

    # -- opening -----------------------------------------------------------------
    def _index(self) -> None:
        magic = self._file.read(len(MAGIC))
        if magic != MAGIC:
            if magic.startswith(b"#ROSBAG V"):
                raise self.error(
                    f"ROS 1 bag version {magic[9:].strip().decode(errors='replace')} is not supported (only 2.0)"
                )
            raise self.error("not a ROS 1 bag (bad magic bytes)")
        try:
            header, start, length = self._record_header(len(MAGIC))
            if _op(header) != _OP_BAG_HEADER:
                raise _Corrupt("the first record is not the bag header")
            index_pos, conn_count, chunk_count = (
                _u64(header, "index_pos"),
                _u32(header, "conn_count"),
                _u32(header, "chunk_count"),
            )
        except (_Corrupt, *_PARSE_ERRORS) as exc:
            raise self.error(f"corrupt ROS 1 bag header: {exc}") from None
        if header.get("encryptor"):
            raise self.error(f"encrypted bags ({header['encryptor'].decode(errors='replace')}) are not supported")
        rows: dict[int, list[tuple[int, int, int]]] = {}
        indexed = False
        if index_pos == 0:
            self.warn("bag is not indexed (recording interrupted?): index rebuilt by a linear scan")
        else:
            try:
                self._read_index(index_pos, conn_count, chunk_count, rows)
                indexed = True
            except (_Corrupt, *_PARSE_ERRORS) as exc:
                self.warn(f"bag index is unusable ({exc}): index rebuilt by a linear scan")
        if not indexed:
            self._chunks, self._connections, rows = [], {}, {}
            self._scan(start + length, rows)
        if not self._connections:
            raise self.error("no connections found (file empty, truncated or corrupt before any data)")
        self._make_channels(rows)

    def _read_index(
        self, index_pos: int, conn_count: int, chunk_count: int, rows: dict[int, list[tuple[int, int, int]]]
    ) -> None:
        """Connections, chunk infos and every chunk's IndexData records."""
        pos = index_pos
        infos: list[tuple[int, int]] = []  # chunk position, number of connections in it
        for _ in range(conn_count):
            header, start, length = self._record_header(pos)
            self._add_connection(header, self._read_exact(start, length))
            pos = start + length
        for _ in range(chunk_count):
            header, start, length = self._record_header(pos)
            if _op(header) != _OP_CHUNK_INFO or _u32(header, "ver") != 1:
                raise _Corrupt(f"expected a chunk info record at byte {pos}")
            infos.append((_u64(header, "chunk_pos"), _u32(header, "count")))
            pos = start + length
        if pos != self.file_size:
            raise _Corrupt("the index section holds more records than the bag header counts")
        for chunk_pos, count in infos:
            header, start, length = self._record_header(chunk_pos)
            if _op(header) != _OP_CHUNK:
                raise _Corrupt(f"chunk info points at byte {chunk_pos}, where there is no chunk")
            number = len(self._chunks)
            self._chunks.append(self._chunk(header, start, length))
            pos = start + length
            for _ in range(count):
                header, start, length = self._record_header(pos)
                if _op(header) != _OP_INDEX or _u32(header, "ver") != 1 or length != 12 * _u32(header, "count"):
                    raise _Corrupt(f"expected an index data record at byte {pos}")
                conn = _u32(header, "conn")
                entries = self._read_exact(start, length)
                rows.setdefault(conn, []).extend(
                    (sec * 1_000_000_000 + nsec, number, offset)
                    for sec, nsec, offset in _INDEX_ENTRY.iter_unpack(entries)
                )
                pos = start + length
        unknown = set(rows) - set(self._connections)
        if unknown:
            raise _Corrupt(f"index data names unknown connections {sorted(unknown)}")

    def _chunk(self, header: dict[str, bytes], start: int, length: int) -> _Chunk:
        return _Chunk(
            start, length, header.get("compression", b"").decode("utf-8", errors="replace"), _u32(header, "size")
        )

    def _add_connection(self, header: dict[str, bytes], data: bytes | bytearray) -> None:
        if _op(header) != _OP_CONNECTION:
            raise _Corrupt("expected a connection record")
        fields = parse_header(data)
        text = {k: v.decode("utf-8", errors="replace") for k, v in fields.items() if k != "message_definition"}
        if "type" not in text:
            raise _Corrupt("connection record has no type")
        conn = _u32(header, "conn")
        topic = header.get("topic", fields.get("topic", b"")).decode("utf-8", errors="replace")
        self._connections.setdefault(
            conn,
            _Connection(
                conn,
                topic,
                normalize_type_name(text["type"]),
                text.get("md5sum", ""),
                fields.get("message_definition", b""),
                text.get("callerid", ""),
                text.get("latching", ""),
            ),
        )

    def _scan(self, pos: int, rows: dict[int, list[tuple[int, int, int]]]) -> None:
        """Walk the records from ``pos``: chunks (decompressed one at a time, within a budget) and connections."""
        budget = ScanBudget(self.file_size)
        while pos < self.file_size:
            try:
                header, start, length = self._record_header(pos)
                op = _op(header)
            except (_Corrupt, *_PARSE_ERRORS) as exc:
                self.warn(f"{exc} (file cut short or corrupt): the rest was skipped")
                return
            try:
                if op == _OP_CHUNK:
                    number = len(self._chunks)
                    chunk = self._chunk(header, start, length)
                    self._chunks.append(chunk)
                    check_size(chunk.compression, chunk.data_length, chunk.size)
                    budget.take(chunk.size)
                    found: dict[int, list[tuple[int, int, int]]] = {}
                    self._scan_chunk(number, self._decompress(chunk), found, budget)
                    for conn, found_rows in found.items():
                        rows.setdefault(conn, []).extend(found_rows)
                elif op == _OP_CONNECTION:
                    self._add_connection(header, self._read_exact(start, length))
            except BudgetExceeded as exc:
                self.warn(f"chunk at byte {pos}: {exc}: the rest was skipped")
                return
            except (_Corrupt, DecompressError, *_PARSE_ERRORS) as exc:
                self.warn(f"{'chunk' if op == _OP_CHUNK else 'record'} at byte {pos} skipped: {exc}")
            pos = start + length

    def _scan_chunk(
        self, number: int, data: bytes | bytearray, rows: dict[int, list[tuple[int, int, int]]], budget: ScanBudget
    ) -> None:
        """Add the connections and messages of a chunk's ``data``, its records paid for from ``budget``."""
        pos = count = 0
        while pos < len(data):
            if count % RECORD_BATCH == 0:
                budget.take_records(RECORD_BATCH)
            count += 1
            header, start, length, end = _record_in(data, pos)
            op = _op(header)
            if op == _OP_CONNECTION:
                self._add_connection(header, data[start : start + length])
            elif op == _OP_MESSAGE:
                rows.setdefault(_u32(header, "conn"), []).append((_time_ns(header.get("time", b"")), number, pos))
            pos = end

    def _make_channels(self, rows: dict[int, list[tuple[int, int, int]]]) -> None:
        """One channel per (topic, type); a channel's messages come from all its connections."""
        first: dict[tuple[str, str], int] = {}
        merged: dict[int, list[tuple[int, int, int]]] = {}
        for conn in sorted(self._connections.values(), key=lambda c: c.conn):
            channel_id = first.setdefault((conn.topic, conn.type_name), conn.conn)
            self._channel_of[conn.conn] = channel_id
            merged.setdefault(channel_id, []).extend(rows.get(conn.conn, []))
            if channel_id == conn.conn:
                self.channels[channel_id] = ChannelInfo(
                    channel_id,
                    conn.topic,
                    conn.type_name,
                    "ros1msg",
                    conn.msgdef,
                    "ros1",
                    {"md5sum": conn.md5sum, "callerid": conn.callerid, "latching": conn.latching},
                )
        for channel_id, channel_rows in merged.items():
            channel_rows.sort(key=lambda r: (r[1], r[2]))  # file order
            self._indexes[channel_id] = self._make_index(channel_id, channel_rows)
        self._span_from_indexes()

    # -- reads -------------------------------------------------------------------
    def _decompress(self, chunk: _Chunk) -> bytearray:
        return decompress(chunk.compression, self._read_exact(chunk.data_offset, chunk.data_length), chunk.size)

    def _chunk_data(self, number: int) -> bytes | bytearray:
        chunk = self._chunks[number]
        try:
            return self._chunk_cache.get(
                number,
                lambda: self._decompress(chunk),
                (_Corrupt, DecompressError),
                lambda why: self.warn(f"chunk with data at byte {chunk.data_offset} skipped: {why}"),
            )
        except UnreadableChunk as exc:
            raise self.error(f"chunk with data at byte {chunk.data_offset} is unreadable: {exc}") from None

    def channel_index(self, channel_id: int) -> ChannelIndex:
        return self._indexes[channel_id]

    def read_message(self, channel_id: int, position: int, limit: int | None = None) -> bytes:
        index = self._indexes[channel_id]
        number, offset = int(index.chunk[position]), int(index.offset[position])
        where = f"message {position} of {self.channels[channel_id].topic}"
        with self._lock:
            data = self._chunk_data(number)
            try:
                header, start, length, _ = _record_in(data, offset)
                if _op(header) != _OP_MESSAGE or self._channel_of.get(_u32(header, "conn")) != channel_id:
                    raise _Corrupt("no message of this topic there")
            except (_Corrupt, *_PARSE_ERRORS) as exc:
                raise RecordingError(self.path, f"{where} is corrupt: {exc}") from None
            end = start + length if limit is None else min(start + length, start + limit)
            return bytes(data[start:end])
