"""Write ROS 2 recordings: a rosbag2 folder (metadata.yaml + .mcap) or a bare .mcap.

Files carry the standard ``ros2msg`` schemas and CDR messages in zstd or lz4
chunks with a full summary, so ``ros2 bag``, Foxglove and the mcap CLI open them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from mcap.writer import CompressionType, Writer
from ruamel.yaml import YAML

from guider_viz import __version__
from guider_viz.geometry import matrix_to_quaternion
from guider_viz.recording import images, messages
from guider_viz.types import CameraIntrinsics, StampedTransform

_QOS_VOLATILE = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 2147483647\n"
    "    nsec: 4294967295\n  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n  liveliness: 1\n"
    "  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  avoid_ros_namespace_conventions: false"
)
#: /tf_static is latched (transient local), as tf2 publishes it.
_QOS_LATCHED = _QOS_VOLATILE.replace("durability: 2", "durability: 1")


@dataclass
class _TopicStats:
    type_name: str
    channel_id: int
    qos: str
    count: int = 0


class RecordingWriter:
    """Writes messages to one MCAP file, optionally inside a rosbag2 folder.

    ``path`` ending in ``.mcap`` writes a bare file; any other path becomes a
    rosbag2 folder holding ``<name>_0.mcap`` and ``metadata.yaml``. Use as a
    context manager; log times are the header stamps unless given.
    """

    def __init__(self, path: str | Path, compression: str = "zstd", chunk_size: int = 1 << 20) -> None:
        self.path = Path(path)
        if self.path.suffix == ".mcap":
            self.mcap_path = self.path
            self._bag_folder: Path | None = None
        else:
            self.path.mkdir(parents=True, exist_ok=True)
            self.mcap_path = self.path / f"{self.path.name}_0.mcap"
            self._bag_folder = self.path
        self.mcap_path.parent.mkdir(parents=True, exist_ok=True)
        codec = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in codec:
            raise ValueError(f"compression must be one of {sorted(codec)}, not {compression!r}")
        self._compression = compression
        self._stream = open(self.mcap_path, "wb")
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=codec[compression])
        self._writer.start(profile="ros2", library=f"guider-viz {__version__}")
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _TopicStats] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- generic ----------------------------------------------------------------
    def write(self, topic: str, type_name: str, message: Any, log_time_ns: int) -> None:
        """Serialize and write one message of a built-in type on ``topic``."""
        self.write_serialized(topic, type_name, messages.serialize(message, type_name), log_time_ns)

    def declare_topic(self, topic: str, type_name: str, schema: str | None = None) -> None:
        """Register ``topic`` (also when no message follows); ``schema`` is the type's ``ros2msg`` text,
        needed for types that are not built in."""
        stats = self._topics.get(topic)
        if stats is not None:
            if stats.type_name != type_name:
                raise ValueError(f"topic {topic} already carries {stats.type_name}, not {type_name}")
            return
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            text = schema if schema is not None else messages.schema_text(type_name)
            schema_id = self._writer.register_schema(name=type_name, encoding="ros2msg", data=text.encode())
            self._schemas[type_name] = schema_id
        qos = _QOS_LATCHED if topic == "/tf_static" else _QOS_VOLATILE
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=schema_id, metadata={"offered_qos_profiles": qos}
        )
        self._topics[topic] = _TopicStats(type_name, channel_id, qos)

    def write_serialized(
        self, topic: str, type_name: str, data: bytes, log_time_ns: int, schema: str | None = None
    ) -> None:
        """Write one CDR-serialized message on ``topic`` (declared on first use, see :meth:`declare_topic`)."""
        self.declare_topic(topic, type_name, schema)
        stats = self._topics[topic]
        self._writer.add_message(
            channel_id=stats.channel_id,
            log_time=int(log_time_ns),
            publish_time=int(log_time_ns),
            data=data,
            sequence=stats.count,
        )
        stats.count += 1
        self._start_ns = log_time_ns if self._start_ns is None else min(self._start_ns, log_time_ns)
        self._end_ns = log_time_ns if self._end_ns is None else max(self._end_ns, log_time_ns)

    # -- typed helpers ------------------------------------------------------------
    def write_color(self, topic: str, t_ns: int, frame_id: str, rgb: np.ndarray, encoding: str = "rgb8") -> None:
        """A colour frame as a raw Image, or as a CompressedImage when ``encoding`` is jpeg/png."""
        if encoding in ("jpeg", "png"):
            msg = images.encode_compressed_color(t_ns, frame_id, rgb, encoding)
            self.write(topic, messages.COMPRESSED_IMAGE, msg, t_ns)
        else:
            self.write(topic, messages.IMAGE, images.encode_color(t_ns, frame_id, rgb, encoding), t_ns)

    def write_depth(self, topic: str, t_ns: int, frame_id: str, depth: np.ndarray, encoding: str = "16UC1") -> None:
        """A depth frame: uint16 millimetres as 16UC1 as they are, float metres as 16UC1/32FC1,
        or ``compressedDepth`` (PNG) when ``encoding`` is ``"compressedDepth"``."""
        if encoding == "compressedDepth":
            depth_m = depth.astype(np.float32) * 0.001 if depth.dtype == np.uint16 else depth
            self.write(topic, messages.COMPRESSED_IMAGE, images.encode_compressed_depth(t_ns, frame_id, depth_m), t_ns)
        elif depth.dtype == np.uint16 and encoding == "16UC1":
            self.write(topic, messages.IMAGE, images.encode_depth_mm(t_ns, frame_id, depth), t_ns)
        else:
            self.write(topic, messages.IMAGE, images.encode_depth(t_ns, frame_id, depth, encoding), t_ns)

    def write_camera_info(self, topic: str, t_ns: int, frame_id: str, intrinsics: CameraIntrinsics) -> None:
        """A sensor_msgs/CameraInfo with a distortion-free pinhole model."""
        CameraInfo = messages.types()[messages.CAMERA_INFO]
        RegionOfInterest = messages.types()["sensor_msgs/msg/RegionOfInterest"]
        K = intrinsics.K
        P = np.zeros((3, 4))
        P[:, :3] = K
        msg = CameraInfo(
            header=messages.make_header(t_ns, frame_id),
            height=intrinsics.height,
            width=intrinsics.width,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=K.reshape(-1),
            r=np.eye(3).reshape(-1),
            p=P.reshape(-1),
            binning_x=0,
            binning_y=0,
            roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )
        self.write(topic, messages.CAMERA_INFO, msg, t_ns)

    def write_joint_state(
        self, topic: str, t_ns: int, names: Sequence[str], positions: np.ndarray, velocities: np.ndarray | None = None
    ) -> None:
        """A sensor_msgs/JointState (efforts left empty)."""
        JointStateMsg = messages.types()[messages.JOINT_STATE]
        msg = JointStateMsg(
            header=messages.make_header(t_ns, ""),
            name=list(names),
            position=np.asarray(positions, dtype=np.float64),
            velocity=np.asarray(velocities if velocities is not None else [], dtype=np.float64),
            effort=np.zeros(0, dtype=np.float64),
        )
        self.write(topic, messages.JOINT_STATE, msg, t_ns)

    def write_transforms(self, topic: str, t_ns: int, transforms: Sequence[StampedTransform]) -> None:
        """A tf2_msgs/TFMessage (use topic ``/tf_static`` for static transforms)."""
        types = messages.types()
        entries = []
        for tf in transforms:
            q = matrix_to_quaternion(tf.T_parent_child[:3, :3])
            t = tf.T_parent_child[:3, 3]
            entries.append(
                types["geometry_msgs/msg/TransformStamped"](
                    header=messages.make_header(tf.stamp_ns, tf.parent),
                    child_frame_id=tf.child,
                    transform=types["geometry_msgs/msg/Transform"](
                        translation=types["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
                        rotation=types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                    ),
                )
            )
        self.write(topic, messages.TF_MESSAGE, types[messages.TF_MESSAGE](transforms=entries), t_ns)

    def write_joy(self, topic: str, t_ns: int, axes: Sequence[float], buttons: Sequence[int]) -> None:
        """A sensor_msgs/Joy."""
        Joy = messages.types()[messages.JOY]
        msg = Joy(
            header=messages.make_header(t_ns, "joy"),
            axes=np.asarray(axes, dtype=np.float32),
            buttons=np.asarray(buttons, dtype=np.int32),
        )
        self.write(topic, messages.JOY, msg, t_ns)

    def write_string(self, topic: str, t_ns: int, text: str) -> None:
        """A std_msgs/String (e.g. /robot_description)."""
        self.write(topic, messages.STRING, messages.types()[messages.STRING](data=text), t_ns)

    # -- closing -------------------------------------------------------------------
    def close(self) -> None:
        """Finish the MCAP (summary, statistics) and write metadata.yaml for a rosbag2 folder."""
        if self._stream.closed:
            return
        self._writer.finish()
        self._stream.close()
        if self._bag_folder is not None:
            self._write_metadata(self._bag_folder)

    def _write_metadata(self, folder: Path) -> None:
        start = self._start_ns or 0
        duration = (self._end_ns or 0) - start
        total = sum(s.count for s in self._topics.values())
        topics = [
            {
                "topic_metadata": {
                    "name": name,
                    "type": s.type_name,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": s.qos,
                },
                "message_count": s.count,
            }
            for name, s in self._topics.items()
        ]
        info = {
            "rosbag2_bagfile_information": {
                "version": 5,
                "storage_identifier": "mcap",
                "duration": {"nanoseconds": duration},
                "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": total,
                "topics_with_message_count": topics,
                "compression_format": "",
                "compression_mode": "",
                "relative_file_paths": [self.mcap_path.name],
                "files": [
                    {
                        "path": self.mcap_path.name,
                        "starting_time": {"nanoseconds_since_epoch": start},
                        "duration": {"nanoseconds": duration},
                        "message_count": total,
                    }
                ],
            }
        }
        yaml = YAML()
        yaml.default_flow_style = False
        with open(folder / "metadata.yaml", "w") as f:
            yaml.dump(info, f)
