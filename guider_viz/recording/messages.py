"""ROS message types: schemas, CDR and ROS 1 decoding, header stamps.

Built on the rosbags type store (ROS 2 Humble definitions), shared by every
recording for the built-in types. A recording that brings types of its own
(``ros2msg``/``ros1msg`` schemas, ROS 1 connection headers, ``ros2idl``), or
built-in names with another wire layout, gets a :class:`TypeRegistry` with a
private store, so two recordings may define the same type differently. ROS 1 messages decode through rosbags' byte-level
ROS 1 -> CDR conversion (which drops the ROS 1 ``Header.seq``), so every decoded
message has the ROS 2 layout and field names (``CameraInfo.k``, not ``K``).
"""

from __future__ import annotations

import struct
import threading
from functools import lru_cache
from pathlib import Path
from typing import Any

from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from guider_viz.errors import RecordingError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
JOY = "sensor_msgs/msg/Joy"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF1_MESSAGE = "tf/msg/tfMessage"  # ROS 1's tf, same fields as TFMessage
STRING = "std_msgs/msg/String"
FLOAT32 = "std_msgs/msg/Float32"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
FRANKA_STATE = "franka_msgs/msg/FrankaState"

#: Message types whose first field is a std_msgs/Header.
HEADER_TYPES = frozenset({IMAGE, COMPRESSED_IMAGE, CAMERA_INFO, JOINT_STATE, JOY, POSE_STAMPED, FRANKA_STATE})
#: Message encodings we decode, with the schema encodings that define their types.
ENCODINGS = {"cdr": ("ros2msg", "ros2idl"), "ros1": ("ros1msg",)}

_STAMP = struct.Struct("<iI")
_CDR_LE = b"\x00\x01\x00\x00"
_builtin = get_typestore(Stores.ROS2_HUMBLE)


def normalize_type_name(name: str) -> str:
    """``sensor_msgs/Image`` or ``sensor_msgs/msg/Image`` -> ``sensor_msgs/msg/Image``."""
    parts = name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name.strip()


def types():
    """The built-in rosbags message classes by full type name."""
    return _builtin.types


@lru_cache(maxsize=None)
def schema_text(type_name: str) -> str:
    """The ``ros2msg`` schema text of a built-in type, dependencies appended as rosbag2 does."""
    return _builtin.generate_msgdef(type_name, ros_version=2)[0]


def serialize(message: Any, type_name: str) -> bytes:
    """Encode a built-in rosbags message object as CDR bytes."""
    return bytes(_builtin.serialize_cdr(message, type_name))


def _parse_schema(type_name: str, encoding: str, text: str) -> dict[str, Any]:
    """Type definitions from a schema: ``.msg`` text with ``MSG:`` blocks (ROS 1 and 2) or IDL."""
    if encoding == "ros2idl":
        return dict(get_types_from_idl(text))
    found: dict[str, Any] = {}
    blocks = text.split("=" * 80)
    found.update(get_types_from_msg(blocks[0], type_name))
    for block in blocks[1:]:
        block = block.strip()
        if block.startswith("MSG:"):
            header, _, body = block.partition("\n")
            found.update(get_types_from_msg(body, normalize_type_name(header[4:].strip())))
    return found


def _lowercase_fields(text: str) -> str:
    """A ``.msg`` text with its field names (not its constants) in lower case."""
    lines = []
    for line in text.split("\n"):
        kind, _, rest = line.partition(" ")
        if rest and not line.startswith(("MSG:", "=")) and "=" not in rest:
            line = f"{kind} {rest.lower()}"
        lines.append(line)
    return "\n".join(lines)


def _references(definition: Any) -> list[str]:
    """The message types a type definition's fields use."""
    out = []
    for _, desc in definition[1]:
        inner = desc[1][0] if desc[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE) else desc
        if inner[0] == Nodetype.NAME:
            out.append(inner[1])
    return out


def _closure(names: tuple[str, ...]) -> frozenset[str]:
    """The built-in types ``names`` and every built-in type they use."""
    seen: set[str] = set()
    pending = list(names)
    while pending:
        name = pending.pop()
        if name not in seen and name in _builtin.fielddefs:
            seen.add(name)
            pending.extend(_references(_builtin.fielddefs[name]))
    return frozenset(seen)


#: Always decoded with the built-in definition: the header and time types (rosbags converts ROS 1's
#: ``Header.seq`` away) and the types the replay reads field by field (their field names must be ours).
_ALWAYS_BUILTIN = _closure(
    (
        "std_msgs/msg/Header",
        "builtin_interfaces/msg/Time",
        "builtin_interfaces/msg/Duration",
        IMAGE,
        COMPRESSED_IMAGE,
        CAMERA_INFO,
        JOINT_STATE,
        JOY,
        TF_MESSAGE,
        STRING,
        FLOAT32,
        POSE_STAMPED,
    )
)


def _is_builtin_wire(name: str, found: dict[str, Any]) -> bool:
    """Whether the recording's ``name`` has the wire layout of the built-in type of that name, all the way
    down (or is one of :data:`_ALWAYS_BUILTIN`)."""
    builtin = _builtin.fielddefs.get(name)
    if builtin is None:
        return False
    if name in _ALWAYS_BUILTIN or name not in found:
        return True
    mine = found[name]
    return [d for _, d in mine[1]] == [d for _, d in builtin[1]] and all(
        _is_builtin_wire(r, found) for r in _references(mine)
    )


