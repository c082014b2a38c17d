"""Bounded decompression of recording chunks (zstd, lz4 frames, bz2, none).

A chunk says how large it is once decompressed. That size is checked against a
bound before anything is decompressed, and output is produced in steps, so a
corrupt size or a corrupt stream can neither allocate unbounded memory nor
return a silently short chunk.
"""

from __future__ import annotations

import bz2
from collections.abc import Iterator

#: No chunk may decompress to more than this, whatever its header says.
MAX_DECOMPRESSED_BYTES = 1 << 31
#: Chunks up to this size are accepted at any compression ratio ...
FREE_DECOMPRESSED_BYTES = 256 << 20
#: ... larger ones only up to this ratio (zstd/lz4/bz2 of real sensor data stay far below it).
MAX_RATIO = 1024
_STEP = 8 << 20
CODECS = ("", "none", "zstd", "lz4", "bz2")


class DecompressError(ValueError):
    """A chunk that cannot be decompressed; the text says why."""


def size_bound(compressed_size: int) -> int:
    """The largest decompressed size accepted for ``compressed_size`` bytes of compressed data."""
    return min(MAX_DECOMPRESSED_BYTES, max(FREE_DECOMPRESSED_BYTES, compressed_size * MAX_RATIO))


def decompress(codec: str, data: bytes | memoryview, size: int) -> bytes:
    """The ``size`` bytes that ``data`` decompresses to with ``codec``."""
    if codec not in CODECS:
        raise DecompressError(f"unknown compression {codec!r} (supported: zstd, lz4, bz2, none)")
    if size < 0 or size > size_bound(len(data)):
        raise DecompressError(f"declared uncompressed size {size} is implausible for {len(data)} compressed bytes")
    if codec in ("", "none"):
        out = bytes(data)
    else:
        try:
            out = b"".join(_pieces(codec, data, size + 1))
        except DecompressError:
            raise
        except Exception as exc:  # noqa: BLE001 - each codec raises its own error types on corrupt input
            raise DecompressError(f"corrupt {codec} data: {exc}") from None
    if len(out) != size:
        raise DecompressError(f"{codec or 'uncompressed'} data holds {len(out)} bytes, its header says {size}")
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
