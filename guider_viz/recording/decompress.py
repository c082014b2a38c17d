"""Bounded decompression of recording chunks (zstd, lz4 frames, bz2, none), and the cache of decompressed chunks.

A chunk says how large it is once decompressed. That size is checked before
anything is decompressed: it may not exceed :data:`MAX_CHUNK_BYTES`, and a
chunk above :data:`FREE_CHUNK_BYTES` may not claim more than :data:`MAX_RATIO`
times its compressed size. Output is produced in steps into one buffer of the
declared size, so a corrupt size or a corrupt stream can neither allocate
unbounded memory nor return a silently short chunk. A linear scan of a whole
file also draws every chunk from a :class:`ScanBudget`, so many small bombs
cannot add up to gigabytes (or hours of record parsing) either.
"""

from __future__ import annotations

import bz2
from collections import OrderedDict
from collections.abc import Callable, Iterator
from typing import TypeVar

#: No chunk may decompress to more than this, whatever its header says.
MAX_CHUNK_BYTES = 256 << 20
#: Chunks up to this size are accepted at any compression ratio (a chunk of blank frames compresses extremely well) ...
FREE_CHUNK_BYTES = 4 << 20
#: ... larger ones only up to this ratio (zstd/lz4/bz2 of real sensor data stay far below it).
MAX_RATIO = 256
#: A scan of a file's records decompresses at most this many bytes per byte of the file (at least
#: :data:`FREE_SCAN_BYTES`): parsing records one by one is what makes a small bomb slow, not inflating it.
MAX_SCAN_RATIO = 8
FREE_SCAN_BYTES = 8 << 20
#: What each record found by a scan costs beyond its bytes: every record is parsed, indexed and, on import,
#: converted one by one, so a chunk of millions of tiny identical records is charged for them.
RECORD_COST = 256
RECORD_BATCH = 1024
#: Decompressed chunks a file keeps in memory, in bytes (and at most its chunk count).
CHUNK_CACHE_BYTES = 256 << 20
_STEP = 8 << 20
T = TypeVar("T")
CODECS = ("", "none", "zstd", "lz4", "bz2")


class DecompressError(ValueError):
    """A chunk that cannot be decompressed; the text says why."""


def size_bound(compressed_size: int) -> int:
    """The largest decompressed size accepted for ``compressed_size`` bytes of compressed data."""
    return min(MAX_CHUNK_BYTES, max(FREE_CHUNK_BYTES, compressed_size * MAX_RATIO))


def check_size(codec: str, compressed_size: int, size: int) -> None:
    """DecompressError unless ``codec`` is known and ``size`` plausible for ``compressed_size`` compressed bytes."""
    if codec not in CODECS:
        raise DecompressError(f"unknown compression {codec!r} (supported: zstd, lz4, bz2, none)")
    if size < 0 or size > size_bound(compressed_size):
        raise DecompressError(
            f"declared uncompressed size {size} is implausible for {compressed_size} compressed bytes "
            f"(at most {size_bound(compressed_size)})"
        )


def decompress(codec: str, data: bytes | memoryview, size: int) -> bytearray:
    """The ``size`` bytes that ``data`` decompresses to with ``codec``."""
    check_size(codec, len(data), size)
    if codec in ("", "none"):
        if len(data) != size:
            raise DecompressError(f"uncompressed data holds {len(data)} bytes, its header says {size}")
        return bytearray(data)
    out = bytearray(size)
    view = memoryview(out)
    filled = 0
    try:
        for piece in _pieces(codec, data, size + 1):
            if filled + len(piece) > size:
                raise DecompressError(f"{codec} data holds more than {size} bytes, its header says {size}")
            view[filled : filled + len(piece)] = piece
            filled += len(piece)
    except DecompressError:
        raise
    except Exception as exc:  # noqa: BLE001 - each codec raises its own error types on corrupt input
        raise DecompressError(f"corrupt {codec} data: {exc}") from None
    finally:
        view.release()
    if filled != size:
        raise DecompressError(f"{codec} data holds {filled} bytes, its header says {size}")
    return out


