"""Time-indexed streams of one recording: images (lazy, cached) and small series (eager).

Every stream sorts its messages by time in integer nanoseconds (header stamp,
or log time when the message has no header or the config says so) and finds
the sample nearest a time by bisection. Messages that cannot be read (a
corrupt chunk) or decoded are left out of the series, with a warning on the
source; asking for one frame that cannot be read is a RecordingError.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from guider_viz.errors import RecordingError
from guider_viz.geometry import interpolate_transform, make_transform, quaternion_to_matrix
from guider_viz.recording import images, messages
from guider_viz.recording.source import ChannelInfo, MessageSource
from guider_viz.types import CameraIntrinsics, ColorImage, DepthImage, JointState, StampedTransform

#: Joint names of the seven Panda joints, as franka_ros names them (FrankaState.q carries no names).
PANDA_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))


def nearest_index(times_ns: np.ndarray, t_ns: int) -> int:
    """Index of the sample nearest ``t_ns`` in sorted ``times_ns`` (earlier one on a tie)."""
    j = int(np.searchsorted(times_ns, t_ns, side="left"))
    if j <= 0:
        return 0
    if j >= len(times_ns):
        return len(times_ns) - 1
    return j - 1 if t_ns - times_ns[j - 1] <= times_ns[j] - t_ns else j


@dataclass(frozen=True)
class StreamTimes:
    """The readable messages of one channel: their positions in the channel index and their times."""

    positions: np.ndarray
    times_ns: np.ndarray


def read_stamps(index: MessageSource, channels: list[ChannelInfo], use_header: bool) -> dict[int, StreamTimes]:
    """Per channel, the time of every readable message, decompressing each chunk once.

    Header stamps replace log times for types with a header (unless ``use_header`` is off);
    a message whose header cannot be read is left out.
    """
    stamps: dict[int, np.ndarray] = {}
    readable: dict[int, np.ndarray] = {}
    requests: list[tuple[int, int, int]] = []
    for ch in channels:
        ix = index.channel_index(ch.channel_id)
        stamps[ch.channel_id] = ix.log_time_ns.copy()
        readable[ch.channel_id] = np.ones(len(ix), dtype=bool)
        if use_header and messages.normalize_type_name(ch.schema_name) in messages.HEADER_TYPES:
            requests.extend((int(ix.chunk[i]), ch.channel_id, i) for i in range(len(ix)))
    for _, channel_id, position in sorted(requests):
        try:
            stamp = messages.header_stamp_ns(index.read_message(channel_id, position, limit=12))
        except RecordingError:
            readable[channel_id][position] = False
            continue
        if stamp is not None and stamp > 0:
            stamps[channel_id][position] = stamp
    out = {}
    for ch in channels:
        keep = readable[ch.channel_id]
        times = stamps[ch.channel_id][keep]
        if not keep.all():
            index.warn(f"{int((~keep).sum())} of {len(keep)} messages of {ch.topic} are unreadable and were skipped")
        backwards = int(np.count_nonzero(np.diff(times) < 0))
        if backwards:
            index.warn(f"header stamps of {ch.topic} go backwards {backwards} times; its messages are sorted by stamp")
        out[ch.channel_id] = StreamTimes(np.flatnonzero(keep), times)
    return out


def decode_message(index: MessageSource, channel: ChannelInfo, type_name: str, raw: bytes) -> Any:
    """A message of ``channel`` decoded from its own format; bytes after its last field are ignored, with a warning."""
    cdr, trailing = index.types.to_cdr(raw, type_name, channel.message_encoding)
    if trailing:
        index.warn(f"messages of {channel.topic} carry {trailing} bytes after their last field (ignored)")
    return index.types.decode(cdr, type_name)


class MessageStream:
    """The messages of one topic, sorted by time, decoded on demand.

    ``positions`` are the messages' places in the channel index (all of them when not given).
    """

    def __init__(
        self, index: MessageSource, channel: ChannelInfo, stamps_ns: np.ndarray, positions: np.ndarray | None = None
    ) -> None:
        self.index = index
        self.channel = channel
        self.topic = channel.topic
        self.type_name = messages.normalize_type_name(channel.schema_name)
        stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
        positions = np.arange(len(stamps_ns)) if positions is None else np.asarray(positions, dtype=np.int64)
        order = np.argsort(stamps_ns, kind="stable")
        self.times_ns = stamps_ns[order]
        self._positions = positions[order]
        index.types.ensure(self.type_name, channel.message_encoding, channel.schema_encoding, channel.schema_data)

    def __len__(self) -> int:
        return len(self.times_ns)

    def nearest(self, t_ns: int) -> int:
        """Index of the message nearest ``t_ns``."""
        if len(self) == 0:
            raise RecordingError(self.index.path, f"topic {self.topic} has no messages")
        return nearest_index(self.times_ns, t_ns)

    def message(self, i: int) -> Any:
        """The decoded message ``i`` (in time order)."""
        raw = self.index.read_message(self.channel.channel_id, int(self._positions[i]))
        return decode_message(self.index, self.channel, self.type_name, raw)

    def readable(self) -> tuple[np.ndarray, list[Any]]:
        """Times and decoded messages of every message that reads and decodes; the others are skipped with a warning."""
        keep: list[int] = []
        decoded: list[Any] = []
        for i in range(len(self)):
            try:
                decoded.append(self.message(i))
            except RecordingError:
                continue
            keep.append(i)
        if len(keep) < len(self):
            self.index.warn(
                f"{len(self) - len(keep)} of {len(self)} messages of {self.topic} cannot be decoded and were skipped"
            )
        return self.times_ns[keep], decoded


#: Decoded frames an image stream keeps, in bytes, whatever the frame count allows.
FRAME_CACHE_BYTES = 256 << 20


class ImageStream(MessageStream):
    """Colour or depth frames, decoded lazily into numpy with a bounded LRU cache (frames and bytes).

    16-bit depth is ``depth_unit_m`` metres per step (millimetres by ROS convention); ``limits`` bound
    each frame's size before it is decoded.
    """

    def __init__(
        self,
        index: MessageSource,
        channel: ChannelInfo,
        stamps_ns: np.ndarray,
        kind: str,
        cache_size: int,
        positions: np.ndarray | None = None,
        depth_unit_m: float = 0.001,
        limits: images.ImageLimits = images.ImageLimits(),
    ) -> None:
        super().__init__(index, channel, stamps_ns, positions)
        if kind not in ("color", "depth"):
            raise ValueError(kind)
        self.kind = kind
        self.depth_unit_m = depth_unit_m
        self.limits = limits
        self._cache: OrderedDict[int, ColorImage | DepthImage] = OrderedDict()
        self._cache_size = cache_size
        self._cache_bytes = 0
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
        if isinstance(frame, DepthImage) and not frame.depth_m.any():
            self.index.warn(f"depth frame {i} of {self.topic} has no valid depth (all zero or NaN)")
        with self._lock:
            if i not in self._cache:
                self._cache[i] = frame
                self._cache_bytes += _frame_bytes(frame)
            while len(self._cache) > self._cache_size or (
                self._cache_bytes > FRAME_CACHE_BYTES and len(self._cache) > 1
            ):
                self._cache_bytes -= _frame_bytes(self._cache.popitem(last=False)[1])
        return frame

    def color_frame(self, i: int) -> ColorImage:
        """Frame ``i`` of a colour stream; RecordingError on a depth stream."""
        frame = self.frame(i)
        if not isinstance(frame, ColorImage):
            raise RecordingError(self.index.path, f"{self.topic} holds depth frames, not colour")
        return frame

    def depth_frame(self, i: int) -> DepthImage:
        """Frame ``i`` of a depth stream; RecordingError on a colour stream."""
        frame = self.frame(i)
        if not isinstance(frame, DepthImage):
            raise RecordingError(self.index.path, f"{self.topic} holds colour frames, not depth")
        return frame

    def _decode(self, msg: Any, t_ns: int) -> ColorImage | DepthImage:
        compressed = self.type_name == messages.COMPRESSED_IMAGE
        if self.kind == "color":
            rgb = (images.decode_compressed_color if compressed else images.decode_color)(msg, self.limits)
            return ColorImage(t_ns, rgb, msg.header.frame_id)
        decode = images.decode_compressed_depth if compressed else images.decode_depth
        return DepthImage(t_ns, decode(msg, self.depth_unit_m, self.limits), msg.header.frame_id)


def _frame_bytes(frame: ColorImage | DepthImage) -> int:
    return frame.rgb.nbytes if isinstance(frame, ColorImage) else frame.depth_m.nbytes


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

    @classmethod
    def from_franka_states(cls, times_ns: np.ndarray, msgs: list[Any]) -> "JointStateSeries":
        """The ``q`` of franka_msgs/FrankaState messages as the seven Panda joints."""
        positions = np.array([np.asarray(m.q, dtype=float)[:7] for m in msgs]).reshape(-1, 7)
        return cls(np.asarray(times_ns, dtype=np.int64), PANDA_JOINTS, positions)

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


@dataclass(frozen=True)
class PoseSeries:
    """End-effector poses ``T_base_ee`` (N x 4 x 4) over time, in the frame ``frame_id`` ("" when unnamed)."""

    times_ns: np.ndarray
    T_base_ee: np.ndarray
    frame_id: str

    @classmethod
    def from_messages(cls, times_ns: np.ndarray, msgs: list[Any], type_name: str) -> tuple["PoseSeries", int]:
        """Poses from franka_msgs/FrankaState (``O_T_EE``, column-major) or geometry_msgs/PoseStamped,
        and how many messages were dropped because their pose is not a rigid transform."""
        poses = [_franka_pose(m) if type_name == messages.FRANKA_STATE else _stamped_pose(m) for m in msgs]
        keep = [i for i, T in enumerate(poses) if _is_rigid(T)]
        frame = next((m.header.frame_id for m in msgs if m.header.frame_id), "")
        stacked = np.array([poses[i] for i in keep]).reshape(-1, 4, 4)
        return cls(np.asarray(times_ns, dtype=np.int64)[keep], stacked, frame), len(msgs) - len(keep)

    def __len__(self) -> int:
        return len(self.times_ns)

    def at(self, t_ns: int) -> np.ndarray:
        """``T_base_ee`` interpolated at ``t_ns`` (linear translation, slerp rotation; held outside the span)."""
        times = self.times_ns
        if len(times) == 0:
            raise ValueError("no end-effector poses")
        j = int(np.searchsorted(times, t_ns, side="right"))
        if j <= 0 or j >= len(times):
            return self.T_base_ee[0 if j <= 0 else -1].copy()
        alpha = (t_ns - times[j - 1]) / max(int(times[j] - times[j - 1]), 1)
        return interpolate_transform(self.T_base_ee[j - 1], self.T_base_ee[j], float(alpha))


def _franka_pose(msg: Any) -> np.ndarray:
    matrix = msg.O_T_EE if hasattr(msg, "O_T_EE") else msg.o_t_ee  # franka_ros, or as ROS 2 spells it
    return np.asarray(matrix, dtype=float).reshape(4, 4, order="F")


def _transform(q: Any, p: Any) -> np.ndarray | None:
    """The transform of a quaternion and a translation message; None unless both are finite and
    at most 1e6 in size and the quaternion is not zero."""
    values = np.array([q.x, q.y, q.z, q.w, p.x, p.y, p.z], dtype=float)
    if not np.isfinite(values).all() or np.abs(values).max() > 1e6:
        return None
    norm = float(np.linalg.norm(values[:4]))
    if norm < 1e-6:
        return None
    return make_transform(quaternion_to_matrix(values[:4] / norm), values[4:])


def _stamped_pose(msg: Any) -> np.ndarray:
    T = _transform(msg.pose.orientation, msg.pose.position)
    return np.full((4, 4), np.nan) if T is None else T


def _is_rigid(T: np.ndarray) -> bool:
    if T.shape != (4, 4) or not np.isfinite(T).all() or np.abs(T).max() > 1e6:
        return False
    R = T[:3, :3]
    return bool(np.allclose(R.T @ R, np.eye(3), atol=1e-3) and np.allclose(T[3], [0, 0, 0, 1]) and np.linalg.det(R) > 0)


def camera_intrinsics(msg: Any) -> CameraIntrinsics:
    """Pinhole intrinsics from a sensor_msgs/CameraInfo's K; ValueError when it holds no calibration."""
    k = np.asarray(msg.k, dtype=float)
    if int(msg.width) <= 0 or int(msg.height) <= 0 or not np.isfinite(k).all() or k[0] <= 0 or k[4] <= 0:
        raise ValueError(f"camera info of {msg.width}x{msg.height} has no usable calibration (K = {k.tolist()})")
    return CameraIntrinsics(int(msg.width), int(msg.height), float(k[0]), float(k[4]), float(k[2]), float(k[5]))


def transforms_of(msgs: list[Any], fallback_times_ns: np.ndarray) -> list[StampedTransform]:
    """The StampedTransforms of TFMessages (entries without a stamp take the message time; insane ones are left out)."""
    out = []
    for msg, t_msg in zip(msgs, fallback_times_ns):
        for tf in msg.transforms:
            T = _transform(tf.transform.rotation, tf.transform.translation)
            if T is None:
                continue
            stamp = messages.stamp_to_ns(tf.header.stamp) or int(t_msg)
            out.append(StampedTransform(stamp, tf.header.frame_id.lstrip("/"), tf.child_frame_id.lstrip("/"), T))
    return out