class TypeRegistry:
    """The message types of one recording: the built-ins, plus the types its own schemas define that are not
    built in, or (ROS 1) whose wire layout differs from the built-in one; those decode with the recording's
    definition."""

    def __init__(self, source: str | Path) -> None:
        self.source = str(source)
        self._own: Typestore | None = None
        self._own_names: set[str] = set()
        self._lock = threading.Lock()

    def _store(self, type_name: str) -> Typestore:
        return self._own if self._own is not None and type_name in self._own_names else _builtin

    def known(self, type_name: str) -> bool:
        return type_name in _builtin.types or type_name in self._own_names

    def ensure(self, type_name: str, message_encoding: str, schema_encoding: str, schema_data: bytes) -> None:
        """Make ``type_name`` decodable; RecordingError says why it is not."""
        if message_encoding not in ENCODINGS:
            raise RecordingError(
                self.source,
                f"message encoding {message_encoding!r} of {type_name} is not supported (only {', '.join(ENCODINGS)})",
            )
        if type_name in self._own_names or (message_encoding == "cdr" and type_name in _builtin.types):
            return
        if schema_encoding not in ENCODINGS[message_encoding] or not schema_data:
            if type_name in _builtin.types:
                return
            raise RecordingError(
                self.source,
                f"message type {type_name} is not built in and its schema is {schema_encoding or 'missing'}",
            )
        try:
            found = _parse_schema(type_name, schema_encoding, schema_data.decode("utf-8", errors="replace"))
        except Exception as exc:  # noqa: BLE001 - rosbags raises several parser errors
            if type_name in _builtin.types:
                return  # an unreadable schema of a built-in type: the built-in it is
            raise RecordingError(self.source, f"cannot parse the schema of {type_name}: {exc}") from None
        if type_name not in found and type_name not in _builtin.types:
            raise RecordingError(self.source, f"the schema of {type_name} does not define it")

        def is_own(
            name: str,
        ) -> bool:  # a ROS 2 type of a built-in name is the built-in; a ROS 1 one only if wired alike
            return name not in _builtin.fielddefs if message_encoding == "cdr" else not _is_builtin_wire(name, found)

        own = {name: d for name, d in found.items() if is_own(name)}
        if not own:
            return
        pending = list(own)
        while pending:  # the built-in types the recording's own ones use go along into its store
            for ref in _references(own[pending.pop()]):
                if ref not in own and ref in _builtin.fielddefs:
                    own[ref] = _builtin.fielddefs[ref]
                    pending.append(ref)
        with self._lock:
            if self._own is None:
                self._own = get_typestore(Stores.EMPTY)
            new = {k: v for k, v in own.items() if k not in self._own.fielddefs}
            try:
                self._own.register(new)
                for name in new:  # generate the codecs now: a bad definition fails here, not mid-replay
                    self._own.get_msgdef(name)
            except Exception as exc:  # noqa: BLE001 - rosbags raises several type-system errors
                raise RecordingError(self.source, f"cannot use the schema of {type_name}: {exc}") from None
            self._own_names.update(name for name in own if is_own(name))

    def to_cdr(self, data: bytes, type_name: str, message_encoding: str) -> tuple[bytes, int]:
        """The message as CDR bytes, and how many bytes followed its last field (ROS 1 only; ignored)."""
        if message_encoding == "cdr":
            return data, 0
        store = self._store(type_name)
        try:
            msgdef = store.get_msgdef(type_name)
            end, size = msgdef.getsize_ros1_to_cdr(data, 0, None, 0, store)
            if end > len(data):
                raise ValueError(f"message needs {end} bytes, has {len(data)}")
            out = memoryview(bytearray(4 + size))
            out[:4] = _CDR_LE
            msgdef.ros1_to_cdr(data[:end], 0, out[4:], 0, store)
        except Exception as exc:  # noqa: BLE001 - malformed bytes raise many kinds of errors
            raise RecordingError(self.source, f"cannot decode a {type_name} message: {exc}") from None
        return bytes(out), len(data) - end

    def decode(self, cdr: bytes, type_name: str) -> Any:
        """A rosbags message object from CDR bytes; errors name the source file."""
        try:
            return self._store(type_name).deserialize_cdr(cdr, type_name)
        except Exception as exc:  # noqa: BLE001 - malformed bytes raise many kinds of errors
            raise RecordingError(self.source, f"cannot decode a {type_name} message: {exc}") from None

    def serialize(self, message: Any, type_name: str) -> bytes:
        """Encode a message object of this recording's types as little-endian CDR."""
        return bytes(self._store(type_name).serialize_cdr(message, type_name, little_endian=True))

    def schema_text(self, type_name: str) -> str:
        """The ``ros2msg`` schema text of a type of this recording, dependencies appended, field names
        in lower case as ROS 2 requires (franka_ros's ``O_T_EE`` becomes ``o_t_ee``; the wire format is the same)."""
        return _lowercase_fields(self._store(type_name).generate_msgdef(type_name, ros_version=2)[0])


def header_stamp_ns(data: bytes) -> int | None:
    """The header stamp of a message whose first field is a std_msgs/Header, without decoding the rest.

    The stamp sits at bytes 4..12 in CDR (after the encapsulation) and in ROS 1 (after ``seq``).
    """
    if len(data) < 12:
        return None
    sec, nanosec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(t_ns: int) -> Any:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    Time = _builtin.types["builtin_interfaces/msg/Time"]
    return Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def make_header(t_ns: int, frame_id: str) -> Any:
    """A std_msgs/Header stamped ``t_ns``."""
    Header = _builtin.types["std_msgs/msg/Header"]
    return Header(stamp=ns_to_stamp(t_ns), frame_id=frame_id)
