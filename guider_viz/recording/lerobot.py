"""LeRobot datasets (v2.1 and v3.0: ``meta/info.json``, parquet frames, mp4 videos) as recordings, one per episode.

Read with pyarrow and PyAV, without the ``lerobot`` package (``pip install 'guider-viz[lerobot]'``).
Episode ``k`` of the dataset at ``DATASET`` is the recording ``DATASET/episode_00000k``: a path that names
no file, resolved here. Its message source synthesises ROS 2 messages at the frame timestamps (ns from
the episode's start)::

    /lerobot/joint_states                     sensor_msgs/JointState from the joint-state column
    /lerobot/end_effector                     geometry_msgs/PoseStamped from an end-effector column (x y z qx qy qz qw)
    /lerobot/action                           std_msgs/Float64MultiArray from ``action``
    /lerobot/observation/images/<camera>      sensor_msgs/Image (rgb8), the video frame at each timestamp
    /lerobot/task                             std_msgs/String, the episode's task(s)

Which columns give the joint or end-effector state is read from the ``[lerobot]`` table of the
``guider-viz.toml`` in the dataset's folder, else detected (``observation.state``; 7 values are a
Franka arm, 8 with the gripper, 9 with both fingers)::

    [lerobot]
    joint_state = "observation.state"
    joint_names = ["panda_joint1", ..., "panda_joint7", "gripper"]
    end_effector = "observation.ee_pose"

A LeRobot dataset has no depth and no camera calibration, so F_static cannot run on it; its episodes are
listed, shown and labelled like any other recording. What cannot be read (an episode's truncated parquet or
mp4, a column of the wrong type) is a RecordingError naming the file, or a warning when the rest still loads.
"""

from __future__ import annotations

import hashlib
import json
import re
import struct
import threading
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from types import ModuleType
from typing import Any, Iterator

import numpy as np

from guider_viz.config import CONFIG_FILE_NAME, read_toml
from guider_viz.errors import ConfigError, GuiderVizError, RecordingError
from guider_viz.recording import images, messages
from guider_viz.recording.source import ChannelIndex, ChannelInfo, MessageSource
from guider_viz.recording.streams import PANDA_JOINTS

INFO = Path("meta") / "info.json"
VERSIONS = ("v2.1", "v3.0")
TOPIC_PREFIX = "/lerobot/"
_EPISODE_NAME = re.compile(r"episode_(\d{6,})$")
_NUMERIC = ("float", "int", "uint", "double")
_CDR_LE = b"\x00\x01\x00\x00"
_STAMP = struct.Struct("<iI")
_HEADER_BYTES = len(_CDR_LE) + _STAMP.size
#: Frames of one episode we agree to index, and the largest video frame we decode (pixels).
MAX_FRAMES = 10_000_000
MAX_VIDEO_PIXELS = 8192 * 8192
#: A Franka state of this many values: the arm's joints, then the gripper (one width, or both fingers).
FRANKA_NAMES = {
    7: PANDA_JOINTS,
    8: (*PANDA_JOINTS, "gripper"),
    9: (*PANDA_JOINTS, "panda_finger_joint1", "panda_finger_joint2"),
}
_JOINT_STATE_COLUMNS = ("observation.state", "observation.joint_state", "observation.joints", "state")
_EE_COLUMNS = (
    "observation.ee_pose",
    "observation.eef_pose",
    "observation.end_effector",
    "observation.cartesian_position",
)


def _libraries() -> tuple[ModuleType, ModuleType, ModuleType]:
    """pyarrow, pyarrow.parquet and av, or a GuiderVizError telling which extra to install."""
    try:
        import av
        import pyarrow
        import pyarrow.parquet as parquet
    except ImportError:
        raise GuiderVizError("LeRobot datasets need pyarrow and PyAV: pip install 'guider-viz[lerobot]'") from None
    return pyarrow, parquet, av


def dataset_root(path: str | Path) -> Path | None:
    """The dataset folder of an episode path ``DATASET/episode_NNNNNN``, or None when ``path`` is not one."""
    path = Path(path)
    if _EPISODE_NAME.match(path.name) and (path.parent / INFO).is_file() and not path.exists():
        return path.parent
    return None


