"""ROS 2 message types: schemas, CDR (de)serialisation, header stamps.

Built on the rosbags type store (ROS 2 Humble definitions). Types that a
recording brings along in its own schemas are registered on first use, so any
message with a ``ros2msg`` schema decodes.
"""

from __future__ import annotations

import struct
import threading
from functools import lru_cache
from typing import Any

from rosbags.typesys import Stores, get_typestore, get_types_from_msg

from guider_viz.errors import RecordingError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
JOY = "sensor_msgs/msg/Joy"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"

#: Message types whose first field is a std_msgs/Header.
HEADER_TYPES = frozenset({IMAGE, COMPRESSED_IMAGE, CAMERA_INFO, JOINT_STATE, JOY})

_STAMP = struct.Struct("<iI")
_lock = threading.Lock()
_typestore = get_typestore(Stores.ROS2_HUMBLE)


def normalize_type_name(name: str) -> str:
    """``sensor_msgs/Image`` or ``sensor_msgs/msg/Image`` -> ``sensor_msgs/msg/Image``."""
    parts = name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name.strip()


def types():
    """The rosbags message classes by full type name."""
    return _typestore.types


@lru_cache(maxsize=None)
def schema_text(type_name: str) -> str:
    """The ``ros2msg`` schema text of a built-in type, dependencies appended as rosbag2 does."""
    return _typestore.generate_msgdef(type_name, ros_version=2)[0]


def ensure_type(type_name: str, schema_encoding: str, schema_data: bytes, source: str) -> None:
    """Register a type from a recording's own ``ros2msg`` schema when it is not built in."""
    if type_name in _typestore.types:
        return
    if schema_encoding != "ros2msg" or not schema_data:
        raise RecordingError(source, f"message type {type_name} is not built in and its schema is {schema_encoding or 'missing'}")
    text = schema_data.decode("utf-8", errors="replace")
    found: dict[str, Any] = {}
    blocks = text.split("=" * 80)
    try:
        found.update(get_types_from_msg(blocks[0], type_name))
        for block in blocks[1:]:
            block = block.strip()
            if not block.startswith("MSG:"):
                continue
            header, _, body = block.partition("\n")
            found.update(get_types_from_msg(body, normalize_type_name(header[4:].strip())))
    except Exception as exc:  # noqa: BLE001 - rosbags raises several parser errors
        raise RecordingError(source, f"cannot parse the schema of {type_name}: {exc}") from None
    with _lock:
        _typestore.register({k: v for k, v in found.items() if k not in _typestore.types})


def deserialize(data: bytes, type_name: str, source: str) -> Any:
    """Decode CDR bytes into a rosbags message object; errors name the source file."""
    try:
        return _typestore.deserialize_cdr(data, type_name)
    except Exception as exc:  # noqa: BLE001 - malformed bytes raise many kinds of errors
        raise RecordingError(source, f"cannot decode a {type_name} message: {exc}") from None


def serialize(message: Any, type_name: str) -> bytes:
    """Encode a rosbags message object as CDR bytes."""
    return bytes(_typestore.serialize_cdr(message, type_name))


def header_stamp_ns(data: bytes) -> int | None:
    """The header stamp of a CDR message whose first field is a std_msgs/Header, without decoding the rest."""
    if len(data) < 12:
        return None
    sec, nanosec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(t_ns: int) -> Any:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    Time = _typestore.types["builtin_interfaces/msg/Time"]
    return Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def make_header(t_ns: int, frame_id: str) -> Any:
    """A std_msgs/Header stamped ``t_ns``."""
    Header = _typestore.types["std_msgs/msg/Header"]
    return Header(stamp=ns_to_stamp(t_ns), frame_id=frame_id)
