"""Other labs' recordings: ROS 1 bags (franka_ros, RealSense SDK), rosbag2 sqlite3, `guider-viz import`, bad input."""

from __future__ import annotations

import argparse
import struct
import tomllib
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from guider_viz.config import RecordingConfig, load_recording_config
from guider_viz.errors import GuiderVizError, RecordingError
from guider_viz.geometry import make_transform, matrix_to_quaternion, rotation_about_axis
from guider_viz.recording import RecordingWriter, detect_profile, find_recordings, messages, open_recording
from recording_check import FULL, PARTIAL, read_everything
from guider_viz.recording.cli import register
from guider_viz.recording.convert import import_recording
from guider_viz.recording.decompress import DecompressError, decompress
from guider_viz.recording.streams import PANDA_JOINTS, MessageStream
from guider_viz.types import CameraIntrinsics

from conftest import SMALL, T0, real_data, write_small_recording

# franka_msgs/FrankaState as franka_ros defines it, with what it depends on, as a ROS 1 connection header carries it.
FRANKA_STATE_MSGDEF = """std_msgs/Header header
float64[6] cartesian_collision
float64[6] cartesian_contact
float64[7] q
float64[7] q_d
float64[7] dq
float64[7] dq_d
float64[7] theta
float64[7] dtheta
float64[7] tau_J
float64[7] dtau_J
float64[7] tau_J_d
float64[6] K_F_ext_hat_K
float64[2] elbow
float64[2] elbow_d
float64[7] joint_collision
float64[7] joint_contact
float64[6] O_F_ext_hat_K
float64[7] tau_ext_hat_filtered
float64 m_ee
float64[3] F_x_Cee
float64[9] I_ee
float64 m_load
float64[3] F_x_Cload
float64[9] I_load
float64 m_total
float64[3] F_x_Ctotal
float64[9] I_total
float64[16] O_T_EE
float64[16] O_T_EE_d
float64[16] F_T_EE
float64[16] EE_T_K
float64 time
float64 control_command_success_rate
uint8 ROBOT_MODE_OTHER=0
uint8 ROBOT_MODE_IDLE=1
uint8 ROBOT_MODE_MOVE=2
uint8 ROBOT_MODE_GUIDING=3
uint8 ROBOT_MODE_REFLEX=4
uint8 ROBOT_MODE_USER_STOPPED=5
uint8 ROBOT_MODE_AUTOMATIC_ERROR_RECOVERY=6
uint8 robot_mode
franka_msgs/Errors current_errors
franka_msgs/Errors last_motion_errors

================================================================================
MSG: std_msgs/Header
uint32 seq
time stamp
string frame_id

================================================================================
MSG: franka_msgs/Errors
""" + "".join(
    f"bool {name}\n"
    for name in (
        "joint_position_limits_violation cartesian_position_limits_violation self_collision_avoidance_violation "
        "joint_velocity_violation cartesian_velocity_violation force_control_safety_violation joint_reflex "
        "cartesian_reflex max_goal_pose_deviation_violation max_path_pose_deviation_violation "
        "cartesian_velocity_profile_safety_violation joint_position_motion_generator_start_pose_invalid "
        "joint_motion_generator_position_limits_violation joint_motion_generator_velocity_limits_violation "
        "joint_motion_generator_velocity_discontinuity joint_motion_generator_acceleration_discontinuity "
        "cartesian_position_motion_generator_start_pose_invalid cartesian_motion_generator_elbow_limit_violation "
        "cartesian_motion_generator_velocity_limits_violation cartesian_motion_generator_velocity_discontinuity "
        "cartesian_motion_generator_acceleration_discontinuity cartesian_motion_generator_elbow_sign_inconsistent "
        "cartesian_motion_generator_start_elbow_invalid cartesian_motion_generator_joint_position_limits_violation "
        "cartesian_motion_generator_joint_velocity_limits_violation "
        "cartesian_motion_generator_joint_velocity_discontinuity "
        "cartesian_motion_generator_joint_acceleration_discontinuity cartesian_position_motion_generator_invalid_frame "
        "force_controller_desired_force_tolerance_violation controller_torque_discontinuity "
        "start_elbow_sign_inconsistent "
        "communication_constraints_violation power_limit_violation"
    ).split()
)
FRANKA_TOPIC = "/franka_state_controller/franka_states"
COLOR_TOPIC = "/camera/color/image_raw"
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"