def is_dataset(folder: str | Path) -> bool:
    return (Path(folder) / INFO).is_file()


def episode_path(root: Path, index: int) -> Path:
    return root / f"episode_{index:06d}"


@dataclass(frozen=True)
class LeRobotColumns:
    """Which columns give the robot's state (None: detect)."""

    joint_state: str | None = None  # a list column of joint positions
    joint_names: tuple[str, ...] | None = None  # one name per value of joint_state
    end_effector: str | None = None  # a list column [x, y, z, qx, qy, qz, qw] in the robot base frame

    @classmethod
    def for_dataset(cls, root: Path) -> "LeRobotColumns":
        """The ``[lerobot]`` table of ``guider-viz.toml`` in the dataset folder (all detected when absent)."""
        path = root / CONFIG_FILE_NAME
        if not path.is_file():
            return cls()
        table = read_toml(path).get("lerobot", {})
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: [lerobot] must be a table")
        unknown = sorted(set(table) - {"joint_state", "joint_names", "end_effector"})
        if unknown:
            raise ConfigError(
                f"{path}: [lerobot] knows joint_state, joint_names, end_effector; not {', '.join(unknown)}"
            )
        names = table.get("joint_names")
        if names is not None and not (isinstance(names, list) and all(isinstance(n, str) for n in names)):
            raise ConfigError(f"{path}: [lerobot] joint_names must be a list of strings")
        return cls(table.get("joint_state"), tuple(names) if names is not None else None, table.get("end_effector"))


@dataclass(frozen=True)
class Episode:
    """Where one episode's frames and videos are: its data file (and row span for v3.0), each video file and the
    episode's first timestamp in it."""

    index: int
    length: int
    tasks: tuple[str, ...]
    data_file: Path
    videos: dict[str, tuple[Path, float]] = field(default_factory=dict)