def _pieces(codec: str, data: bytes | memoryview, limit: int) -> Iterator[bytes]:
    """Decompressed output in steps of at most 8 MiB, stopping after ``limit`` bytes."""
    if codec == "zstd":
        import zstandard

        reader = zstandard.ZstdDecompressor().stream_reader(bytes(data), read_across_frames=True)
        total = 0
        while total < limit:
            piece = reader.read(min(_STEP, limit - total))
            if not piece:
                return
            total += len(piece)
            yield piece
        return
    if codec == "lz4":
        import lz4.frame

        stream = lz4.frame.LZ4FrameDecompressor()
    else:
        stream = bz2.BZ2Decompressor()
    piece = stream.decompress(bytes(data), max_length=min(_STEP, limit))
    total = len(piece)
    yield piece
    while not stream.eof and total < limit:
        if stream.needs_input:
            raise DecompressError(f"{codec} data ends before its stream does")
        piece = stream.decompress(b"", max_length=min(_STEP, limit - total))
        if not piece:
            return
        total += len(piece)
        yield piece


class BudgetExceeded(DecompressError):
    """A linear scan's chunks would decompress to more than its file can plausibly hold."""


class ScanBudget:
    """How much one scan of a ``file_size``-byte file may still decompress and parse: bytes, plus
    :data:`RECORD_COST` per record found."""

    def __init__(self, file_size: int) -> None:
        self.limit = max(FREE_SCAN_BYTES, file_size * MAX_SCAN_RATIO)
        self.used = 0

    def take(self, size: int) -> None:
        """Count a chunk of ``size`` decompressed bytes; BudgetExceeded (before it is decompressed) past the limit."""
        self._charge(size)

    def take_records(self, count: int) -> None:
        """Count ``count`` records about to be parsed; BudgetExceeded past the limit (the scan stops there)."""
        self._charge(count * RECORD_COST)

    def counted(self, records: Iterator[T]) -> Iterator[T]:
        """``records``, paid for in batches of :data:`RECORD_BATCH` before they are parsed."""
        for count, record in enumerate(records):
            if count % RECORD_BATCH == 0:
                self.take_records(RECORD_BATCH)
            yield record

    def _charge(self, cost: int) -> None:
        if self.used + cost > self.limit:
            raise BudgetExceeded(
                f"its chunks would decompress and parse to more than {self.limit} bytes "
                f"({MAX_SCAN_RATIO} times the file's size, {RECORD_COST} bytes a record)"
            )
        self.used += cost


class UnreadableChunk(Exception):
    """A chunk that failed to load once; the text is the first failure's."""


class ChunkCache:
    """The decompressed chunks of one file, least recently used first out (bounded in count and bytes),
    and the chunks that proved unreadable (never tried again)."""

    def __init__(self, max_chunks: int, max_bytes: int = CHUNK_CACHE_BYTES) -> None:
        self.max_chunks = max_chunks
        self.max_bytes = max_bytes
        self._data: OrderedDict[int, bytes | bytearray] = OrderedDict()
        self._bytes = 0
        self._bad: dict[int, str] = {}

    def get(
        self,
        number: int,
        load: Callable[[], bytes | bytearray],
        failures: tuple[type[BaseException], ...],
        on_failure: Callable[[str], None],
    ) -> bytes | bytearray:
        """Chunk ``number``: from the cache, else ``load()``. A load raising one of ``failures`` is reported
        once through ``on_failure``; then and on every later call, UnreadableChunk."""
        data = self._data.get(number)
        if data is not None:
            self._data.move_to_end(number)
            return data
        if number in self._bad:
            raise UnreadableChunk(self._bad[number])
        try:
            data = load()
        except failures as exc:
            self._bad[number] = str(exc)
            on_failure(str(exc))
            raise UnreadableChunk(str(exc)) from None
        self._data[number] = data
        self._bytes += len(data)
        while len(self._data) > 1 and (len(self._data) > self.max_chunks or self._bytes > self.max_bytes):
            self._bytes -= len(self._data.popitem(last=False)[1])
        return data
