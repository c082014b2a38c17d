"""One recording opened for replay: topics, roles, time-indexed streams.

``open_recording`` accepts a rosbag2 folder (metadata.yaml + .mcap or .db3),
a bare .mcap, a ROS 1 .bag or a rosbag2 .db3 file. Opening reads the file's
index only; each stream builds its time index the first time it is used.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from guider_viz.config import RecordingConfig
from guider_viz.errors import RecordingError
from guider_viz.recording import lerobot, messages
from guider_viz.recording.images import ImageLimits
from guider_viz.recording.locate import find_recordings, is_recording, open_source, resolve_source_path
from guider_viz.recording.profile import TopicProfile, detect_profile
from guider_viz.recording.source import ChannelInfo, MessageSource
from guider_viz.recording.streams import (
    ImageStream,
    JointStateSeries,
    JoySeries,
    MessageStream,
    PoseSeries,
    StreamTimes,
    camera_intrinsics,
    nearest_index,
    read_stamps,
    transforms_of,
)
from guider_viz.recording.tf import TfBuffer
from guider_viz.types import CameraIntrinsics, RGBDFrame, StampedTransform

__all__ = [
    "Recording",
    "TopicInfo",
    "content_fingerprint",
    "find_recordings",
    "is_recording",
    "open_recording",
    "resolve_mcap_path",
    "resolve_source_path",
]

T = TypeVar("T")
_FINGERPRINT_SPAN = 1 << 20
#: Metres per step of 16-bit depth when the recording does not say (the ROS convention: millimetres).
DEFAULT_DEPTH_UNIT_M = 0.001
#: The roles whose streams are indexed by header stamp.
_STAMPED_ROLES = ("color", "depth", "camera_info", "joint_states", "joy", "end_effector")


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


#: The data file behind a recording (named when only MCAP was read; any format now).
resolve_mcap_path = resolve_source_path


def content_fingerprint(path: Path) -> str:
    """A hash of a file's size and its first and last MiB: stable when the file moves, cheap for 1 GB files
    (for a LeRobot episode, of the dataset's info and the episode's data)."""
    if lerobot.dataset_root(path) is not None:
        return lerobot.episode_fingerprint(path)
    size = path.stat().st_size
    digest = hashlib.sha256(str(size).encode())
    with open(path, "rb") as f:
        digest.update(f.read(_FINGERPRINT_SPAN))
        if size > _FINGERPRINT_SPAN:
            f.seek(max(size - _FINGERPRINT_SPAN, _FINGERPRINT_SPAN))
            digest.update(f.read())
    return digest.hexdigest()[:32]


class Recording:
    """A recording's topics, chosen roles and streams. Create with :func:`open_recording`.

    ``source_path`` is the data file (.mcap, .bag or .db3); ``mcap_path`` is the same path,
    kept under its old name for callers written when every recording was MCAP.
    """

    def __init__(self, path: str | Path, config: RecordingConfig | None = None) -> None:
        self.path = Path(path)
        self.config = config or RecordingConfig()
        self.source_path = resolve_source_path(self.path)
        self.index: MessageSource = open_source(self.source_path)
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
    def mcap_path(self) -> Path:
        return self.source_path

    @property
    def format_name(self) -> str:
        """The file format, e.g. "MCAP", "ROS 1 bag", "rosbag2 sqlite3"."""
        return self.index.format_name

    @property
    def warnings(self) -> list[str]:
        """What the replay should know (the profile's notes, colour and depth apart in time) and what
        could not be read and was skipped."""
        notes = [*self.profile.notes, *self._pairing_notes]
        return [f"{self.source_path}: {note}" for note in notes] + self.index.warnings

    @cached_property
    def _pairing_notes(self) -> list[str]:
        """A note when colour and depth (by log time, from the index alone) never come within the pair tolerance."""
        color, depth = self._channel("color"), self._channel("depth")
        if color is None or depth is None:
            return []
        a, b = (self.index.channel_index(c.channel_id).log_time_ns for c in (color, depth))
        if not len(a) or not len(b):
            return []
        gap_ns = max(int(a[0]) - int(b[-1]), int(b[0]) - int(a[-1]), 0)
        if gap_ns <= self.config.pair_tolerance_ns:
            return []
        return [
            f"colour and depth were recorded {gap_ns / 1e6:.0f} ms apart and never overlap: no RGB-D pair lies within "
            f"the pair tolerance of {self.config.pair_tolerance_s * 1000:.0f} ms ([recording] pair_tolerance_s)"
        ]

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
        return content_fingerprint(self.source_path)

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
    def _stamps(self) -> dict[int, StreamTimes]:
        channels = {
            c.channel_id: c for c in (self._channel(r) for r in _STAMPED_ROLES) if c
        }  # a topic may play two roles
        return read_stamps(self.index, list(channels.values()), self.config.time_source == "header")

    def _stream(self, role: str) -> MessageStream:
        channel = self._require(role)
        times = self._stamps[channel.channel_id]
        return MessageStream(self.index, channel, times.times_ns, times.positions)

    def _log_time_stream(self, channel: ChannelInfo) -> MessageStream:
        return MessageStream(self.index, channel, self.index.channel_index(channel.channel_id).log_time_ns)

    def _image_stream(self, role: str) -> ImageStream:
        channel = self._require(role)
        times = self._stamps[channel.channel_id]
        return ImageStream(
            self.index,
            channel,
            times.times_ns,
            role,
            self.config.frame_cache_size,
            times.positions,
            self.depth_unit_m,
            self._image_limits(role),
        )

    def _image_limits(self, role: str) -> ImageLimits:
        """The pixel limit, and for colour frames the CameraInfo's size when it is readable."""
        limits = ImageLimits(self.config.max_image_pixels)
        if role != "color" or self._channel("camera_info") is None:
            return limits
        try:
            camera = self.intrinsics
        except RecordingError:
            return limits
        return ImageLimits(limits.max_pixels, camera.width or None, camera.height or None)

    @cached_property
    def color(self) -> ImageStream:
        return self._image_stream("color")

    @cached_property
    def depth(self) -> ImageStream:
        return self._image_stream("depth")

    @cached_property
    def depth_unit_m(self) -> float:
        """Metres per step of 16-bit depth: the recording's own (RealSense Depth Units), else millimetres."""
        topic = self.profile.depth_unit_topic
        if topic is None:
            return DEFAULT_DEPTH_UNIT_M
        _, values = self._log_time_stream(self._by_topic[topic]).readable()
        unit = float(str(np.float32(values[-1].data))) if values else 0.0
        if not 1e-6 <= unit <= 1.0:
            self.index.warn(f"{topic} gives no plausible depth unit ({unit}): 16-bit depth is read as millimetres")
            return DEFAULT_DEPTH_UNIT_M
        return unit

    @cached_property
    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics from the first camera info message with a calibration."""
        stream = self._stream("camera_info")
        if len(stream) == 0:
            raise RecordingError(self.path, f"camera info topic {stream.topic} has no messages")
        problem = "no message is readable"
        for i in range(len(stream)):
            try:
                return camera_intrinsics(stream.message(i))
            except (RecordingError, ValueError) as exc:
                problem = str(exc)
        raise RecordingError(self.path, f"camera info topic {stream.topic} gives no intrinsics: {problem}")

    def _series(self, stream: MessageStream, build: Callable[[np.ndarray, list[Any]], T]) -> T:
        """``build`` applied to the readable messages of ``stream``; RecordingError when they lack the
        fields it reads (a FrankaState definition of another franka_ros version, a corrupt one)."""
        times, msgs = stream.readable()
        try:
            return build(times, msgs)
        except (AttributeError, TypeError, ValueError, IndexError) as exc:
            raise RecordingError(
                self.path, f"{stream.topic} ({stream.type_name}) lacks what the replay reads: {exc}"
            ) from None

    @cached_property
    def joint_states(self) -> JointStateSeries:
        """Joint positions over time (from JointState, or the q of franka_msgs/FrankaState)."""
        stream = self._stream("joint_states")
        franka = stream.type_name == messages.FRANKA_STATE
        series = self._series(stream, JointStateSeries.from_franka_states if franka else JointStateSeries.from_messages)
        if len(series) == 0:
            raise RecordingError(self.path, f"joint state topic {stream.topic} has no readable messages")
        return series

    @cached_property
    def end_effector(self) -> PoseSeries:
        """``T_base_ee`` over time from franka_msgs/FrankaState (O_T_EE) or geometry_msgs/PoseStamped, without FK."""
        stream = self._stream("end_effector")
        series, dropped = self._series(
            stream, lambda times, msgs: PoseSeries.from_messages(times, msgs, stream.type_name)
        )
        if dropped:
            self.index.warn(f"{dropped} poses of {stream.topic} are not rigid transforms and were skipped")
        if len(series) == 0:
            raise RecordingError(self.path, f"end-effector topic {stream.topic} has no usable poses")
        return series

    @cached_property
    def joy(self) -> JoySeries:
        return JoySeries.from_messages(*self._stream("joy").readable())

    @cached_property
    def tf(self) -> TfBuffer:
        """Dynamic (/tf) and static (/tf_static) transforms; empty when the recording has none."""
        groups: list[list[StampedTransform]] = []
        for role in ("tf", "tf_static"):
            channel = self._channel(role)
            if channel is None:
                groups.append([])
                continue
            times, msgs = self._log_time_stream(channel).readable()
            groups.append(transforms_of(msgs, times))
        return TfBuffer(dynamic=groups[0], static=groups[1])

    @cached_property
    def robot_description(self) -> str | None:
        """The URDF text of the last readable /robot_description message, if the recording has one."""
        channel = self._channel("robot_description")
        if channel is None:
            return None
        _, msgs = self._log_time_stream(channel).readable()
        return msgs[-1].data if msgs else None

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
        if len(self.depth) == 0:
            raise RecordingError(self.path, f"depth topic {self.depth.topic} has no readable frames")
        j = nearest_index(self.depth.times_ns, t_color)
        gap_ns = abs(int(self.depth.times_ns[j]) - t_color)
        if gap_ns > self.config.pair_tolerance_ns:
            raise RecordingError(
                self.path,
                f"no depth frame within {self.config.pair_tolerance_s * 1000:.0f} ms of the colour "
                f"frame at {t_color} ns (the nearest is {gap_ns / 1e6:.0f} ms away; [recording] "
                "pair_tolerance_s sets the limit)",
            )
        color = self.color.color_frame(i)
        depth = self.depth.depth_frame(j)
        if color.rgb.shape[:2] != depth.depth_m.shape:
            raise RecordingError(
                self.path,
                f"colour {color.rgb.shape[1]}x{color.rgb.shape[0]} and depth "
                f"{depth.depth_m.shape[1]}x{depth.depth_m.shape[0]} sizes differ (is depth aligned to colour?)",
            )
        intrinsics = self.intrinsics if self._channel("camera_info") else None
        return RGBDFrame(color, depth, intrinsics)


def open_recording(path: str | Path, config: RecordingConfig | None = None) -> Recording:
    """Open a recording (rosbag2 folder, .mcap, ROS 1 .bag, .db3) for replay (reads only its index)."""
    return Recording(path, config)
