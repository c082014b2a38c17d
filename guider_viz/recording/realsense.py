"""The layout of bags written by the Intel RealSense SDK (librealsense's recorder).

Streams live under ``/device_<d>/sensor_<s>/<Stream>_<i>/``: ``image/data``
(sensor_msgs/Image, each with 4 stray bytes after its data),
``image/metadata``, ``info`` (stream info), ``info/camera_info`` and
``tf/<ref>`` (extrinsics to the reference stream); sensor options such as the
depth unit in metres under ``/device_<d>/sensor_<s>/option/<Name>/value``. The
depth stream is the sensor's own, never aligned to colour.
"""

from __future__ import annotations

import re

_IMAGE = re.compile(r"^(/device_\d+/sensor_\d+)/(Color|Depth)_\d+/image/data$")


def is_realsense_layout(topics: list[str] | dict[str, str]) -> bool:
    """Whether the topics include the image streams of a RealSense SDK bag (``/device_*/sensor_*/...``)."""
    return any(_IMAGE.match(t) for t in topics)


def image_topics(topics: list[str] | dict[str, str], stream: str) -> list[str]:
    """The image topics of ``Color`` or ``Depth`` streams, sorted."""
    return sorted(t for t in topics if (m := _IMAGE.match(t)) and m.group(2) == stream)


def camera_info_topic(image_topic: str) -> str:
    """The camera info topic of a stream, given its image topic."""
    return image_topic.removesuffix("/image/data") + "/info/camera_info"


def depth_units_topics(depth_topic: str) -> tuple[str, str]:
    """Where a depth stream's sensor records its depth unit (newer SDKs write ``Depth_Units``)."""
    match = _IMAGE.match(depth_topic)
    sensor = match.group(1) if match else depth_topic
    return f"{sensor}/option/Depth Units/value", f"{sensor}/option/Depth_Units/value"
