"""Crafted recordings that try to exhaust memory or time: image and chunk decompression bombs.

Each writer makes a small file (a few KB to about a MB) that claims or inflates to hundreds of
megabytes or gigabytes. The image bombs are whole recordings (every role, with a Joy trigger) so
that ``perceive`` and ``evaluate`` reach the frame; the chunk bombs are MCAP files without a
summary (read by a linear scan) and unindexed ROS 1 bags.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import cv2
import lz4.frame
import numpy as np
import zstandard

from guider_viz.geometry import make_transform
from guider_viz.recording import RecordingWriter
from guider_viz.recording import messages
from guider_viz.types import CameraIntrinsics, StampedTransform

T0 = 1_700_000_000_000_000_000
CAMERA = CameraIntrinsics(64, 48, 50.0, 50.0, 31.5, 23.5)
COLOR_TOPIC = "/camera/camera/color/image_raw/compressed"
CLAIMED = 32767  # width and height an image bomb's header claims


def jpeg_claiming(width: int, height: int) -> bytes:
    """A real 16x16 JPEG whose frame header says ``width`` x ``height``."""
    ok, buf = cv2.imencode(".jpg", np.full((16, 16, 3), 128, np.uint8))
    assert ok
    data = bytearray(buf.tobytes())
    pos = 2
    while data[pos + 1] not in (0xC0, 0xC1, 0xC2):
        pos += 2 + struct.unpack_from(">H", data, pos + 2)[0]
    struct.pack_into(">HH", data, pos + 5, height, width)
    return bytes(data)


def png_claiming(width: int, height: int) -> bytes:
    """A real 16x16 PNG whose IHDR says ``width`` x ``height`` (CRC fixed, so it looks intact)."""
    ok, buf = cv2.imencode(".png", np.full((16, 16, 3), 128, np.uint8))
    assert ok
    data = bytearray(buf.tobytes())
    struct.pack_into(">II", data, 16, width, height)
    struct.pack_into(">I", data, 29, zlib.crc32(bytes(data[12:29])))
    return bytes(data)


def write_image_bomb(path: Path, image: bytes, camera_info: bool = True, n: int = 6) -> None:
    """A recording with every role whose colour frames are CompressedImage ``image``, a trigger at frame 2."""
    CompressedImage = messages.types()[messages.COMPRESSED_IMAGE]
    with RecordingWriter(path) as w:
        for i in range(n):
            t = T0 + i * 100_000_000
            header = messages.make_header(t, "camera_color_optical_frame")
            w.write(
                COLOR_TOPIC,
                messages.COMPRESSED_IMAGE,
                CompressedImage(
                    header=header, format="rgb8; jpeg compressed bgr8", data=np.frombuffer(image, np.uint8)
                ),
                t,
            )
            w.write_depth(
                "/camera/camera/aligned_depth_to_color/image_raw",
                t,
                "camera_color_optical_frame",
                np.full((CAMERA.height, CAMERA.width), 0.5, np.float32),
            )
            if camera_info:
                w.write_camera_info("/camera/camera/color/camera_info", t, "camera_color_optical_frame", CAMERA)
            w.write_joint_state(
                "/joint_states", t, [f"panda_joint{j}" for j in range(1, 8)], [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]
            )
            w.write_joy("/joy", t, [0.0, 0.0], [1 if i == 2 else 0, 0])
        w.write_transforms(
            "/tf_static",
            T0,
            [StampedTransform(T0, "panda_hand", "camera_color_optical_frame", make_transform(np.eye(3), [0, 0, 0.1]))],
        )


# -- MCAP chunk bombs ------------------------------------------------------------
def _string(text: str) -> bytes:
    return struct.pack("<I", len(text)) + text.encode()


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


_SCHEMA = _record(
    0x03, struct.pack("<H", 1) + _string("std_msgs/msg/String") + _string("ros2msg") + struct.pack("<I", 0)
)
_CHANNEL = _record(0x04, struct.pack("<HH", 1, 1) + _string("/chatter") + _string("cdr") + struct.pack("<I", 0))
_MESSAGE = _record(0x05, struct.pack("<HIQQ", 1, 0, T0, T0) + b"\x00\x01\x00\x00\x01\x00\x00\x00\x00\x00\x00\x00")


def _zstd_of_messages(size: int) -> bytes:
    """zstd of ``size`` bytes of the schema, the channel and then one tiny message repeated, compressed in steps."""
    compressor = zstandard.ZstdCompressor(level=3).compressobj()
    head = _SCHEMA + _CHANNEL
    out = [compressor.compress(head)]
    block = _MESSAGE * ((8 << 20) // len(_MESSAGE))
    left = (size - len(head)) // len(_MESSAGE) * len(_MESSAGE)  # whole records: a valid chunk, just a huge one
    while left > 0:
        out.append(compressor.compress(block[:left]))
        left -= min(left, len(block))
    out.append(compressor.flush())
    return b"".join(out)


def _chunk(compressed: bytes, declared_size: int) -> bytes:
    return _record(
        0x06,
        struct.pack("<QQQI", T0, T0, declared_size, 0)
        + _string("zstd")
        + struct.pack("<Q", len(compressed))
        + compressed,
    )


def _mcap(records: bytes) -> bytes:
    magic = b"\x89MCAP0\r\n"
    header = _record(0x01, _string("ros2") + _string("bomb"))
    footer = _record(0x02, struct.pack("<QQI", 0, 0, 0))  # no summary: readers fall back to a linear scan
    return magic + header + records + _record(0x0F, struct.pack("<I", 0)) + footer + magic


def _inflated_size(size: int) -> int:
    head = len(_SCHEMA) + len(_CHANNEL)
    return head + (size - head) // len(_MESSAGE) * len(_MESSAGE)


def write_mcap_chunk_bomb(path: Path, inflated: int = 256 << 20, declared: int | None = None) -> None:
    """One zstd chunk of about ``inflated`` bytes of messages (a few KB compressed), declaring ``declared``
    (default: the truth)."""
    declared = _inflated_size(inflated) if declared is None else declared
    path.write_bytes(_mcap(_chunk(_zstd_of_messages(inflated), declared)))


def write_mcap_many_chunks(path: Path, chunks: int = 400, each: int = 4 << 20) -> None:
    """``chunks`` zstd chunks of about ``each`` bytes each (within the per-chunk bound), gigabytes in all."""
    path.write_bytes(_mcap(_chunk(_zstd_of_messages(each), _inflated_size(each)) * chunks))


# -- ROS 1 bag chunk bombs -------------------------------------------------------
def _fields(**values: bytes) -> bytes:
    out = b""
    for name, value in values.items():
        field = name.encode() + b"=" + value
        out += struct.pack("<I", len(field)) + field
    return out


def _bag_record(header: bytes, data: bytes) -> bytes:
    return struct.pack("<I", len(header)) + header + struct.pack("<I", len(data)) + data


def _bag_records(size: int) -> bytes:
    connection = _bag_record(
        _fields(op=b"\x07", conn=struct.pack("<I", 0), topic=b"/chatter"),
        _fields(
            topic=b"/chatter",
            type=b"std_msgs/String",
            md5sum=b"992ce8a1687cec8c8bd883ec73ca41d1",
            message_definition=b"string data\n",
        ),
    )
    message = _bag_record(
        _fields(op=b"\x02", conn=struct.pack("<I", 0), time=struct.pack("<II", T0 // 10**9, 0)),
        struct.pack("<I", 1) + b"x",
    )
    return (connection + message * ((size - len(connection)) // len(message) + 1))[:size]


def write_bag_chunk_bomb(path: Path, inflated: int = 64 << 20, chunks: int = 1) -> None:
    """An unindexed ROS 1 bag of ``chunks`` lz4 chunks of ``inflated`` bytes each (connection + tiny messages)."""
    data = _bag_records(inflated)
    compressed = lz4.frame.compress(data)
    chunk = _bag_record(_fields(op=b"\x05", compression=b"lz4", size=struct.pack("<I", len(data))), compressed)
    header = _fields(
        op=b"\x03", index_pos=struct.pack("<Q", 0), conn_count=struct.pack("<I", 0), chunk_count=struct.pack("<I", 0)
    )
    bag_header = _bag_record(header, b" " * (4096 - len(header) - 8))
    path.write_bytes(b"#ROSBAG V2.0\n" + bag_header + chunk * chunks)


#: name -> writer of every bomb (the fuzz test, the web fuzz test and bench_fuzz use these).
BOMBS: dict[str, Callable[[Path], None]] = {
    "jpeg_header_bomb.mcap": lambda p: write_image_bomb(p, jpeg_claiming(CLAIMED, CLAIMED)),
    "jpeg_bomb_no_camera_info.mcap": lambda p: write_image_bomb(p, jpeg_claiming(CLAIMED, CLAIMED), camera_info=False),
    "png_header_bomb.mcap": lambda p: write_image_bomb(p, png_claiming(30000, 30000)),
    "zstd_chunk_256MiB.mcap": lambda p: write_mcap_chunk_bomb(p),
    "zstd_chunk_lying_size.mcap": lambda p: write_mcap_chunk_bomb(p, declared=1 << 20),
    "zstd_400_chunks_of_4MiB.mcap": lambda p: write_mcap_many_chunks(p),
    "lz4_chunk_64MiB.bag": lambda p: write_bag_chunk_bomb(p),
    "lz4_200_chunks_of_4MiB.bag": lambda p: write_bag_chunk_bomb(p, 4 << 20, chunks=200),
}
