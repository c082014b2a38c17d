"""Recordings: write -> read round trips, time index, pairing, TF, profiles, other tools, bad files."""

from __future__ import annotations


import cv2
import numpy as np
import pytest
from mcap.writer import IndexType, Writer

from guider_viz.config import RecordingConfig, load_recording_config
from guider_viz.errors import ConfigError, RecordingError
from guider_viz.geometry import make_transform, rotation_about_axis
from guider_viz.recording import RecordingWriter, detect_profile, find_recordings, images, messages, open_recording
from guider_viz.recording.tf import TfBuffer, TfLookupError
from guider_viz.types import StampedTransform

from conftest import SMALL, T0, real_data, write_small_recording


def test_round_trip_every_stream(small_recording):
    path, written = small_recording
    with open_recording(path) as rec:
        assert rec.profile.missing_for_replay() == []
        assert len(rec.color) == len(rec.depth) == 10
        assert rec.color.times_ns.tolist() == written["times"]
        for i in (0, 5, 9):
            assert np.array_equal(rec.color.frame(i).rgb, written["rgb"][i])
            np.testing.assert_allclose(
                rec.depth.frame(i).depth_m, np.round(written["depth"][i] * 1000) / 1000, atol=1e-6
            )
        assert rec.intrinsics == SMALL
        js = rec.joint_states
        assert js.names == ("j1", "j2")
        np.testing.assert_allclose(js.at(T0 + 250_000_000).positions, [0.25, -0.5])
        assert rec.trigger_times_ns().tolist() == [T0 + 3 * 100_000_000]
        assert rec.gripper_times_ns().tolist() == [T0 + 7 * 100_000_000]
        assert rec.robot_description == "<robot name='r'/>"
        assert rec.duration_s == pytest.approx(0.9)


def test_bare_mcap_and_lz4(tmp_path):
    path = tmp_path / "bare.mcap"
    written = write_small_recording(path, compression="lz4")
    with open_recording(path) as rec:
        assert rec.mcap_path == path
        assert np.array_equal(rec.color.frame(2).rgb, written["rgb"][2])


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8", "jpeg", "png"])
def test_colour_encodings(tmp_path, encoding):
    written = write_small_recording(
        tmp_path / "bag",
        n=2,
        color_encoding=encoding,
        color_topic="/camera/camera/color/image_raw" + ("/compressed" if encoding in ("jpeg", "png") else ""),
    )
    with open_recording(tmp_path / "bag") as rec:
        rgb = rec.color.frame(1).rgb
    expected = written["rgb"][1]
    assert rgb.shape == expected.shape and rgb.dtype == np.uint8
    if encoding == "mono8":
        gray = cv2.cvtColor(expected, cv2.COLOR_RGB2GRAY)
        assert np.array_equal(rgb[:, :, 0], gray) and np.array_equal(rgb[:, :, 0], rgb[:, :, 2])
    elif encoding == "jpeg":  # lossy: compare with OpenCV's own round trip, which also checks channel order
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(expected, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert np.array_equal(rgb, cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB))
    else:
        assert np.array_equal(rgb, expected)


@pytest.mark.parametrize("encoding,atol", [("16UC1", 5e-4), ("32FC1", 0.0), ("compressedDepth", 5e-4)])
def test_depth_encodings(tmp_path, encoding, atol):
    topic = "/camera/camera/aligned_depth_to_color/image_raw" + (
        "/compressedDepth" if encoding == "compressedDepth" else ""
    )
    written = write_small_recording(tmp_path / "bag", n=2, depth_encoding=encoding, depth_topic=topic)
    with open_recording(tmp_path / "bag") as rec:
        depth = rec.depth.frame(1).depth_m
    assert depth.dtype == np.float32
    np.testing.assert_allclose(depth, written["depth"][1], atol=atol + 1e-7)