class LeRobotDataset:
    """The metadata of a LeRobot dataset folder: version, fps, features, episodes."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.info_path = self.root / INFO
        try:
            self.info = json.loads(self.info_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise RecordingError(self.root, "no meta/info.json: not a LeRobot dataset (v2.1 or v3.0)") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RecordingError(self.info_path, f"cannot read the dataset's info: {exc}") from None
        if not isinstance(self.info, dict):
            raise RecordingError(self.info_path, "not a JSON object")
        self.version = str(self.info.get("codebase_version", ""))
        if self.version not in VERSIONS:
            raise RecordingError(
                self.info_path, f"codebase_version {self.version!r} is not supported ({', '.join(VERSIONS)})"
            )
        try:
            self.fps = float(self.info["fps"])
            self.features: dict[str, dict[str, Any]] = dict(self.info["features"])
            self.data_path = str(self.info["data_path"])
            self.video_path = self.info.get("video_path")
            self.chunks_size = int(self.info.get("chunks_size", 1000))
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordingError(
                self.info_path, f"lacks or mistypes {exc}: fps, features and data_path are required"
            ) from None
        if not self.fps > 0:
            raise RecordingError(self.info_path, f"fps must be > 0, not {self.fps}")
        self.warnings: list[str] = []

    @cached_property
    def video_keys(self) -> tuple[str, ...]:
        return tuple(k for k, f in self.features.items() if isinstance(f, dict) and f.get("dtype") == "video")

    @cached_property
    def episodes(self) -> dict[int, Episode]:
        """Every episode the metadata lists (v2.1: meta/episodes.jsonl, else the data files; v3.0: meta/episodes/)."""
        return self._episodes_v3() if self.version == "v3.0" else self._episodes_v2()

    def _episodes_v2(self) -> dict[int, Episode]:
        listing = self.root / "meta" / "episodes.jsonl"
        rows: list[dict[str, Any]] = []
        if listing.is_file():
            for n, line in enumerate(listing.read_text(encoding="utf-8", errors="replace").splitlines()):
                if not line.strip():
                    continue
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:
                    self.warnings.append(
                        f"{listing}: line {n + 1} is not JSON (a truncated file?); its episode is left out"
                    )
        else:
            self.warnings.append(f"{listing}: missing; episodes are taken from the data files")
            for path in sorted((self.root / "data").glob("chunk-*/episode_*.parquet")):
                rows.append({"episode_index": int(path.stem.split("_")[-1])})
        out = {}
        for row in rows:
            try:
                index = int(row["episode_index"])
                chunk = index // self.chunks_size
                data = self.root / self.data_path.format(episode_chunk=chunk, episode_index=index)
                videos = (
                    {
                        key: (
                            self.root
                            / str(self.video_path).format(episode_chunk=chunk, video_key=key, episode_index=index),
                            0.0,
                        )
                        for key in self.video_keys
                    }
                    if self.video_path
                    else {}
                )
                tasks = tuple(str(t) for t in row.get("tasks") or [])
                out[index] = Episode(index, int(row.get("length") or 0), tasks, data, videos)
            except (KeyError, TypeError, ValueError, AttributeError) as exc:
                self.warnings.append(
                    f"{listing}: an entry lacks or mistypes {exc} (or info.json's path templates do); it is left out"
                )
        return out

    def _episodes_v3(self) -> dict[int, Episode]:
        _, parquet, _ = _libraries()
        out = {}
        files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise RecordingError(self.root, "meta/episodes/ holds no parquet files: the episodes are unknown")
        for path in files:
            try:
                table = parquet.read_table(path).to_pylist()
            except Exception as exc:  # pyarrow raises ArrowInvalid, OSError, ... for a damaged file
                self.warnings.append(f"{path}: cannot be read ({exc}); its episodes are left out")
                continue
            for row in table:
                try:
                    index = int(row["episode_index"])
                    data = self.root / self.data_path.format(
                        chunk_index=row["data/chunk_index"], file_index=row["data/file_index"]
                    )
                    videos = {
                        key: (
                            self.root
                            / str(self.video_path).format(
                                video_key=key,
                                chunk_index=row[f"videos/{key}/chunk_index"],
                                file_index=row[f"videos/{key}/file_index"],
                            ),
                            float(row[f"videos/{key}/from_timestamp"]),
                        )
                        for key in self.video_keys
                    }
                except (KeyError, TypeError, ValueError) as exc:
                    self.warnings.append(f"{path}: an episode lacks {exc}; it is left out")
                    continue
                out[index] = Episode(
                    index, int(row.get("length") or 0), tuple(str(t) for t in row.get("tasks") or []), data, videos
                )
        return out

    @cached_property
    def fingerprint_seed(self) -> bytes:
        return self.info_path.read_bytes()


def find_episodes(root: str | Path) -> list[Path]:
    """The episode paths of the dataset at ``root`` (empty when its metadata cannot be read)."""
    try:
        dataset = LeRobotDataset(root)
        return [episode_path(Path(root), i) for i in sorted(dataset.episodes)]
    except GuiderVizError:
        return []


def episode_fingerprint(path: Path) -> str:
    """A content hash of one episode: the dataset's info, the episode's index, its data file's size and ends."""
    from guider_viz.recording.recording import content_fingerprint

    root = dataset_root(path)
    if root is None:
        raise RecordingError(path, "not an episode of a LeRobot dataset")
    dataset = LeRobotDataset(root)
    episode = dataset.episodes.get(_index(path))
    if episode is None:
        raise RecordingError(path, f"the dataset lists no episode {_index(path)}")
    digest = hashlib.sha256(dataset.fingerprint_seed + str(episode.index).encode())
    digest.update(content_fingerprint(episode.data_file).encode() if episode.data_file.is_file() else b"missing")
    return digest.hexdigest()[:32]


def _index(path: Path) -> int:
    match = _EPISODE_NAME.match(Path(path).name)
    if match is None:
        raise RecordingError(path, "not an episode path (DATASET/episode_NNNNNN)")
    return int(match.group(1))


