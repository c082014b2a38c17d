"""Time-indexed streams of one recording: images (lazy, cached) and small series (eager).

Every stream sorts its messages by time in integer nanoseconds (header stamp,
or log time when the message has no header or the config says so) and finds
the sample nearest a time by bisection.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from guider_viz.errors import RecordingError
from guider_viz.geometry import make_transform, quaternion_to_matrix
from guider_viz.recording import images, messages
from guider_viz.recording.mcap_index import ChannelInfo, McapIndex
from guider_viz.types import CameraIntrinsics, ColorImage, DepthImage, JointState, StampedTransform


def nearest_index(times_ns: np.ndarray, t_ns: int) -> int:
    """Index of the sample nearest ``t_ns`` in sorted ``times_ns`` (earlier one on a tie)."""
    j = int(np.searchsorted(times_ns, t_ns, side="left"))
    if j <= 0:
        return 0
    if j >= len(times_ns):
        return len(times_ns) - 1
    return j - 1 if t_ns - times_ns[j - 1] <= times_ns[j] - t_ns else j


def read_stamps(index: McapIndex, channels: list[ChannelInfo], use_header: bool) -> dict[int, np.ndarray]:
    """Per channel, the time of every message (in channel-index order), decompressing each chunk once."""
    out: dict[int, np.ndarray] = {}
    requests: list[tuple[int, int, int]] = []
    for ch in channels:
        ix = index.channel_index(ch.channel_id)
        out[ch.channel_id] = ix.log_time_ns.copy()
        if use_header and messages.normalize_type_name(ch.schema_name) in messages.HEADER_TYPES:
            requests.extend((int(ix.chunk[i]), ch.channel_id, i) for i in range(len(ix)))
    for _, channel_id, position in sorted(requests):
        stamp = messages.header_stamp_ns(index.read_message(channel_id, position, limit=12))
        if stamp is not None and stamp > 0:
            out[channel_id][position] = stamp
    return out


class MessageStream:
    """The messages of one topic, sorted by time, decoded on demand."""

    def __init__(self, index: McapIndex, channel: ChannelInfo, stamps_ns: np.ndarray) -> None:
        self.index = index
        self.channel = channel
        self.topic = channel.topic
        self.type_name = messages.normalize_type_name(channel.schema_name)
        self._order = np.argsort(stamps_ns, kind="stable")
        self.times_ns = np.asarray(stamps_ns, dtype=np.int64)[self._order]
        messages.ensure_type(self.type_name, channel.schema_encoding, channel.schema_data, str(index.path))

    def __len__(self) -> int:
        return len(self.times_ns)

    def nearest(self, t_ns: int) -> int:
        """Index of the message nearest ``t_ns``."""
        if len(self) == 0:
            raise RecordingError(self.index.path, f"topic {self.topic} has no messages")
        return nearest_index(self.times_ns, t_ns)

    def message(self, i: int) -> Any:
        """The decoded message ``i`` (in time order)."""
        data = self.index.read_message(self.channel.channel_id, int(self._order[i]))
        return messages.deserialize(data, self.type_name, str(self.index.path))

    def all_messages(self) -> list[Any]:
        return [self.message(i) for i in range(len(self))]


class ImageStream(MessageStream):
    """Colour or depth frames, decoded lazily into numpy with a bounded LRU cache."""

    def __init__(self, index: McapIndex, channel: ChannelInfo, stamps_ns: np.ndarray, kind: str, cache_size: int) -> None:
        super().__init__(index, channel, stamps_ns)
        if kind not in ("color", "depth"):
            raise ValueError(kind)
        self.kind = kind
        self._cache: OrderedDict[int, ColorImage | DepthImage] = OrderedDict()
        self._cache_size = cache_size
        self._lock = threading.Lock()

    def frame(self, i: int) -> ColorImage | DepthImage:
        """Frame ``i`` (time order) as a ColorImage or DepthImage."""
        with self._lock:
            hit = self._cache.get(i)
            if hit is not None:
                self._cache.move_to_end(i)
                return hit
        msg = self.message(i)
        try:
            frame = self._decode(msg, int(self.times_ns[i]))
        except images.ImageDecodeError as exc:
            raise RecordingError(self.index.path, f"{self.topic} frame {i}: {exc}") from None
        with self._lock:
            self._cache[i] = frame
            if len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        return frame

    def _decode(self, msg: Any, t_ns: int) -> ColorImage | DepthImage:
        compressed = self.type_name == messages.COMPRESSED_IMAGE
        if self.kind == "color":
            rgb = images.decode_compressed_color(msg) if compressed else images.decode_color(msg)
            return ColorImage(t_ns, rgb, msg.header.frame_id)
        depth = images.decode_compressed_depth(msg) if compressed else images.decode_depth(msg)
        return DepthImage(t_ns, depth, msg.header.frame_id)

    def frame_at(self, t_ns: int) -> ColorImage | DepthImage:
        return self.frame(self.nearest(t_ns))


@dataclass(frozen=True)
class JointStateSeries:
    """All joint states of a recording as arrays; names merged across messages."""

    times_ns: np.ndarray
    names: tuple[str, ...]
    positions: np.ndarray  # (N, J), forward-filled where a message omitted a joint

    @classmethod
    def from_messages(cls, times_ns: np.ndarray, msgs: list[Any]) -> "JointStateSeries":
        names: list[str] = []
        for m in msgs:
            names.extend(n for n in m.name if n not in names)
        column = {n: j for j, n in enumerate(names)}
        positions = np.full((len(msgs), len(names)), np.nan)
        for i, m in enumerate(msgs):
            k = min(len(m.name), len(m.position))
            positions[i, [column[n] for n in m.name[:k]]] = m.position[:k]
        for i in range(1, len(msgs)):
            gaps = np.isnan(positions[i])
            positions[i, gaps] = positions[i - 1, gaps]
        return cls(np.asarray(times_ns, dtype=np.int64), tuple(names), positions)

    def __len__(self) -> int:
        return len(self.times_ns)

    def at(self, t_ns: int) -> JointState:
        """Joint positions linearly interpolated at ``t_ns`` (held outside the recorded span)."""
        times = self.times_ns
        j = int(np.searchsorted(times, t_ns, side="right"))
        if j <= 0 or j >= len(times):
            i = 0 if j <= 0 else len(times) - 1
            return JointState(int(t_ns), self.names, self.positions[i].copy())
        alpha = (t_ns - times[j - 1]) / max(times[j] - times[j - 1], 1)
        q = (1 - alpha) * self.positions[j - 1] + alpha * self.positions[j]
        return JointState(int(t_ns), self.names, q)

    def columns(self, names: tuple[str, ...]) -> np.ndarray:
        """The (N, len(names)) positions of the given joints; KeyError names the absent ones."""
        missing = [n for n in names if n not in self.names]
        if missing:
            raise KeyError(", ".join(missing))
        return self.positions[:, [self.names.index(n) for n in names]]


@dataclass(frozen=True)
class JoySeries:
    """All Joy samples: button and axis states over time."""

    times_ns: np.ndarray
    buttons: np.ndarray  # (N, B) int, zero-padded where a message had fewer buttons
    axes: np.ndarray  # (N, A) float

    @classmethod
    def from_messages(cls, times_ns: np.ndarray, msgs: list[Any]) -> "JoySeries":
        n_buttons = max((len(m.buttons) for m in msgs), default=0)
        n_axes = max((len(m.axes) for m in msgs), default=0)
        buttons = np.zeros((len(msgs), n_buttons), dtype=np.int32)
        axes = np.zeros((len(msgs), n_axes), dtype=np.float32)
        for i, m in enumerate(msgs):
            buttons[i, : len(m.buttons)] = m.buttons
            axes[i, : len(m.axes)] = m.axes
        return cls(np.asarray(times_ns, dtype=np.int64), buttons, axes)

    def presses(self, button: int) -> np.ndarray:
        """Times (ns) at which ``button`` went from released to pressed."""
        if button >= self.buttons.shape[1] or len(self.times_ns) == 0:
            return np.zeros(0, dtype=np.int64)
        state = self.buttons[:, button] > 0
        rising = state & ~np.concatenate([[False], state[:-1]])
        return self.times_ns[rising]


def camera_intrinsics(msg: Any) -> CameraIntrinsics:
    """Pinhole intrinsics from a sensor_msgs/CameraInfo's K."""
    k = np.asarray(msg.k, dtype=float)
    return CameraIntrinsics(int(msg.width), int(msg.height), float(k[0]), float(k[4]), float(k[2]), float(k[5]))


def transforms_of(msgs: list[Any], fallback_times_ns: np.ndarray) -> list[StampedTransform]:
    """The StampedTransforms of TFMessages (entries without a stamp take the message time)."""
    out = []
    for msg, t_msg in zip(msgs, fallback_times_ns):
        for tf in msg.transforms:
            q = tf.transform.rotation
            p = tf.transform.translation
            if not np.isfinite([q.x, q.y, q.z, q.w, p.x, p.y, p.z]).all() or (q.x, q.y, q.z, q.w) == (0, 0, 0, 0):
                continue
            stamp = messages.stamp_to_ns(tf.header.stamp) or int(t_msg)
            T = make_transform(quaternion_to_matrix(np.array([q.x, q.y, q.z, q.w])), np.array([p.x, p.y, p.z]))
            out.append(StampedTransform(stamp, tf.header.frame_id.lstrip("/"), tf.child_frame_id.lstrip("/"), T))
    return out