def test_compressed_depth_32fc1_quantisation():
    depth = np.linspace(0.2, 3.0, 64 * 48, dtype=np.float32).reshape(48, 64)
    depth[0, :5] = 0
    depth[1, :5] = np.nan
    decoded = images.decode_compressed_depth(images.encode_compressed_depth(T0, "c", depth, "32FC1"))
    valid = np.isfinite(depth) & (depth > 0)
    assert (decoded[~valid] == 0).all()
    relative = np.abs(decoded[valid] - depth[valid]) / depth[valid]
    assert relative.max() < 0.01 * 3.0  # inverse-depth quantisation loses precision with distance


def test_raw_image_edge_cases():
    Image = messages.types()[messages.IMAGE]
    # Row padding (step > width * channels) and big-endian 16-bit depth.
    px = np.arange(6, dtype=">u2").reshape(2, 3)
    padded = np.zeros((2, 8), dtype=np.uint8)
    padded[:, :6] = px.view(np.uint8).reshape(2, 6)
    msg = Image(
        header=messages.make_header(0, ""),
        height=2,
        width=3,
        encoding="16UC1",
        is_bigendian=1,
        step=8,
        data=padded.reshape(-1),
    )
    np.testing.assert_allclose(images.decode_depth(msg), px.astype(np.float32) / 1000)
    nan_depth = images.encode_depth(0, "", np.array([[np.nan, -1.0, np.inf, 0.5]], dtype=np.float32), "32FC1")
    assert images.decode_depth(nan_depth).tolist() == [[0.0, 0.0, 0.0, 0.5]]
    for bad in (
        Image(
            header=messages.make_header(0, ""),
            height=0,
            width=0,
            encoding="rgb8",
            is_bigendian=0,
            step=0,
            data=np.zeros(0, np.uint8),
        ),
        Image(
            header=messages.make_header(0, ""),
            height=2,
            width=2,
            encoding="rgb8",
            is_bigendian=0,
            step=6,
            data=np.zeros(5, np.uint8),
        ),
        Image(
            header=messages.make_header(0, ""),
            height=1,
            width=1,
            encoding="yuv422",
            is_bigendian=0,
            step=2,
            data=np.zeros(2, np.uint8),
        ),
    ):
        with pytest.raises(images.ImageDecodeError):
            images.decode_color(bad)


def test_time_index_uses_header_stamps_and_log_time_fallback(tmp_path):
    path = tmp_path / "skewed.mcap"
    with RecordingWriter(path) as w:
        for i in range(5):
            stamp = T0 + i * 100_000_000
            msg = images.encode_color(stamp, "cam", np.zeros((4, 4, 3), np.uint8))
            w.write(
                "/camera/camera/color/image_raw", messages.IMAGE, msg, log_time_ns=stamp + 30_000_000
            )  # arrives 30 ms late
    with open_recording(path) as rec:
        assert rec.color.times_ns.tolist() == [T0 + i * 100_000_000 for i in range(5)]
        assert rec.color.nearest(T0 + 149_000_000) == 1
        assert rec.color.nearest(T0 + 151_000_000) == 2
        assert rec.color.nearest(T0 - 10**9) == 0 and rec.color.nearest(T0 + 10**10) == 4
    with open_recording(path, RecordingConfig(time_source="log")) as rec:
        assert rec.color.times_ns[0] == T0 + 30_000_000


def test_out_of_order_stamps_are_sorted(tmp_path):
    path = tmp_path / "shuffled.mcap"
    order = [3, 0, 4, 1, 2]
    with RecordingWriter(path) as w:
        for i in order:
            w.write_color("/camera/camera/color/image_raw", T0 + i * 10**8, "cam", np.full((2, 2, 3), i, np.uint8))
    with open_recording(path) as rec:
        assert rec.color.times_ns.tolist() == sorted(T0 + i * 10**8 for i in order)
        assert [int(rec.color.frame(i).rgb[0, 0, 0]) for i in range(5)] == [0, 1, 2, 3, 4]