def ros1_typestore():
    """ROS 1 Noetic types plus franka_msgs (from the definition above) and tf2_msgs."""
    store = get_typestore(Stores.ROS1_NOETIC)
    blocks = FRANKA_STATE_MSGDEF.split("=" * 80)
    types = dict(get_types_from_msg(blocks[0], messages.FRANKA_STATE))
    types.update(get_types_from_msg(blocks[2].split("\n", 2)[2], "franka_msgs/msg/Errors"))
    types.update(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", messages.TF_MESSAGE))
    store.register(types)
    return store


def ee_pose(i: int) -> np.ndarray:
    return make_transform(rotation_about_axis([0, 0, 1], 0.1 * i), [0.3 + 0.01 * i, 0.0, 0.5])


def _header(store, t_ns: int, frame_id: str, seq: int = 0):
    Time = store.types["builtin_interfaces/msg/Time"]
    return store.types["std_msgs/msg/Header"](
        seq=seq, stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame_id
    )


def write_ros1_bag(path: Path, n: int = 6, *, compression: str = "none", chunk_threshold: int = 1 << 20) -> dict:
    """A franka_ros-style ROS 1 bag: wrist camera, camera info, FrankaState, Joy and /tf from two publishers."""
    store = ros1_typestore()
    rng = np.random.default_rng(1)
    written = {"rgb": [], "depth_mm": [], "times": [], "q": []}
    types = store.types
    bag = Bag1Writer(path)
    bag.chunk_threshold = chunk_threshold
    if compression != "none":
        bag.set_compression(Bag1Writer.CompressionFormat[compression.upper()])
    with bag:
        conns = {}

        def connection(topic: str, type_name: str, callerid: str | None = None):
            key = (topic, callerid)
            if key not in conns:
                if type_name == messages.FRANKA_STATE:
                    md5 = store.generate_msgdef(type_name)[1]
                    conns[key] = bag.add_connection(
                        topic, type_name, msgdef=FRANKA_STATE_MSGDEF, md5sum=md5, callerid=callerid
                    )
                else:
                    conns[key] = bag.add_connection(topic, type_name, typestore=store, callerid=callerid)
            return conns[key]

        def write(topic: str, type_name: str, msg, t_ns: int, callerid: str | None = None) -> None:
            bag.write(connection(topic, type_name, callerid), t_ns, store.serialize_ros1(msg, type_name))

        Errors = types["franka_msgs/msg/Errors"]
        no_errors = Errors(**{f: False for f, _ in store.fielddefs["franka_msgs/msg/Errors"][1]})
        for i in range(n):
            t = T0 + i * 100_000_000
            rgb = rng.integers(0, 255, (SMALL.height, SMALL.width, 3), dtype=np.uint8)
            depth = rng.integers(300, 900, (SMALL.height, SMALL.width), dtype=np.uint16)
            write(
                COLOR_TOPIC,
                messages.IMAGE,
                types[messages.IMAGE](
                    header=_header(store, t, "camera_color_optical_frame", i),
                    height=SMALL.height,
                    width=SMALL.width,
                    encoding="rgb8",
                    is_bigendian=0,
                    step=SMALL.width * 3,
                    data=rgb.reshape(-1),
                ),
                t,
            )
            write(
                DEPTH_TOPIC,
                messages.IMAGE,
                types[messages.IMAGE](
                    header=_header(store, t, "camera_color_optical_frame", i),
                    height=SMALL.height,
                    width=SMALL.width,
                    encoding="16UC1",
                    is_bigendian=0,
                    step=SMALL.width * 2,
                    data=depth.reshape(-1).view(np.uint8),
                ),
                t,
            )
            K = SMALL.K.reshape(-1)
            write(
                "/camera/color/camera_info",
                messages.CAMERA_INFO,
                types[messages.CAMERA_INFO](
                    header=_header(store, t, "camera_color_optical_frame"),
                    height=SMALL.height,
                    width=SMALL.width,
                    distortion_model="plumb_bob",
                    D=np.zeros(5),
                    K=K,
                    R=np.eye(3).reshape(-1),
                    P=np.zeros(12),
                    binning_x=0,
                    binning_y=0,
                    roi=types["sensor_msgs/msg/RegionOfInterest"](
                        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                    ),
                ),
                t,
            )
            q = np.linspace(-0.5, 0.5, 7) + 0.01 * i
            fields = {
                name: np.zeros(desc[1][1]) if desc[0] == 3 else 0.0
                for name, desc in store.fielddefs[messages.FRANKA_STATE][1]
                if desc[0] in (1, 3)
            }
            fields.update(
                header=_header(store, t, "panda_link0", i),
                q=q,
                O_T_EE=ee_pose(i).reshape(-1, order="F"),
                robot_mode=2,
                current_errors=no_errors,
                last_motion_errors=no_errors,
            )
            write(FRANKA_TOPIC, messages.FRANKA_STATE, types[messages.FRANKA_STATE](**fields), t)
            write(
                "/joy",
                messages.JOY,
                types[messages.JOY](
                    header=_header(store, t, "joy"),
                    axes=np.zeros(2, np.float32),
                    buttons=np.array([1 if i == 2 else 0, 0], np.int32),
                ),
                t,
            )
            TransformStamped = types["geometry_msgs/msg/TransformStamped"]
            tf = TransformStamped(
                header=_header(store, t, "panda_link0"),
                child_frame_id="panda_hand",
                transform=types["geometry_msgs/msg/Transform"](
                    translation=types["geometry_msgs/msg/Vector3"](x=0.1 * i, y=0.0, z=0.5),
                    rotation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                ),
            )
            write(
                "/tf",
                messages.TF_MESSAGE,
                types[messages.TF_MESSAGE](transforms=[tf]),
                t,
                callerid="/state_publisher" if i % 2 else "/other",
            )
            written["rgb"].append(rgb)
            written["depth_mm"].append(depth)
            written["times"].append(t)
            written["q"].append(q)
    return written


# -- ROS 1 bags -----------------------------------------------------------------------------
def test_franka_bag_gives_end_effector_poses_without_fk(tmp_path):
    path = tmp_path / "franka.bag"
    written = write_ros1_bag(path)
    with open_recording(path) as rec:
        assert rec.format_name == "ROS 1 bag" and rec.mcap_path == rec.source_path == path
        assert rec.profile.topic("end_effector") == FRANKA_TOPIC
        assert rec.profile.topic("joint_states") == FRANKA_TOPIC  # no JointState topic: FrankaState.q stands in
        assert rec.profile.missing_for_replay() == []
        ee = rec.end_effector
        assert ee.frame_id == "panda_link0" and ee.times_ns.tolist() == written["times"]
        for i in range(6):
            np.testing.assert_allclose(ee.T_base_ee[i], ee_pose(i), atol=1e-12)
        np.testing.assert_allclose(
            ee.at(T0 + 50_000_000), make_transform(rotation_about_axis([0, 0, 1], 0.05), [0.305, 0, 0.5]), atol=1e-9
        )
        js = rec.joint_states
        assert js.names == PANDA_JOINTS
        np.testing.assert_allclose(js.positions, np.array(written["q"]))
        for i in (0, 5):
            assert np.array_equal(rec.color.frame(i).rgb, written["rgb"][i])
            np.testing.assert_allclose(rec.depth.frame(i).depth_m, written["depth_mm"][i] * np.float32(0.001))
        assert rec.intrinsics == SMALL
        assert rec.trigger_times_ns().tolist() == [T0 + 200_000_000]
        np.testing.assert_allclose(rec.tf.lookup("panda_link0", "panda_hand", T0 + 150_000_000)[:3, 3], [0.15, 0, 0.5])
        assert {t.topic: t.count for t in rec.topics()}["/tf"] == 6  # two publishers, one topic
        assert rec.index.warnings == []
        assert any("FrankaState" in w for w in rec.warnings)
        assert read_everything(path).outcome == FULL


@pytest.mark.parametrize("compression", ["bz2", "lz4"])
def test_compressed_bags(tmp_path, compression):
    path = tmp_path / f"{compression}.bag"
    written = write_ros1_bag(path, compression=compression, chunk_threshold=20_000)
    with open_recording(path) as rec:
        assert len(rec.color) == 6 and rec.index.warnings == []
        assert np.array_equal(rec.color.frame(3).rgb, written["rgb"][3])


def test_unindexed_and_truncated_bags_are_scanned(tmp_path):
    path = tmp_path / "full.bag"
    written = write_ros1_bag(path, chunk_threshold=20_000)
    data = bytearray(path.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = bytes(8)  # what rosbag leaves when recording is killed
    unindexed = tmp_path / "unindexed.bag"
    unindexed.write_bytes(bytes(data))
    with open_recording(unindexed) as rec:
        assert any("not indexed" in w and "unindexed.bag" in w for w in rec.warnings)
        assert len(rec.color) == 6 and np.array_equal(rec.color.frame(5).rgb, written["rgb"][5])
        assert len(rec.end_effector) == 6
    cut = tmp_path / "cut.bag"
    cut.write_bytes(path.read_bytes()[: int(len(data) * 0.6)])
    with open_recording(cut) as rec:
        assert any("linear scan" in w for w in rec.warnings) and any("the rest was skipped" in w for w in rec.warnings)
        assert 0 < len(rec.color) < 6 and np.array_equal(rec.color.frame(0).rgb, written["rgb"][0])
    assert read_everything(cut).outcome == PARTIAL


def test_bag_with_unknown_chunk_compression_loads_the_other_chunks(tmp_path):
    path = tmp_path / "lz4.bag"
    written = write_ros1_bag(path, compression="lz4", chunk_threshold=20_000)
    data = path.read_bytes()
    patched = data.replace(b"compression=lz4", b"compression=xz9", 1)
    path.write_bytes(patched)
    with open_recording(path) as rec:
        assert 0 < len(rec.color) < 6
        assert any("unknown compression 'xz9'" in w and "lz4.bag" in w for w in rec.warnings)
        assert np.array_equal(rec.color.frame(len(rec.color) - 1).rgb, written["rgb"][5])


def test_ros1_type_with_another_layout_than_its_ros2_namesake(tmp_path):
    store = get_typestore(Stores.ROS1_NOETIC)  # ROS 1 visualization_msgs/Marker lacks the texture fields of ROS 2's
    Marker = store.types["visualization_msgs/msg/Marker"]
    types = store.types
    marker = Marker(
        **{
            "header": _header(store, T0, "base"),
            "ns": "targets",
            "id": 7,
            "type": 2,
            "action": 0,
            "pose": types["geometry_msgs/msg/Pose"](
                position=types["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0),
                orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            "scale": types["geometry_msgs/msg/Vector3"](x=0.1, y=0.1, z=0.1),
            "color": types["std_msgs/msg/ColorRGBA"](r=1.0, g=0.0, b=0.0, a=1.0),
            "lifetime": types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
            "frame_locked": False,
            "points": [],
            "colors": [],
            "text": "mug",
            "mesh_resource": "",
            "mesh_use_embedded_materials": False,
        }
    )
    path = tmp_path / "markers.bag"
    with Bag1Writer(path) as bag:
        conn = bag.add_connection("/markers", "visualization_msgs/msg/Marker", typestore=store)
        bag.write(conn, T0, store.serialize_ros1(marker, "visualization_msgs/msg/Marker"))
    with open_recording(path) as rec:
        ch = next(iter(rec.index.channels.values()))
        decoded = MessageStream(rec.index, ch, rec.index.channel_index(ch.channel_id).log_time_ns).message(0)
        assert (decoded.ns, decoded.id, decoded.text, decoded.pose.position.z) == ("targets", 7, "mug", 3.0)
    result = import_recording(path, tmp_path / "markers.mcap", progress=False)
    assert result.messages_written == 1 and result.skipped == {}


def test_bad_bags_fail_clearly(tmp_path):
    old = tmp_path / "old.bag"
    old.write_bytes(b"#ROSBAG V1.2\n" + bytes(100))
    with pytest.raises(RecordingError, match=r"old\.bag.*version 1\.2 is not supported"):
        open_recording(old)
    empty = tmp_path / "empty.bag"
    empty.write_bytes(b"#ROSBAG V2.0\n")
    with pytest.raises(RecordingError, match=r"empty\.bag.*bag header"):
        open_recording(empty)
    notabag = tmp_path / "notes.bag"
    notabag.write_text("hello")
    with pytest.raises(RecordingError, match="not a ROS 1 bag"):
        open_recording(notabag)


def write_realsense_like_bag(path: Path, depth_unit_m: float, n: int = 3) -> list[np.ndarray]:
    """A bag in the RealSense SDK layout: 4 stray bytes after every Image, a Depth Units option, raw depth in units."""
    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    raw_depths = []
    with Bag1Writer(path) as bag:
        conns = {}
        for topic, type_name in [
            ("/device_0/sensor_0/option/Depth Units/value", messages.FLOAT32),
            ("/device_0/sensor_0/Depth_0/image/data", messages.IMAGE),
            ("/device_0/sensor_1/Color_0/image/data", messages.IMAGE),
            ("/device_0/sensor_1/Color_0/info/camera_info", messages.CAMERA_INFO),
            ("/device_0/sensor_0/Depth_0/info/camera_info", messages.CAMERA_INFO),
        ]:
            conns[topic] = bag.add_connection(topic, type_name, typestore=store)
        bag.write(
            conns["/device_0/sensor_0/option/Depth Units/value"],
            1,
            store.serialize_ros1(types[messages.FLOAT32](data=depth_unit_m), messages.FLOAT32),
        )
        for sensor in (0, 1):
            info = types[messages.CAMERA_INFO](
                header=_header(store, 0, ""),
                height=4,
                width=6,
                distortion_model="Brown Conrady",
                D=np.zeros(5),
                K=np.array([5.0 + sensor, 0, 3, 0, 5, 2, 0, 0, 1]),
                R=np.eye(3).reshape(-1),
                P=np.zeros(12),
                binning_x=0,
                binning_y=0,
                roi=types["sensor_msgs/msg/RegionOfInterest"](
                    x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                ),
            )
            topic = f"/device_0/sensor_{sensor}/{'Depth' if sensor == 0 else 'Color'}_0/info/camera_info"
            bag.write(conns[topic], 1, store.serialize_ros1(info, messages.CAMERA_INFO))
        for i in range(n):
            t = 1_000 + i * 33_000_000
            raw = np.full((4, 6), 1000 * (i + 1), np.uint16)
            depth = types[messages.IMAGE](
                header=_header(store, T0 + t, "1"),
                height=4,
                width=6,
                encoding="mono16",
                is_bigendian=0,
                step=12,
                data=raw.reshape(-1).view(np.uint8),
            )
            color = types[messages.IMAGE](
                header=_header(store, T0 + t, "1"),
                height=4,
                width=6,
                encoding="rgb8",
                is_bigendian=0,
                step=18,
                data=np.full(72, i, np.uint8),
            )
            bag.write(
                conns["/device_0/sensor_0/Depth_0/image/data"],
                t,
                bytes(store.serialize_ros1(depth, messages.IMAGE)) + b"\x6f\x12\x83\x3a",
            )
            bag.write(
                conns["/device_0/sensor_1/Color_0/image/data"],
                t + 1_000_000,
                bytes(store.serialize_ros1(color, messages.IMAGE)) + bytes(4),
            )
            raw_depths.append(raw)
    return raw_depths


def test_realsense_layout_quirks_and_depth_units(tmp_path):
    path = tmp_path / "l515.bag"
    raw = write_realsense_like_bag(path, depth_unit_m=0.00025)
    with open_recording(path) as rec:
        assert rec.profile.layout == "realsense"
        assert rec.profile.topic("camera_info") == "/device_0/sensor_1/Color_0/info/camera_info"
        assert rec.intrinsics.fx == 6.0 and rec.depth_unit_m == 0.00025
        np.testing.assert_allclose(rec.depth.frame(1).depth_m, raw[1] * np.float32(0.00025))
        assert int(rec.color.frame(2).rgb[0, 0, 0]) == 2
        assert any("4 bytes after their last field" in w for w in rec.warnings)
        assert any("not aligned to colour" in w for w in rec.warnings)
        assert rec.rgbd_at(int(rec.color.times_ns[0])).depth.depth_m.shape == (
            4,
            6,
        )  # equal sizes: a pair, reported as unaligned
    out = tmp_path / "l515_import"
    import_recording(path, out, progress=False)
    with open_recording(out, load_recording_config(out / "topic_profile.toml")) as rec:
        assert rec.format_name == "MCAP"
        np.testing.assert_allclose(
            rec.depth.frame(1).depth_m, raw[1] * np.float32(0.00025), rtol=1e-6
        )  # written as 32FC1 metres
        assert not any("bytes after their last field" in w for w in rec.warnings)


def test_real_realsense_bag():
    path = real_data("realsense_ros1_bag", "test_rs.bag")
    with open_recording(path) as rec:
        assert rec.profile.layout == "realsense"
        assert (len(rec.depth), len(rec.color)) == (6, 5)
        for stream in (rec.color, rec.depth):
            for i in range(len(stream)):
                frame = stream.frame(i)
                assert (frame.rgb if stream is rec.color else frame.depth_m).shape[:2] == (480, 640)
        assert rec.intrinsics.width == 640 and rec.intrinsics.height == 480
        assert rec.intrinsics.fx == pytest.approx(604.2134, abs=1e-3)
        assert rec.depth_unit_m == 0.001
        depth = rec.depth.frame(0).depth_m
        assert 0.5 < (depth > 0).mean() and 0.1 < np.median(depth[depth > 0]) < 10
        assert any("not aligned to colour" in w for w in rec.warnings)
        assert any("never overlap" in w for w in rec.warnings)  # depth ends before colour starts in this bag
        assert any("4 bytes after their last field" in w for w in rec.warnings)
        with pytest.raises(RecordingError, match="nearest is 1[56][0-9] ms away"):
            rec.rgbd_at(int(rec.color.times_ns[0]))
    with open_recording(path, RecordingConfig(pair_tolerance_s=0.2)) as rec:
        frame = rec.rgbd_at(int(rec.color.times_ns[0]))
        assert frame.color.rgb.shape[:2] == frame.depth.depth_m.shape == (480, 640) and frame.intrinsics is not None


def test_import_real_realsense_bag(tmp_path):
    path = real_data("realsense_ros1_bag", "test_rs.bag")
    out = tmp_path / "rs.mcap"
    result = import_recording(path, out, progress=False)
    assert result.messages_written == 375 and result.skipped == {}
    profile = tomllib.loads(result.profile_path.read_text())
    assert profile["topics"]["color"] == "/device_0/sensor_1/Color_0/image/data"
    assert profile["import"]["layout"] == "realsense" and profile["import"]["depth_unit_m"] == 0.001
    assert any("not aligned" in w for w in profile["import"]["warnings"])
    with open_recording(path) as src, open_recording(out, load_recording_config(result.profile_path)) as rec:
        assert [(t.topic, t.count, t.first_ns) for t in rec.topics()] == [
            (t.topic, t.count, t.first_ns) for t in src.topics()
        ]
        assert rec.intrinsics == src.intrinsics and rec.depth_unit_m == 0.001
        assert rec.color.times_ns.tolist() == src.color.times_ns.tolist()
        assert np.array_equal(rec.color.frame(4).rgb, src.color.frame(4).rgb)
        assert np.array_equal(rec.depth.frame(5).depth_m, src.depth.frame(5).depth_m)


def test_mcap_with_ros1_messages_and_pose_stamped_end_effector(tmp_path):
    from mcap.writer import Writer

    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    path = tmp_path / "ros1.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros1", library="test")
        image_def = store.generate_msgdef(messages.IMAGE)[0]
        pose_def = store.generate_msgdef(messages.POSE_STAMPED)[0]
        image_ch = w.register_channel(
            COLOR_TOPIC, "ros1", w.register_schema("sensor_msgs/Image", "ros1msg", image_def.encode())
        )
        pose_ch = w.register_channel(
            "/panda/ee_pose", "ros1", w.register_schema("geometry_msgs/PoseStamped", "ros1msg", pose_def.encode())
        )
        for i in range(3):
            t = T0 + i * 10**8
            image = types[messages.IMAGE](
                header=_header(store, t, "cam", i),
                height=2,
                width=2,
                encoding="rgb8",
                is_bigendian=0,
                step=6,
                data=np.full(12, i, np.uint8),
            )
            w.add_message(image_ch, t, bytes(store.serialize_ros1(image, messages.IMAGE)), t)
            T = ee_pose(i)
            q = matrix_to_quaternion(T[:3, :3])
            pose = types[messages.POSE_STAMPED](
                header=_header(store, t, "panda_link0", i),
                pose=types["geometry_msgs/msg/Pose"](
                    position=types["geometry_msgs/msg/Point"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                    orientation=types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                ),
            )
            w.add_message(pose_ch, t, bytes(store.serialize_ros1(pose, messages.POSE_STAMPED)), t)
        w.finish()
    with open_recording(path) as rec:
        assert [int(rec.color.frame(i).rgb[0, 0, 0]) for i in range(3)] == [0, 1, 2]
        assert rec.profile.topic("end_effector") == "/panda/ee_pose"
        np.testing.assert_allclose(rec.end_effector.T_base_ee[2], ee_pose(2), atol=1e-9)
        assert rec.end_effector.frame_id == "panda_link0"


# -- rosbag2 sqlite3 ------------------------------------------------------------------------
def test_real_talker_in_both_storages_reads_the_same():
    with (
        open_recording(real_data("rosbag2_talker", "sqlite3")) as db,
        open_recording(real_data("rosbag2_talker", "mcap")) as mc,
    ):
        assert db.format_name == "rosbag2 sqlite3" and db.mcap_path.name == "talker.db3"
        listed = [(t.topic, t.type_name, t.count, t.first_ns, t.last_ns) for t in db.topics()]
        assert listed == [(t.topic, t.type_name, t.count, t.first_ns, t.last_ns) for t in mc.topics()]
        assert ("/parameter_events", "rcl_interfaces/msg/ParameterEvent", 0, 0, 0) in listed
        assert (db.start_ns, db.end_ns) == (mc.start_ns, mc.end_ns)
        strings = []
        for rec in (db, mc):
            ch = next(c for c in rec.index.channels.values() if c.topic == "/topic")
            strings.append(
                [
                    m.data
                    for m in MessageStream(
                        rec.index, ch, rec.index.channel_index(ch.channel_id).log_time_ns
                    ).readable()[1]
                ]
            )
        assert strings[0] == strings[1] and strings[0][0] == "Hello, world! 0"


def test_import_real_sqlite_talker(tmp_path):
    result = import_recording(real_data("rosbag2_talker", "sqlite3", "talker.db3"), tmp_path / "talker", progress=False)
    assert result.messages_written == 20 and result.format_name == "rosbag2 sqlite3"
    with open_recording(real_data("rosbag2_talker", "mcap")) as src, open_recording(tmp_path / "talker") as rec:
        assert [(t.topic, t.count, t.first_ns) for t in rec.topics()] == [
            (t.topic, t.count, t.first_ns) for t in src.topics()
        ]


def test_find_recordings_of_every_format(tmp_path):
    write_small_recording(tmp_path / "a" / "bag1", n=1)
    write_ros1_bag(tmp_path / "b.bag", n=1)
    (tmp_path / "c").mkdir()
    found = find_recordings(tmp_path)
    assert found == [tmp_path / "a" / "bag1", tmp_path / "b.bag"]


# -- import ----------------------------------------------------------------------------------
def test_import_franka_bag_keeps_poses_and_other_tools_read_it(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = tmp_path / "franka.bag"
    written = write_ros1_bag(bag, chunk_threshold=30_000)
    out = tmp_path / "franka_mcap"
    result = import_recording(bag, out, progress=False)
    assert result.skipped == {} and result.messages_written == 6 * 6
    assert result.profile_path == out / "topic_profile.toml"
    with open_recording(out, load_recording_config(result.profile_path)) as rec:
        assert rec.format_name == "MCAP" and rec.index.warnings == []
        np.testing.assert_allclose(rec.end_effector.T_base_ee[3], ee_pose(3), atol=1e-12)
        assert rec.joint_states.names == PANDA_JOINTS
        assert rec.color.times_ns.tolist() == written["times"]
        assert np.array_equal(rec.color.frame(2).rgb, written["rgb"][2])
        assert rec.intrinsics == SMALL
    with open(out / "franka_mcap_0.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert {s.encoding for s in reader.get_summary().schemas.values()} == {"ros2msg"}
        states = [m for _, _, _, m in reader.iter_decoded_messages(topics=[FRANKA_TOPIC])]
        np.testing.assert_allclose(np.reshape(states[4].o_t_ee, (4, 4), order="F"), ee_pose(4), atol=1e-12)


def _cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="guider-viz")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["import", *argv])
    return args.func(args)


def test_import_command(tmp_path, capsys):
    write_small_recording(tmp_path / "src", n=3)
    out = tmp_path / "out.mcap"
    assert _cli(str(tmp_path / "src"), str(out), "--no-progress") == 0
    printed = capsys.readouterr().out
    assert "replay:   ready" in printed and "out.topic_profile.toml" in printed
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "out.mcap",
        "out.topic_profile.toml",
        "src",
    ]  # no staging left
    with pytest.raises(GuiderVizError, match="already exists"):
        _cli(str(tmp_path / "src"), str(out), "--no-progress")
    assert _cli(str(tmp_path / "src"), str(out), "--no-progress", "--force", "--compression", "lz4") == 0
    with open_recording(out, load_recording_config(tmp_path / "out.topic_profile.toml")) as rec:
        assert len(rec.color) == 3 and rec.profile.missing_for_replay() == []
    (tmp_path / "notes").mkdir()
    with pytest.raises(GuiderVizError, match="is not a recording of that kind; not replacing it"):
        _cli(str(tmp_path / "src"), str(tmp_path / "notes"), "--no-progress", "--force")
    with pytest.raises(RecordingError, match="no such file"):
        _cli(str(tmp_path / "missing.bag"), str(tmp_path / "x.mcap"))


# -- profiles --------------------------------------------------------------------------------
def test_end_effector_role_prefers_franka_state_and_ee_named_poses():
    topics = {
        "/equilibrium_pose": messages.POSE_STAMPED,
        "/franka/ee_pose": messages.POSE_STAMPED,
        "/joint_states": messages.JOINT_STATE,
    }
    profile = detect_profile(topics, RecordingConfig())
    assert profile.topic("end_effector") == "/franka/ee_pose" and profile.topic("joint_states") == "/joint_states"
    topics["/panda/state"] = messages.FRANKA_STATE
    profile = detect_profile(topics, RecordingConfig())
    assert profile.topic("end_effector") == "/panda/state" and profile.topic("joint_states") == "/joint_states"
    assert profile.notes == ()


# -- bad input -------------------------------------------------------------------------------
def test_decompression_is_bounded():
    with pytest.raises(DecompressError, match="implausible"):
        decompress("zstd", b"\x28\xb5\x2f\xfd" + bytes(60), 1 << 40)
    import zstandard

    bomb = zstandard.ZstdCompressor().compress(bytes(64 << 20))
    with pytest.raises(DecompressError, match="header says 1000"):
        decompress("zstd", bomb, 1000)  # stops after 1001 bytes instead of inflating 64 MiB
    with pytest.raises(DecompressError, match="unknown compression"):
        decompress("brotli", b"", 0)


def _first_chunk_data_offset(path: Path) -> int:
    """File offset of the first message payload byte inside the first chunk of an uncompressed MCAP."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        chunk = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)[0]
    return chunk.chunk_start_offset + 9 + 8 * 3 + 4 + 4 + 8 + 200


def test_chunk_crc_mismatch_skips_that_chunk(tmp_path):
    path = tmp_path / "crc.mcap"
    written = write_small_recording(path, n=4, chunk_size=4096, compression="none")
    data = bytearray(path.read_bytes())
    data[_first_chunk_data_offset(path)] ^= 0xFF
    path.write_bytes(bytes(data))
    with open_recording(path) as rec:
        assert len(rec.color) == 3
        assert np.array_equal(rec.color.frame(0).rgb, written["rgb"][1])
        assert any("CRC mismatch" in w and "crc.mcap" in w for w in rec.warnings)
        assert any("unreadable and were skipped" in w for w in rec.warnings)


def test_summary_crc_mismatch_rebuilds_the_index(tmp_path):
    path = tmp_path / "summary.mcap"
    written = write_small_recording(path, n=3)
    data = bytearray(path.read_bytes())
    footer = len(data) - 8 - 29
    summary_start = struct.unpack_from("<Q", data, footer + 9)[0]
    at = data.index(b"/camera/camera/color/image_raw", summary_start)
    data[at + 1] ^= 0x20  # the summary's copy of a topic name: /Camera/...
    path.write_bytes(bytes(data))
    with open_recording(path) as rec:
        assert any("fails its CRC" in w for w in rec.warnings)
        assert rec.profile.topic("color") == "/camera/camera/color/image_raw"  # from the data section
        assert np.array_equal(rec.color.frame(2).rgb, written["rgb"][2])


def test_unknown_mcap_chunk_compression(tmp_path):
    path = tmp_path / "odd.mcap"
    write_small_recording(path, n=3, chunk_size=4096)
    data = path.read_bytes()
    path.write_bytes(data.replace(b"zstd", b"zsxd", 1))
    with open_recording(path) as rec:
        rec.topics()
        assert len(rec.color) < 3
        assert any("unknown compression 'zsxd'" in w for w in rec.warnings)


def test_time_going_backwards_and_bad_frames(tmp_path):
    path = tmp_path / "odd.mcap"
    with RecordingWriter(path) as w:
        for i, t in enumerate([T0, T0 + 200, T0 + 100]):
            w.write_color("/camera/camera/color/image_raw", t, "cam", np.full((2, 2, 3), i, np.uint8))
            w.write_depth(
                "/camera/camera/aligned_depth_to_color/image_raw",
                t,
                "cam",
                np.full((2, 2), np.nan if i == 1 else 1.0, np.float32),
                "32FC1",
            )
        Image = messages.types()[messages.IMAGE]
        w.write(
            "/camera/camera/color/image_raw",
            messages.IMAGE,
            Image(
                header=messages.make_header(T0 + 300, "cam"),
                height=0,
                width=0,
                encoding="rgb8",
                is_bigendian=0,
                step=0,
                data=np.zeros(0, np.uint8),
            ),
            T0 + 300,
        )
        zero_k = CameraIntrinsics(2, 2, 0.0, 0.0, 0.0, 0.0)
        w.write_camera_info("/camera/camera/color/camera_info", T0, "cam", zero_k)
    with open_recording(path) as rec:
        assert [int(rec.color.frame(i).rgb[0, 0, 0]) for i in range(3)] == [0, 2, 1]
        assert any("goes backwards 1 times" in w for w in rec.warnings)
        with pytest.raises(RecordingError, match=r"odd\.mcap.*zero-sized image"):
            rec.color.frame(3)
        assert not rec.depth.frame(2).depth_m.any()
        assert any("no valid depth (all zero or NaN)" in w for w in rec.warnings)
        with pytest.raises(RecordingError, match="gives no intrinsics: .*no usable calibration"):
            rec.intrinsics
    assert read_everything(path).outcome == PARTIAL


def test_broken_sqlite_and_metadata(tmp_path):
    db = tmp_path / "broken.db3"
    db.write_bytes(b"SQLite format 3\x00" + bytes(200))
    with pytest.raises(RecordingError, match=r"broken\.db3"):
        open_recording(db)
    folder = tmp_path / "bag"
    folder.mkdir()
    (folder / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n  relative_file_paths: [bag_0.db3]\n"
    )
    with pytest.raises(RecordingError, match="bag_0.db3, which is missing"):
        open_recording(folder)