class _Video:
    """Frames of one mp4 by timestamp: decoding runs forward from the last frame, seeking only to go back or far
    ahead."""

    def __init__(self, av: ModuleType, path: Path, period_s: float) -> None:
        self.path = path
        self.period_s = period_s
        self._lock = threading.Lock()
        try:
            self._container = av.open(str(path))
            self._stream = self._container.streams.video[0]
        except (av.error.FFmpegError, IndexError, OSError) as exc:
            raise RecordingError(path, f"cannot open the video: {exc}") from None
        self._av = av
        self._frames: Iterator[Any] | None = None
        self._last: tuple[float, np.ndarray] | None = None

    def close(self) -> None:
        self._container.close()

    def _restart(self, t_s: float) -> Iterator[Any]:
        """Decoding from the keyframe before ``t_s - 1 s``: the frames from there on."""
        target = int(max(t_s - 1.0, 0.0) / float(self._stream.time_base)) if self._stream.time_base else 0
        self._container.seek(target, stream=self._stream, backward=True, any_frame=False)
        self._last = None
        return self._container.decode(self._stream)

    def frame(self, t_s: float) -> np.ndarray:
        """The RGB frame shown at ``t_s`` seconds (the first whose time is within half a period of it)."""
        with self._lock:
            try:
                if (
                    self._frames is None
                    or self._last is None
                    or t_s < self._last[0] - 1e-6
                    or t_s > self._last[0] + 2.0
                ):
                    self._frames = self._restart(t_s)
                if self._last is not None and abs(self._last[0] - t_s) < self.period_s / 2:
                    return self._last[1]
                for frame in self._frames:
                    if frame.width * frame.height > MAX_VIDEO_PIXELS:
                        raise RecordingError(
                            self.path, f"frames of {frame.width}x{frame.height} are larger than we decode"
                        )
                    when = float(frame.pts * frame.time_base) if frame.pts is not None else float(frame.time)
                    self._last = (when, frame.to_ndarray(format="rgb24"))
                    if when >= t_s - self.period_s / 2:
                        return self._last[1]
            except self._av.error.FFmpegError as exc:
                self._frames = None
                raise RecordingError(self.path, f"cannot decode the frame at {t_s:.3f} s: {exc}") from None
            self._frames = None
            raise RecordingError(self.path, f"the video ends before {t_s:.3f} s (a truncated file?)")