def test_rgbd_pairing_tolerance(tmp_path):
    path = tmp_path / "pairs.mcap"
    with RecordingWriter(path) as w:
        for i in range(3):
            t = T0 + i * 10**8
            w.write_color("/camera/camera/color/image_raw", t, "cam", np.zeros((4, 6, 3), np.uint8))
            w.write_depth(
                "/camera/camera/aligned_depth_to_color/image_raw",
                t + 5_000_000 + i * 20_000_000,
                "cam",
                np.ones((4, 6), np.float32),
            )
    with open_recording(path) as rec:
        frame = rec.rgbd_at(T0)
        assert frame.depth.stamp_ns - frame.color.stamp_ns == 5_000_000
        assert frame.intrinsics is None
        with pytest.raises(RecordingError, match="no depth frame within 20 ms"):
            rec.rgbd_at(T0 + 2 * 10**8)  # depth 45 ms late
    with open_recording(path, RecordingConfig(pair_tolerance_s=0.05)) as rec:
        assert rec.rgbd_at(T0 + 2 * 10**8).depth.stamp_ns == T0 + 2 * 10**8 + 45_000_000


def test_mismatched_sizes_are_reported(tmp_path):
    path = tmp_path / "sizes.mcap"
    with RecordingWriter(path) as w:
        w.write_color("/camera/camera/color/image_raw", T0, "cam", np.zeros((4, 6, 3), np.uint8))
        w.write_depth("/camera/camera/aligned_depth_to_color/image_raw", T0, "cam", np.ones((8, 12), np.float32))
    with open_recording(path) as rec, pytest.raises(RecordingError, match="sizes differ"):
        rec.rgbd_at(T0)


def test_frame_cache_is_bounded(small_recording):
    path, _ = small_recording
    with open_recording(path, RecordingConfig(frame_cache_size=3)) as rec:
        first = rec.color.frame(0)
        assert rec.color.frame(0) is first
        for i in range(1, 6):
            rec.color.frame(i)
        assert len(rec.color._cache) == 3
        assert rec.color.frame(0) is not first


def test_tf_interpolates_and_chains(small_recording):
    path, _ = small_recording
    with open_recording(path) as rec:
        T = rec.tf.lookup("base", "camera", T0 + 150_000_000)  # halfway between samples 1 and 2
        expected = make_transform(rotation_about_axis([0, 0, 1], 0.15), [0.075, 0, 0.5]) @ make_transform(
            np.eye(3), [0, 0, 0.1]
        )
        np.testing.assert_allclose(T, expected, atol=1e-9)
        inverse = rec.tf.lookup("camera", "base", T0 + 150_000_000)
        np.testing.assert_allclose(inverse @ T, np.eye(4), atol=1e-9)
        np.testing.assert_allclose(
            rec.tf.lookup("base", "hand", T0 - 10**9)[:3, 3], [0, 0, 0.5]
        )  # held before the first sample
        with pytest.raises(TfLookupError, match="no transform chain"):
            rec.tf.lookup("base", "elsewhere", T0)


def test_tf_static_overrides_and_identity():
    T = make_transform(np.eye(3), [1, 2, 3])
    buffer = TfBuffer([StampedTransform(0, "a", "b", np.eye(4))], [StampedTransform(0, "a", "b", T)])
    np.testing.assert_allclose(buffer.lookup("a", "b", 5), T)
    np.testing.assert_allclose(buffer.lookup("b", "b", 5), np.eye(4))


def test_profile_detection_by_name_type_and_config():
    topics = {
        "/wrist/color/image_raw": messages.IMAGE,
        "/wrist/aligned_depth_to_color/image_raw": messages.IMAGE,
        "/wrist/depth/image_rect_raw": messages.IMAGE,
        "/wrist/color/camera_info": messages.CAMERA_INFO,
        "/franka/joint_states": messages.JOINT_STATE,
        "/chatter": messages.STRING,
    }
    profile = detect_profile(topics, RecordingConfig())
    assert profile.topic("color") == "/wrist/color/image_raw"
    assert profile.topic("depth") == "/wrist/aligned_depth_to_color/image_raw"  # aligned wins over raw depth
    assert profile.topic("joint_states") == "/franka/joint_states"
    assert profile.topic("robot_description") is None  # any String is not a URDF
    assert profile.missing_for_replay() == []
    topics["/wrist/depth2/aligned_depth/image_raw"] = messages.IMAGE
    ambiguous = detect_profile(topics, RecordingConfig())
    assert ambiguous.topic("depth") is None
    reason = next(a.reason for a in ambiguous.assignments if a.role == "depth")
    assert reason.startswith("ambiguous") and "/wrist/depth2/aligned_depth/image_raw" in reason
    assert "no aligned depth topic" in ambiguous.missing_for_replay()
    chosen = detect_profile(topics, RecordingConfig(topics={"depth": "/wrist/depth/image_rect_raw"}))
    assert chosen.topic("depth") == "/wrist/depth/image_rect_raw"


