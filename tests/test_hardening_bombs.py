"""Decompression bombs: image headers checked before decoding, chunks bounded before they are inflated."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import zstandard

from guider_viz.config import RecordingConfig
from guider_viz.errors import RecordingError
from guider_viz.recording import images, messages, open_recording
from guider_viz.recording.decompress import (
    FREE_CHUNK_BYTES,
    MAX_CHUNK_BYTES,
    BudgetExceeded,
    ChunkCache,
    DecompressError,
    ScanBudget,
    UnreadableChunk,
    decompress,
)

from bombs import CLAIMED, jpeg_claiming, png_claiming, write_image_bomb


def test_image_headers_give_the_size_before_decoding():
    rgb = np.zeros((48, 64, 3), np.uint8)
    for ext, fmt in ((".jpg", "jpeg"), (".png", "png")):
        ok, buf = cv2.imencode(ext, rgb)
        assert images.compressed_size(buf.tobytes()) == (fmt, 64, 48)
    ok, progressive = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert images.compressed_size(progressive.tobytes()) == ("jpeg", 64, 48)
    assert images.compressed_size(jpeg_claiming(CLAIMED, 7)) == ("jpeg", CLAIMED, 7)
    assert images.compressed_size(png_claiming(30000, 20000)) == ("png", 30000, 20000)
    ok, webp = cv2.imencode(".webp", rgb)
    for bad, why in (
        (webp.tobytes(), "neither JPEG nor PNG"),
        (b"\xff\xd8\xff\xda\x00\x02", "no frame header"),
        (b"\x89PNG\r\n\x1a\n", "no IHDR"),
    ):
        with pytest.raises(images.ImageDecodeError, match=why):
            images.compressed_size(bad)


def test_a_bomb_header_is_refused_before_decoding():
    def message(data: bytes):
        CompressedImage = messages.types()[messages.COMPRESSED_IMAGE]
        return CompressedImage(
            header=messages.make_header(0, "cam"),
            format="rgb8; jpeg compressed bgr8",
            data=np.frombuffer(data, np.uint8),
        )

    with pytest.raises(images.ImageDecodeError, match="32767x32767 pixels, more than the limit"):
        images.decode_compressed_color(message(jpeg_claiming(CLAIMED, CLAIMED)))
    with pytest.raises(images.ImageDecodeError, match="larger than the camera info's 64x48"):
        images.decode_compressed_color(message(jpeg_claiming(640, 480)), images.ImageLimits(width=64, height=48))
    with pytest.raises(images.ImageDecodeError, match="more than the limit of 100"):
        images.decode_compressed_color(message(png_claiming(16, 16)), images.ImageLimits(max_pixels=100))
    ok, real = cv2.imencode(".png", np.full((16, 16, 3), 7, np.uint8))
    assert images.decode_compressed_color(message(real.tobytes()), images.ImageLimits(256, 16, 16)).shape == (16, 16, 3)
    raw = images.encode_color(0, "cam", np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(images.ImageDecodeError, match="more than the limit"):
        images.decode_color(raw, images.ImageLimits(max_pixels=64 * 47))


def test_a_recording_of_bombs_reads_as_clean_errors(tmp_path):
    path = tmp_path / "bomb.mcap"
    write_image_bomb(path, jpeg_claiming(CLAIMED, CLAIMED))
    with open_recording(path) as rec:
        assert rec.color.limits == images.ImageLimits(width=64, height=48)
        with pytest.raises(
            RecordingError,
            match=r"bomb\.mcap.*frame 0: JPEG header claims 32767x32767 pixels, "
            r"larger than the camera info's 64x48",
        ):
            rec.color.frame(0)
    write_image_bomb(path, jpeg_claiming(CLAIMED, CLAIMED), camera_info=False)
    with open_recording(path, RecordingConfig(max_image_pixels=1000)) as rec:
        assert rec.color.limits == images.ImageLimits(max_pixels=1000)
        with pytest.raises(RecordingError, match="more than the limit of 1000"):
            rec.color.frame(0)


def test_chunks_are_bounded_before_they_are_inflated():
    bomb = zstandard.ZstdCompressor().compress(bytes(64 << 20))  # 64 MiB of zeros in a few KB
    with pytest.raises(DecompressError, match="implausible"):
        decompress("zstd", bomb, 64 << 20)  # the ratio is refused before anything is decompressed
    with pytest.raises(DecompressError, match="holds more than 1000 bytes"):
        decompress("zstd", bomb, 1000)  # a lying size: decompression stops one byte past it
    small = zstandard.ZstdCompressor().compress(bytes(FREE_CHUNK_BYTES))
    assert decompress("zstd", small, FREE_CHUNK_BYTES) == bytes(FREE_CHUNK_BYTES)  # blank frames compress that well
    with pytest.raises(DecompressError, match="implausible"):
        decompress("none", bytes(16), MAX_CHUNK_BYTES + 1)
    with pytest.raises(DecompressError, match="holds 16 bytes, its header says 17"):
        decompress("none", bytes(16), 17)


def test_a_scan_budget_grows_with_the_file():
    budget = ScanBudget(1 << 30)
    budget.take(4 << 30)
    with pytest.raises(BudgetExceeded, match="8 times the file.s size, 256 bytes a record"):
        budget.take(5 << 30)
    small = ScanBudget(100)
    small.take(8 << 20)  # small files get a floor
    with pytest.raises(BudgetExceeded):
        small.take(1)
    records = ScanBudget(100)
    records.take_records((8 << 20) // 256)  # tiny records cost their parsing, whatever they compress to
    with pytest.raises(BudgetExceeded):
        records.take_records(1)


def test_the_chunk_cache_is_bounded_in_bytes_and_remembers_bad_chunks():
    cache = ChunkCache(max_chunks=8, max_bytes=250)
    loads, failures = [], []

    def load(n):
        def go():
            loads.append(n)
            if n == 99:
                raise DecompressError("corrupt zstd data")
            return bytes(100)

        return go

    for n in (0, 1, 2, 0):
        cache.get(n, load(n), (DecompressError,), failures.append)
    assert loads == [0, 1, 2, 0]  # three chunks of 100 bytes do not fit in 250: chunk 0 was evicted
    for _ in range(2):
        with pytest.raises(UnreadableChunk, match="corrupt zstd data"):
            cache.get(99, load(99), (DecompressError,), failures.append)
    assert loads.count(99) == 1 and failures == ["corrupt zstd data"]  # reported once, never tried again