class LeRobotEpisodeSource(MessageSource):
    """One episode of a LeRobot dataset as a message source of synthesised ROS 2 messages (see the module)."""

    format_name = "LeRobot dataset"

    def __init__(self, path: str | Path) -> None:
        pyarrow, parquet, av = _libraries()
        root = dataset_root(path)
        if root is None:
            raise RecordingError(path, "not an episode of a LeRobot dataset (DATASET/episode_NNNNNN)")
        self.dataset = LeRobotDataset(root)
        self.columns = LeRobotColumns.for_dataset(root)
        index = _index(Path(path))
        episode = self.dataset.episodes.get(index)
        if episode is None:
            raise RecordingError(path, f"the dataset lists no episode {index} ({len(self.dataset.episodes)} episodes)")
        self.episode = episode
        super().__init__(episode.data_file)
        self.path = Path(path)
        self.warnings.extend(self.dataset.warnings)
        self.layout_version = self.dataset.version
        self._messages: dict[int, list[bytes]] = {}
        self._videos: dict[int, tuple[_Video, float]] = {}  # channel -> video, the episode's start in it (s)
        self._index: dict[int, ChannelIndex] = {}
        table = self._episode_table(pyarrow, parquet)
        self.times_ns = self._timestamps(table)
        self._add_channels(table, av)
        self.start_time_ns = int(self.times_ns[0]) if len(self.times_ns) else 0
        self.end_time_ns = int(self.times_ns[-1]) if len(self.times_ns) else 0

    # -- reading the episode's rows ------------------------------------------------------------------------------
    def _episode_table(self, pyarrow: ModuleType, parquet: ModuleType) -> Any:
        data = self.episode.data_file
        try:
            table = parquet.read_table(data)
        except FileNotFoundError:
            raise RecordingError(data, "missing: the episode's data file is not there") from None
        except Exception as exc:  # ArrowInvalid for a truncated or foreign file
            raise RecordingError(data, f"cannot read the episode's data (truncated or not parquet?): {exc}") from None
        if "episode_index" in table.column_names:
            mask = pyarrow.compute.equal(table["episode_index"], self.episode.index)
            table = table.filter(mask)
        if table.num_rows == 0:
            raise RecordingError(data, f"holds no rows of episode {self.episode.index}")
        if table.num_rows > MAX_FRAMES:
            raise RecordingError(
                data, f"episode {self.episode.index} has {table.num_rows} frames, more than {MAX_FRAMES}"
            )
        return table

    def _timestamps(self, table: Any) -> np.ndarray:
        if "timestamp" in table.column_names:
            seconds = np.asarray(table["timestamp"].to_numpy(zero_copy_only=False), dtype=np.float64)
        else:
            self.warn("no timestamp column: frame times are frame_index / fps")
            frames = (
                table["frame_index"].to_numpy() if "frame_index" in table.column_names else np.arange(table.num_rows)
            )
            seconds = np.asarray(frames, dtype=np.float64) / self.dataset.fps
        if not np.isfinite(seconds).all() or (seconds < 0).any():
            raise RecordingError(
                self.episode.data_file, f"episode {self.episode.index} has timestamps that are not finite and >= 0"
            )
        self.seconds = seconds
        return np.round(seconds * 1e6).astype(np.int64) * 1000  # float32 seconds: to the microsecond

    def _vectors(self, table: Any, column: str) -> np.ndarray | None:
        """A list column as an (N, D) float array; None, with a warning, when it is not a fixed-size list of numbers."""
        values = table[column]
        kind = str(values.type)
        if not (kind.startswith(("list<", "fixed_size_list<", "large_list<")) and any(n in kind for n in _NUMERIC)):
            self.warn(f"column {column} is {kind}, not a list of numbers: it is not read")
            return None
        rows = values.to_pylist()
        widths = {len(r) if r is not None else -1 for r in rows}
        if len(widths) != 1 or -1 in widths:
            self.warn(f"column {column} has rows of different lengths or missing rows: it is not read")
            return None
        return np.asarray(rows, dtype=np.float64).reshape(len(rows), -1)

    # -- channels ---------------------------------------------------------------------------------------------------
    def _channel(self, topic: str, type_name: str, payloads: list[bytes] | None, count: int) -> int:
        """A channel whose ``count`` messages are at the first ``count`` frame times (``payloads``, or video frames)."""
        channel_id = len(self.channels) + 1
        self.channels[channel_id] = ChannelInfo(
            channel_id, topic, type_name, "ros2msg", messages.schema_text(type_name).encode(), "cdr", {}
        )
        self._index[channel_id] = ChannelIndex(
            self.times_ns[:count].copy(), np.zeros(count, np.int64), np.arange(count, dtype=np.int64)
        )
        if payloads is not None:
            self._messages[channel_id] = payloads
        return channel_id

    def _joint_names(self, column: str, width: int) -> tuple[str, ...] | None:
        if self.columns.joint_names is not None:
            if len(self.columns.joint_names) != width:
                raise ConfigError(
                    f"{self.dataset.root / CONFIG_FILE_NAME}: [lerobot] joint_names has "
                    f"{len(self.columns.joint_names)} names, {column} has {width} values"
                )
            return self.columns.joint_names
        if width in FRANKA_NAMES:
            return FRANKA_NAMES[width]
        names = self.dataset.features.get(column, {}).get("names")
        names = names.get("motors") if isinstance(names, dict) else names
        if isinstance(names, list) and len(names) == width and all(isinstance(n, str) for n in names):
            return tuple(names)
        self.warn(f"{column} has {width} values and no names: name them under [lerobot] joint_names")
        return None

    def _pick(self, table: Any, configured: str | None, common: tuple[str, ...], what: str) -> str | None:
        if configured is not None:
            if configured not in table.column_names:
                raise RecordingError(
                    self.episode.data_file,
                    f"[lerobot] {what} names column {configured!r}, which is not among {', '.join(table.column_names)}",
                )
            return configured
        return next((c for c in common if c in table.column_names), None)

    def _add_channels(self, table: Any, av: ModuleType) -> None:
        types = messages.types()
        stamps = [messages.ns_to_stamp(int(t)) for t in self.times_ns]
        joint_column = self._pick(table, self.columns.joint_state, _JOINT_STATE_COLUMNS, "joint_state")
        joints = self._vectors(table, joint_column) if joint_column else None
        names = self._joint_names(joint_column, joints.shape[1]) if joint_column and joints is not None else None
        if joints is not None and names is not None:
            empty = np.zeros(0)
            self._channel(
                "/lerobot/joint_states",
                messages.JOINT_STATE,
                [
                    messages.serialize(
                        types[messages.JOINT_STATE](
                            header=types["std_msgs/msg/Header"](stamp=s, frame_id=""),
                            name=list(names),
                            position=q,
                            velocity=empty,
                            effort=empty,
                        ),
                        messages.JOINT_STATE,
                    )
                    for s, q in zip(stamps, joints)
                ],
                len(stamps),
            )
        ee_column = self._pick(table, self.columns.end_effector, _EE_COLUMNS, "end_effector")
        poses = self._vectors(table, ee_column) if ee_column else None
        if poses is not None and poses.shape[1] == 7:
            self._channel(
                "/lerobot/end_effector",
                messages.POSE_STAMPED,
                [messages.serialize(_pose(types, s, p), messages.POSE_STAMPED) for s, p in zip(stamps, poses)],
                len(stamps),
            )
        elif poses is not None:
            self.warn(f"{ee_column} has {poses.shape[1]} values, not x y z qx qy qz qw: no end-effector poses")
        actions = self._vectors(table, "action") if "action" in table.column_names else None
        if actions is not None:
            array = types["std_msgs/msg/Float64MultiArray"]
            layout = types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
            self._channel(
                "/lerobot/action",
                "std_msgs/msg/Float64MultiArray",
                [messages.serialize(array(layout=layout, data=a), "std_msgs/msg/Float64MultiArray") for a in actions],
                len(stamps),
            )
        tasks = "; ".join(self.episode.tasks)
        if tasks:
            self._channel(
                "/lerobot/task",
                messages.STRING,
                [messages.serialize(types[messages.STRING](data=tasks), messages.STRING)],
                1,
            )
        for key, (path, offset_s) in self.episode.videos.items():
            try:
                video = _Video(av, path, 1.0 / self.dataset.fps)
            except RecordingError as exc:
                self.warn(f"{exc}: the camera {key} is left out")
                continue
            channel_id = self._channel(TOPIC_PREFIX + key.replace(".", "/"), messages.IMAGE, None, len(stamps))
            self._videos[channel_id] = (video, offset_s)

    # -- MessageSource ------------------------------------------------------------------------------------------------
    def channel_index(self, channel_id: int) -> ChannelIndex:
        return self._index[channel_id]

    def read_message(self, channel_id: int, position: int, limit: int | None = None) -> bytes:
        if channel_id in self._messages:
            data = self._messages[channel_id][position]
        elif limit is not None and limit <= _HEADER_BYTES:  # a header stamp (read_stamps): no need to decode the frame
            t_ns = int(self.times_ns[position])
            data = _CDR_LE + _STAMP.pack(t_ns // 1_000_000_000, t_ns % 1_000_000_000)
        else:
            video, offset_s = self._videos[channel_id]
            rgb = video.frame(offset_s + float(self.seconds[position]))
            data = messages.serialize(
                images.encode_color(int(self.times_ns[position]), "camera", rgb, "rgb8"), messages.IMAGE
            )
        return data if limit is None else data[:limit]

    def close(self) -> None:
        for video, _ in self._videos.values():
            video.close()


def _pose(types: Any, stamp: Any, p: np.ndarray) -> Any:
    header = types["std_msgs/msg/Header"](stamp=stamp, frame_id="")
    point = types["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2])
    q = types["geometry_msgs/msg/Quaternion"](x=p[3], y=p[4], z=p[5], w=p[6])
    return types[messages.POSE_STAMPED](
        header=header, pose=types["geometry_msgs/msg/Pose"](position=point, orientation=q)
    )