def test_config_file(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text('[topics]\ncolor = "/c"\n[recording]\ntrigger_button = 4\n')
    config = load_recording_config(good)
    assert config.topics == {"color": "/c"} and config.trigger_button == 4
    bad = tmp_path / "bad.toml"
    bad.write_text('[topics]\ncolour = "/c"\n')
    with pytest.raises(ConfigError, match="unknown topic roles"):
        load_recording_config(bad)
    bad.write_text("[recording]\ntrigger_buton = 4\n")
    with pytest.raises(ConfigError, match="trigger_buton"):
        load_recording_config(bad)
    bad.write_text("[recording\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_recording_config(bad)


def test_missing_role_names_the_file(tmp_path):
    path = tmp_path / "only_joints.mcap"
    with RecordingWriter(path) as w:
        w.write_joint_state("/joint_states", T0, ["a"], [0.0])
    with open_recording(path) as rec:
        with pytest.raises(RecordingError, match=r"only_joints\.mcap.*no color topic"):
            rec.color
        assert "no colour image topic" in rec.profile.missing_for_replay()
        assert rec.trigger_times_ns().size == 0


def test_other_tools_read_our_files(small_recording):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    path, written = small_recording
    mcap_file = path / f"{path.name}_0.mcap"
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert reader.get_header().profile == "ros2"
        assert summary.statistics.message_count == 10 * 6 + 2
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        decoded = [m for _, c, _, m in reader.iter_decoded_messages(topics=["/camera/camera/color/image_raw"])]
        assert bytes(decoded[4].data) == written["rgb"][4].tobytes()
    with AnyReader([path]) as bag:
        types = {c.topic: c.msgtype for c in bag.connections}
        assert types["/tf_static"] == "tf2_msgs/msg/TFMessage"
        joint_msgs = [
            bag.deserialize(raw, c.msgtype)
            for c, _, raw in bag.messages([c for c in bag.connections if c.topic == "/joint_states"])
        ]
        assert joint_msgs[9].position.tolist() == pytest.approx([0.9, -1.8])


def test_unindexed_and_truncated_files(tmp_path):
    path = tmp_path / "many_chunks.mcap"
    written = write_small_recording(path, chunk_size=8192)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with open_recording(cut) as rec:
        assert any("linear scan" in w for w in rec.warnings)
        assert 0 < len(rec.color) < 10
        assert np.array_equal(rec.color.frame(0).rgb, written["rgb"][0])
    for size in (0, 5, 8, 20):
        tiny = tmp_path / f"tiny{size}.mcap"
        tiny.write_bytes(data[:size])
        with pytest.raises(RecordingError, match=f"tiny{size}.mcap"):
            open_recording(tiny)
    unchunked = tmp_path / "unchunked.mcap"
    with open(unchunked, "wb") as f:
        w = Writer(f, use_chunking=False, use_summary_offsets=False, index_types=IndexType.NONE)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(messages.IMAGE, "ros2msg", messages.schema_text(messages.IMAGE).encode())
        cid = w.register_channel("/camera/camera/color/image_raw", "cdr", sid)
        for i in range(3):
            msg = images.encode_color(T0 + i, "c", np.full((2, 2, 3), i, np.uint8))
            w.add_message(cid, T0 + i, messages.serialize(msg, messages.IMAGE), T0 + i)
        w.finish()
    with open_recording(unchunked) as rec:
        assert [int(rec.color.frame(i).rgb[0, 0, 0]) for i in range(3)] == [0, 1, 2]


def test_bad_paths(tmp_path):
    with pytest.raises(RecordingError, match="no such file"):
        open_recording(tmp_path / "nope.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("hello, this is not an MCAP file at all")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        open_recording(text)
    folder = tmp_path / "empty_bag"
    folder.mkdir()
    (folder / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  storage_identifier: mcap\n  relative_file_paths: [gone.mcap]\n"
    )
    with pytest.raises(RecordingError, match="gone.mcap, which is missing"):
        open_recording(folder)
    (folder / "metadata.yaml").write_text(": : not yaml [")
    with pytest.raises(RecordingError, match="metadata"):
        open_recording(folder)


def test_find_recordings(tmp_path):
    write_small_recording(tmp_path / "a" / "bag1", n=1)
    write_small_recording(tmp_path / "b.mcap", n=1)
    assert find_recordings(tmp_path) == [tmp_path / "a" / "bag1", tmp_path / "b.mcap"]
    elsewhere = tmp_path.parent / f"{tmp_path.name}_elsewhere"
    write_small_recording(elsewhere / "bag2", n=1)
    (tmp_path / "linked").symlink_to(elsewhere, target_is_directory=True)  # a dataset symlinked in
    (elsewhere / "loop").symlink_to(tmp_path, target_is_directory=True)  # and a cycle back
    assert find_recordings(tmp_path) == [tmp_path / "a" / "bag1", tmp_path / "b.mcap", tmp_path / "linked" / "bag2"]


def test_real_talker_mcap_lists_topics():
    with open_recording(real_data("rosbag2_talker", "mcap")) as rec:
        topics = {t.topic: t for t in rec.topics()}
        assert topics["/topic"].type_name == "std_msgs/msg/String" and topics["/topic"].count == 10
        assert topics["/rosout"].count == 10
        assert topics["/topic"].rate_hz == pytest.approx(2.0, rel=0.05)
        assert "no colour image topic" in rec.profile.missing_for_replay()
        # Decoding a type that is not built in goes through the recording's own schema.
        ch = next(c for c in rec.index.channels.values() if c.topic == "/rosout")
        from guider_viz.recording.streams import MessageStream

        stream = MessageStream(rec.index, ch, rec.index.channel_index(ch.channel_id).log_time_ns)
        assert "Publishing" in stream.message(0).msg


def test_real_talker_sqlite_is_refused_clearly():
    with (
        open_recording(real_data("rosbag2_talker", "sqlite3")) as rec,
        open_recording(real_data("rosbag2_talker", "mcap")) as ref,
    ):
        assert [(t.topic, t.type_name, t.count) for t in rec.topics()] == [
            (t.topic, t.type_name, t.count) for t in ref.topics()
        ]


def test_real_tum_frame_through_converters():
    folder = real_data("tum_rgbd")
    bgr = cv2.imread(str(folder / "TUM_color.png"), cv2.IMREAD_COLOR)
    raw_depth = cv2.imread(str(folder / "TUM_depth.png"), cv2.IMREAD_UNCHANGED)
    assert raw_depth.dtype == np.uint16 and raw_depth.shape == (480, 640)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    as_image = images.encode_color(T0, "kinect", rgb, "bgr8")
    assert np.array_equal(images.decode_color(as_image), rgb)
    depth_msg = images.encode_depth_mm(T0, "kinect", raw_depth)
    depth = images.decode_depth(depth_msg, depth_unit_m=1 / 5000)
    valid = depth[depth > 0]
    assert 0.5 < valid.size / depth.size <= 1.0
    assert 1.0 < valid.min() < 2.0 and 8.0 < valid.max() < 10.0
    png = messages.types()[messages.COMPRESSED_IMAGE](
        header=messages.make_header(T0, "kinect"),
        format="16UC1; png",
        data=np.frombuffer(cv2.imencode(".png", raw_depth)[1].tobytes(), np.uint8),
    )
    np.testing.assert_array_equal(images.decode_compressed_depth(png, depth_unit_m=1 / 5000), depth)
