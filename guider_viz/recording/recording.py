"""One ROS 2 recording opened for replay: topics, roles, time-indexed streams.

``open_recording`` accepts a rosbag2 folder (metadata.yaml + .mcap) or a bare
.mcap file. Opening reads the MCAP summary only; each stream builds its time
index the first time it is used.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from ruamel.yaml import YAML, YAMLError

from guider_viz.config import RecordingConfig
from guider_viz.errors import RecordingError
from guider_viz.recording import messages
from guider_viz.recording.mcap_index import ChannelInfo, McapIndex
from guider_viz.recording.profile import TopicProfile, detect_profile
from guider_viz.recording.streams import (
    ImageStream,
    JointStateSeries,
    JoySeries,
    MessageStream,
    camera_intrinsics,
    nearest_index,
    read_stamps,
    transforms_of,
)
from guider_viz.recording.tf import TfBuffer
from guider_viz.types import CameraIntrinsics, ColorImage, DepthImage, RGBDFrame

_FINGERPRINT_SPAN = 1 << 20


@dataclass(frozen=True)
class TopicInfo:
    """What ``info`` prints for one topic."""

    topic: str
    type_name: str
    count: int
    first_ns: int
    last_ns: int

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


def resolve_mcap_path(path: str | Path) -> Path:
    """The .mcap file behind a bare file or a rosbag2 folder; RecordingError explains what is wrong."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(path, "no such file or folder")
    if path.is_file():
        if path.name == "metadata.yaml":
            return resolve_mcap_path(path.parent)
        if path.suffix == ".db3":
            raise RecordingError(path, "rosbag2 sqlite3 storage is not supported yet; convert it with `ros2 bag convert` to MCAP")
        return path
    metadata = path / "metadata.yaml"
    if metadata.exists():
        try:
            info = YAML(typ="safe").load(metadata.read_text())["rosbag2_bagfile_information"]
        except (YAMLError, KeyError, TypeError) as exc:
            raise RecordingError(metadata, f"not a rosbag2 metadata file: {exc}") from None
        storage = info.get("storage_identifier", "")
        if storage == "sqlite3":
            raise RecordingError(path, "rosbag2 sqlite3 storage is not supported yet; convert it with `ros2 bag convert` to MCAP")
        if storage != "mcap":
            raise RecordingError(path, f"unknown rosbag2 storage {storage!r} (expected mcap)")
        files = list(info.get("relative_file_paths") or [])
        if info.get("compression_format"):
            raise RecordingError(path, f"rosbag2 file compression {info['compression_format']!r} is not supported (MCAP chunk compression is)")
        if len(files) != 1:
            raise RecordingError(path, f"split bags ({len(files)} files) are not supported yet")
        mcap = path / files[0]
        if not mcap.exists():
            raise RecordingError(path, f"metadata.yaml lists {files[0]}, which is missing")
        return mcap
    found = sorted(path.glob("*.mcap"))
    if len(found) == 1:
        return found[0]
    raise RecordingError(path, "folder holds no metadata.yaml and not exactly one .mcap file")


def content_fingerprint(path: Path) -> str:
    """A hash of a file's size and its first and last MiB: stable when the file moves, cheap for 1 GB files."""
    size = path.stat().st_size
    digest = hashlib.sha256(str(size).encode())
    with open(path, "rb") as f:
        digest.update(f.read(_FINGERPRINT_SPAN))
        if size > _FINGERPRINT_SPAN:
            f.seek(max(size - _FINGERPRINT_SPAN, _FINGERPRINT_SPAN))
            digest.update(f.read())
    return digest.hexdigest()[:32]


