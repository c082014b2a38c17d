"""ROS 2 messages an export writes: built-in types plus ``foxglove_msgs/msg/Event``, built with defaults.

ROS 2 has no standard event message; Foxglove's ``Event`` schema in its ROS 2
form (``foxglove_msgs``) is registered here so events travel as CDR with a
``ros2msg`` schema, like every other topic of the file. :func:`make` fills the
fields a caller leaves out with zeros, empty strings and empty sequences.
"""

from __future__ import annotations

import struct
from functools import lru_cache
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from guider_viz.annotations.events import LabelEvent
from guider_viz.recording import messages

EVENT = "foxglove_msgs/msg/Event"
MARKER = "visualization_msgs/msg/Marker"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
FLOAT64 = "std_msgs/msg/Float64"
_FOXGLOVE_MSGS = {
    "foxglove_msgs/msg/KeyValuePair": (
        "# An entry representing a key and its associated value\n\nstring key\n\nstring value\n"
    ),
    EVENT: (
        "# A discrete event that occurred over a time range\n\n"
        "# Event start time (inclusive)\nbuiltin_interfaces/Time start_time\n\n"
        "# Event end time (inclusive)\nbuiltin_interfaces/Time end_time\n\n"
        "# Additional key-value metadata. Keys must be unique.\nfoxglove_msgs/KeyValuePair[] metadata\n"
    ),
}
_ZERO = {"bool": False, "string": ""}
_CDR_LE = b"\x00\x01\x00\x00"
_FLOAT64 = struct.Struct("<d")


@lru_cache(maxsize=1)
def store() -> Typestore:
    """The ROS 2 Humble types with foxglove_msgs' Event and KeyValuePair."""
    types = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in _FOXGLOVE_MSGS.items():
        types.register(get_types_from_msg(text, name))
    return types


def _dtype(base: str) -> np.dtype:
    return np.dtype("uint8" if base in ("byte", "char") else base)


def _default(node: tuple[Nodetype, Any]) -> Any:
    kind, detail = node
    if kind == Nodetype.BASE:
        return _ZERO.get(detail[0], 0)
    if kind == Nodetype.NAME:
        return _empty(detail)
    sub, length = detail
    numeric = sub[0] == Nodetype.BASE and sub[1][0] not in _ZERO
    if kind == Nodetype.ARRAY:
        return np.zeros(length, dtype=_dtype(sub[1][0])) if numeric else [_default(sub) for _ in range(length)]
    return np.zeros(0, dtype=_dtype(sub[1][0])) if numeric else []


@lru_cache(maxsize=None)
def _empty(type_name: str) -> Any:
    """A message with every field zero or empty, shared by every message that leaves that field out (never mutate
    it)."""
    return make(type_name)


def make(type_name: str, **fields: Any) -> Any:
    """A message of ``type_name`` with ``fields`` set and every other field zero or empty."""
    types = store()
    _, definition = types.fielddefs[type_name]
    values = {name: fields.pop(name) if name in fields else _default(node) for name, node in definition}
    if fields:
        raise TypeError(f"{type_name} has no fields {', '.join(fields)}")
    return types.types[type_name](**values)


def serialize(message: Any, type_name: str) -> bytes:
    return bytes(store().serialize_cdr(message, type_name))


def float64_cdr(value: float) -> bytes:
    """A std_msgs/Float64 as little-endian CDR, without building the message (belief series have many samples)."""
    return _CDR_LE + _FLOAT64.pack(value)


@lru_cache(maxsize=None)
def schema_text(type_name: str) -> str:
    """The ``ros2msg`` schema of a type, dependencies appended as rosbag2 writes them."""
    return store().generate_msgdef(type_name, ros_version=2)[0]


def event_message(event: LabelEvent) -> Any:
    """A foxglove_msgs/msg/Event: the event's span, its name as the first metadata entry, then its metadata."""
    pairs = {"name": event.name, **event.metadata}
    return make(
        EVENT,
        start_time=messages.ns_to_stamp(event.start_ns),
        end_time=messages.ns_to_stamp(event.end_ns),
        metadata=[make("foxglove_msgs/msg/KeyValuePair", key=k, value=v) for k, v in pairs.items()],
    )