class Recording:
    """A recording's topics, chosen roles and streams. Create with :func:`open_recording`."""

    def __init__(self, path: str | Path, config: RecordingConfig | None = None) -> None:
        self.path = Path(path)
        self.config = config or RecordingConfig()
        self.mcap_path = resolve_mcap_path(self.path)
        self.index = McapIndex(self.mcap_path)
        self._by_topic: dict[str, ChannelInfo] = {}
        for ch in self.index.channels.values():
            self._by_topic.setdefault(ch.topic, ch)
        self.profile: TopicProfile = detect_profile(
            {t: messages.normalize_type_name(ch.schema_name) for t, ch in self._by_topic.items()}, self.config
        )

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.index.close()

    @property
    def warnings(self) -> list[str]:
        return self.index.warnings

    @property
    def start_ns(self) -> int:
        return int(self.index.start_time_ns)

    @property
    def end_ns(self) -> int:
        return int(self.index.end_time_ns)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    @cached_property
    def fingerprint(self) -> str:
        return content_fingerprint(self.mcap_path)

    def topics(self) -> list[TopicInfo]:
        """Every topic with its type, message count and time span (from the index, no decoding)."""
        out = []
        for topic, ch in sorted(self._by_topic.items()):
            times = self.index.channel_index(ch.channel_id).log_time_ns
            out.append(
                TopicInfo(
                    topic,
                    messages.normalize_type_name(ch.schema_name),
                    len(times),
                    int(times[0]) if len(times) else 0,
                    int(times[-1]) if len(times) else 0,
                )
            )
        return out

    # -- streams ---------------------------------------------------------------------
    def _channel(self, role: str) -> ChannelInfo | None:
        topic = self.profile.topic(role)
        return self._by_topic[topic] if topic else None

    def _require(self, role: str) -> ChannelInfo:
        channel = self._channel(role)
        if channel is None:
            reason = next(a.reason for a in self.profile.assignments if a.role == role)
            raise RecordingError(self.path, f"no {role.replace('_', ' ')} topic ({reason})")
        return channel

    @cached_property
    def _stamps(self) -> dict[int, np.ndarray]:
        channels = [c for c in (self._channel(r) for r in ("color", "depth", "camera_info", "joint_states", "joy")) if c]
        return read_stamps(self.index, channels, self.config.time_source == "header")

    def _image_stream(self, role: str) -> ImageStream:
        channel = self._require(role)
        return ImageStream(self.index, channel, self._stamps[channel.channel_id], role, self.config.frame_cache_size)

    @cached_property
    def color(self) -> ImageStream:
        return self._image_stream("color")

    @cached_property
    def depth(self) -> ImageStream:
        return self._image_stream("depth")

    @cached_property
    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics from the first camera info message."""
        channel = self._require("camera_info")
        stream = MessageStream(self.index, channel, self._stamps[channel.channel_id])
        if len(stream) == 0:
            raise RecordingError(self.path, f"camera info topic {channel.topic} has no messages")
        return camera_intrinsics(stream.message(0))

    @cached_property
    def joint_states(self) -> JointStateSeries:
        channel = self._require("joint_states")
        stream = MessageStream(self.index, channel, self._stamps[channel.channel_id])
        if len(stream) == 0:
            raise RecordingError(self.path, f"joint state topic {channel.topic} has no messages")
        return JointStateSeries.from_messages(stream.times_ns, stream.all_messages())

    @cached_property
    def joy(self) -> JoySeries:
        channel = self._require("joy")
        stream = MessageStream(self.index, channel, self._stamps[channel.channel_id])
        return JoySeries.from_messages(stream.times_ns, stream.all_messages())

    @cached_property
    def tf(self) -> TfBuffer:
        """Dynamic (/tf) and static (/tf_static) transforms; empty when the recording has none."""
        groups = []
        for role in ("tf", "tf_static"):
            channel = self._channel(role)
            if channel is None:
                groups.append([])
                continue
            stream = MessageStream(self.index, channel, self.index.channel_index(channel.channel_id).log_time_ns)
            groups.append(transforms_of(stream.all_messages(), stream.times_ns))
        return TfBuffer(dynamic=groups[0], static=groups[1])

    @cached_property
    def robot_description(self) -> str | None:
        """The URDF text of the last /robot_description message, if the recording has one."""
        channel = self._channel("robot_description")
        if channel is None:
            return None
        stream = MessageStream(self.index, channel, self.index.channel_index(channel.channel_id).log_time_ns)
        return stream.message(len(stream) - 1).data if len(stream) else None

    def trigger_times_ns(self) -> np.ndarray:
        """Times of the trigger button presses (empty without a Joy topic)."""
        return self.joy.presses(self.config.trigger_button) if self._channel("joy") else np.zeros(0, np.int64)

    def gripper_times_ns(self) -> np.ndarray:
        """Times of the gripper button presses (empty without a Joy topic)."""
        return self.joy.presses(self.config.gripper_button) if self._channel("joy") else np.zeros(0, np.int64)

    def rgbd_at(self, t_ns: int) -> RGBDFrame:
        """The colour frame nearest ``t_ns`` with the depth frame nearest it, within the pair tolerance."""
        i = self.color.nearest(t_ns)
        t_color = int(self.color.times_ns[i])
        j = nearest_index(self.depth.times_ns, t_color) if len(self.depth) else -1
        if j < 0 or abs(int(self.depth.times_ns[j]) - t_color) > self.config.pair_tolerance_ns:
            raise RecordingError(self.path, f"no depth frame within {self.config.pair_tolerance_s * 1000:.0f} ms of the colour frame at {t_color} ns")
        color = self.color.frame(i)
        depth = self.depth.frame(j)
        assert isinstance(color, ColorImage) and isinstance(depth, DepthImage)
        if color.rgb.shape[:2] != depth.depth_m.shape:
            raise RecordingError(self.path, f"colour {color.rgb.shape[1]}x{color.rgb.shape[0]} and depth {depth.depth_m.shape[1]}x{depth.depth_m.shape[0]} sizes differ (is depth aligned to colour?)")
        intrinsics = self.intrinsics if self._channel("camera_info") else None
        return RGBDFrame(color, depth, intrinsics)


def open_recording(path: str | Path, config: RecordingConfig | None = None) -> Recording:
    """Open a rosbag2 folder or a bare .mcap for replay (reads only the summary)."""
    return Recording(path, config)


def find_recordings(folder: str | Path) -> list[Path]:
    """Recordings under ``folder``: rosbag2 folders (with metadata.yaml) and bare .mcap files, sorted."""
    folder = Path(folder)
    bags = sorted(p.parent for p in folder.rglob("metadata.yaml"))
    loose = sorted(p for p in folder.rglob("*.mcap") if not any(b in p.parents for b in bags))
    return sorted(bags + loose)


def is_recording(path: str | Path) -> bool:
    """True when ``path`` itself is one recording (a file, or a rosbag2 folder with metadata.yaml)."""
    path = Path(path)
    return path.is_file() or (path / "metadata.yaml").exists()
