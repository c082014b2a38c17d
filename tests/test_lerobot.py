"""LeRobot datasets (v2.1 and v3.0), written here with pyarrow and PyAV, open as recordings: one per episode with
its state, action, videos by timestamp and task; `info`, labelling and the trial browser take them; bad input is
a clear error or a partial load."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from guider_viz.annotations import LabelStore, RecordingLabels, StepLabels, Target
from guider_viz.cli import main
from guider_viz.errors import ConfigError, RecordingError
from guider_viz.recording import find_recordings, is_recording, open_recording
from guider_viz.recording.lerobot import LeRobotDataset
from guider_viz.recording.streams import PANDA_JOINTS
from guider_viz.web.app import create_app

from lerobot_datasets import CAMERAS, FPS, LENGTHS, TASKS, grey, state, write_v21, write_v30, write_video

WRITERS = {"v2.1": write_v21, "v3.0": write_v30}


@pytest.fixture(scope="module", params=sorted(WRITERS))
def dataset(request, tmp_path_factory) -> Path:
    return WRITERS[request.param](tmp_path_factory.mktemp("lerobot") / f"franka_{request.param}")


@pytest.fixture
def copy(dataset: Path, tmp_path: Path) -> Path:
    """A copy of the dataset a test may damage."""
    return Path(shutil.copytree(dataset, tmp_path / dataset.name))


def test_each_episode_is_a_recording(dataset: Path) -> None:
    episodes = find_recordings(dataset.parent)
    assert episodes == [dataset / "episode_000000", dataset / "episode_000001"]
    assert all(is_recording(e) and not e.exists() for e in episodes)
    fingerprints = set()
    for e, path in enumerate(episodes):
        with open_recording(path) as rec:
            assert rec.format_name == "LeRobot dataset" and rec.warnings == [w for w in rec.warnings if "LeRobot" in w]
            fingerprints.add(rec.fingerprint)
            joints = rec.joint_states
            assert joints.names == (*PANDA_JOINTS, "gripper")  # detected: Franka 7 + gripper
            assert np.allclose(joints.positions, [state(e, i) for i in range(LENGTHS[e])], atol=1e-6)
            assert joints.times_ns.tolist() == [i * 10**9 // FPS for i in range(LENGTHS[e])]
            assert rec.duration_s == pytest.approx((LENGTHS[e] - 1) / FPS)
            assert rec.profile.topic("color") == "/lerobot/observation/images/wrist"  # the wrist camera of two
            assert len(rec.color) == LENGTHS[e]
            for i in (0, LENGTHS[e] // 2, LENGTHS[e] - 1, 1):  # forwards, then back
                frame = rec.color.frame(i)
                assert frame.rgb.shape == (48, 64, 3) and abs(float(frame.rgb.mean()) - grey(e, i)) < 3
            topics = {t.topic: t for t in rec.topics()}
            assert topics["/lerobot/action"].count == LENGTHS[e]
            assert {"/lerobot/observation/images/" + c.split(".")[-1] for c in CAMERAS} <= set(topics)
            task = rec._log_time_stream(rec._by_topic["/lerobot/task"]).readable()[1][0].data
            assert task == TASKS[e]
            missing = " ".join(rec.profile.missing_for_replay())
            assert "LeRobot dataset holds no depth, so perception (F_static) is unavailable" in missing
            with pytest.raises(RecordingError, match="no depth topic"):
                rec.rgbd_at(0)
    assert len(fingerprints) == 2


def test_info_lists_the_episodes(dataset: Path, capsys) -> None:
    assert main(["info", str(dataset)]) == 0
    out = capsys.readouterr().out
    assert out.count("recording: ") == 2 and "/lerobot/joint_states" in out and "holds no depth" in out
    assert main(["info", str(dataset / "episode_000001")]) == 0
    assert capsys.readouterr().out.count("recording: ") == 1


def test_episodes_are_labelled_and_exported_like_any_recording(dataset: Path, tmp_path: Path, capsys) -> None:
    episode = dataset / "episode_000001"
    with open_recording(episode) as rec:
        fingerprint = rec.fingerprint
    db = tmp_path / "labels.sqlite"
    labels = RecordingLabels(
        fingerprint,
        str(episode),
        "drawer",
        "1",
        (StepLabels(0, "handle", 100_000_000, 700_000_000, Target((0.5, 0.0, 0.2), None, "drawer")),),
    )
    with LabelStore(db) as store:
        store.merge([labels], "test")
    assert main(["labels", "show", str(episode), "--db", str(db)]) == 0
    assert "handle" in capsys.readouterr().out
    out = tmp_path / "events.json"
    assert main(["labels", "export", str(episode), "--db", str(db), "--events", "--out", str(out)]) == 0
    assert main(["labels", "import", str(out), "--db", str(tmp_path / "again.sqlite")]) == 0
    with LabelStore(tmp_path / "again.sqlite") as again:
        assert again.recording(fingerprint).steps == labels.steps


def test_the_trial_browser_lists_and_labels_episodes(dataset: Path, tmp_path: Path) -> None:
    app = create_app(dataset.parent, tmp_path / "labels.sqlite", token=None, dashboard_url="http://127.0.0.1:8080")
    with TestClient(app, base_url="http://127.0.0.1", client=("127.0.0.1", 50000)) as client:
        listed = {r["name"]: r for r in client.get("/api/recordings").json()}
        assert set(listed) == {"episode_000000", "episode_000001"}
        assert all(r["error"] is None for r in listed.values())
        rid = listed["episode_000000"]["id"]
        added = client.post(f"/api/recordings/{rid}/steps", json={"trigger_ns": "200000000", "name": "tea bag"})
        assert added.status_code == 201, added.text
        detail = client.get(f"/api/recordings/{rid}").json()
        assert [s["labels"]["name"] for s in detail["steps"]] == ["tea bag"]
        thumbnail = client.get(f"/api/recordings/{rid}/steps/0/thumbnails/trigger")
        assert thumbnail.status_code == 200 and thumbnail.content[:2] == b"\xff\xd8"


def test_columns_are_configured_in_the_datasets_toml(copy: Path) -> None:
    names = [f"j{k}" for k in range(8)]
    (copy / "guider-viz.toml").write_text(
        f'[lerobot]\njoint_state = "action"\njoint_names = {names[:7]!r}\n'.replace("'", '"')
    )
    with open_recording(copy / "episode_000000") as rec:
        assert rec.joint_states.names == tuple(names[:7])
        assert np.allclose(rec.joint_states.positions[3], state(0, 3)[:7], atol=1e-6)
    (copy / "guider-viz.toml").write_text('[lerobot]\njoint_state = "observation.velocity"\n')
    with pytest.raises(RecordingError, match="'observation.velocity', which is not among"):
        open_recording(copy / "episode_000000")
    (copy / "guider-viz.toml").write_text('[lerobot]\njoint_state = "action"\njoint_names = ["a", "b"]\n')
    with pytest.raises(ConfigError, match="joint_names has 2 names, action has 7 values"):
        open_recording(copy / "episode_000000")


# -- bad input ------------------------------------------------------------------------------------------------------


def test_missing_or_broken_meta_is_a_clear_error(copy: Path, capsys) -> None:
    info = copy / "meta" / "info.json"
    info.write_text('{"codebase_version": "v1.6", "fps": 10}')
    with pytest.raises(RecordingError, match="codebase_version 'v1.6' is not supported"):
        LeRobotDataset(copy)
    info.write_text("{not json")
    with pytest.raises(RecordingError, match="cannot read the dataset's info"):
        LeRobotDataset(copy)
    info.unlink()
    with pytest.raises(RecordingError, match="no meta/info.json: not a LeRobot dataset"):
        LeRobotDataset(copy)
    assert main(["info", str(copy)]) == 2
    assert "no recordings found" in capsys.readouterr().err


def _truncate(path: Path, keep: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def test_a_truncated_parquet_fails_its_episode_only(copy: Path, capsys) -> None:
    episode = 1
    data = LeRobotDataset(copy).episodes[episode].data_file
    _truncate(data, 0.6)
    with pytest.raises(RecordingError, match="cannot read the episode's data") as info:
        open_recording(copy / f"episode_{episode:06d}")
    assert str(data) in str(info.value)
    if data != LeRobotDataset(copy).episodes[0].data_file:  # v2.1: the other episode still opens
        with open_recording(copy / "episode_000000") as rec:
            assert len(rec.joint_states) == LENGTHS[0]
    assert main(["info", str(copy)]) in (0, 2)
    assert "cannot read the episode's data" in capsys.readouterr().out


def test_a_truncated_video_leaves_the_rest(copy: Path) -> None:
    (path, _) = LeRobotDataset(copy).episodes[0].videos[CAMERAS[0]]
    _truncate(path, 0.5)  # the mp4's index (moov) is at its end: the file no longer opens
    with open_recording(copy / "episode_000000") as rec:
        assert len(rec.joint_states) == LENGTHS[0]  # the frames' other columns load
        problems = " ".join(rec.warnings)
        assert (
            f"{path}: cannot open the video" in problems
            and "the camera observation.images.wrist is left out" in problems
        )
        assert rec.profile.topic("color") == "/lerobot/observation/images/front"  # the other camera
        assert [abs(float(rec.color.frame(i).rgb.mean()) - grey(0, i, 1)) < 3 for i in range(LENGTHS[0])] == [
            True
        ] * LENGTHS[0]


def _decodable_frames(path: Path) -> int:
    import av

    count = 0
    try:
        with av.open(str(path)) as container:
            for _ in container.decode(container.streams.video[0]):
                count += 1
    except av.error.FFmpegError:
        pass
    return count


def _cut_mid_episode(path: Path) -> None:
    """Cut ``path`` where PyAV still decodes some, not all, of episode 0's frames (where depends on the encoder)."""
    full = path.read_bytes()
    for keep in np.arange(0.5, 1.0, 0.01):
        path.write_bytes(full[: int(len(full) * keep)])
        if 0 < _decodable_frames(path) < LENGTHS[0]:
            return
    raise AssertionError(f"no cut of {path} leaves part of episode 0")


def test_a_video_cut_short_gives_its_first_frames(copy: Path) -> None:
    (path, offset_s) = LeRobotDataset(copy).episodes[0].videos[CAMERAS[0]]
    write_video(path, (0, 1) if "file-" in path.name else (0,), 0, faststart=True)  # v3.0: both episodes in one file
    _cut_mid_episode(path)
    with open_recording(copy / "episode_000000") as rec:
        assert rec.profile.topic("color") == "/lerobot/observation/images/wrist"
        decoded = []
        for i in range(LENGTHS[0]):
            try:
                decoded.append(abs(float(rec.color.frame(i).rgb.mean()) - grey(0, i)) < 3)
            except RecordingError as exc:
                assert str(path) in str(exc) and ("truncated" in str(exc) or "cannot decode" in str(exc))
                break
        assert 0 < len(decoded) < LENGTHS[0] and all(decoded)


def test_a_column_of_the_wrong_type_is_left_out_with_a_warning(copy: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = LeRobotDataset(copy).episodes[0].data_file
    table = pq.read_table(data)
    column = table.column_names.index("observation.state")
    as_text = pa.array([str(v) for v in table["observation.state"].to_pylist()])
    pq.write_table(table.set_column(column, "observation.state", as_text), data)
    with open_recording(copy / "episode_000000") as rec:
        assert rec.profile.topic("joint_states") is None
        assert any("observation.state is string, not a list of numbers" in w for w in rec.warnings)
        assert len(rec.color) == LENGTHS[0]  # the videos still load


def test_episodes_are_evaluated_with_a_goal_file(dataset: Path, tmp_path: Path) -> None:
    """Goal sets need no perception: candidates from the goal file, the TCP from the episode's joint states (FK)."""
    goals = tmp_path / "goals.json"
    goals.write_text(
        '{"units": "m", "goals": [{"id": 1, "name": "cup", "position": [0.5, -0.1, 0.03]},'
        ' {"id": 2, "name": "box", "position": [0.5, 0.1, 0.03]}]}'
    )
    labels = tmp_path / "labels.json"
    labels.write_text(
        '{"trajectories": {"episode_000000": {"steps": [{"name": "reach", "start_s": 0.1, "grasp_s": 1.0,'
        ' "target": 1}]}}}'
    )
    out = tmp_path / "report"
    assert (
        main(
            [
                "evaluate",
                str(dataset),
                "--goals",
                str(goals),
                "--labels",
                str(labels),
                "--estimator",
                "guider",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    rows = (out / "steps.csv").read_text().splitlines()[1:]
    assert [r.split(",")[0] for r in rows] == ["episode_000000", "episode_000001"]
    scored = rows[0].split(",")
    assert scored[2] == "reach" and scored[-1] == "ok" and scored[9] == "0.900"  # human time t_g - t_s


def test_an_end_effector_column_gives_poses(copy: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = LeRobotDataset(copy).episodes[0].data_file
    table = pq.read_table(data)
    poses = [[0.4 + 0.01 * i, -0.1, 0.3, 0.0, 0.0, 0.0, 1.0] for i in range(table.num_rows)]
    pq.write_table(table.append_column("observation.ee_pose", pa.array(poses, pa.list_(pa.float32()))), data)
    with open_recording(copy / "episode_000000") as rec:
        assert rec.profile.topic("end_effector") == "/lerobot/end_effector"
        ee = rec.end_effector
        first = [i for i, e in enumerate(pq.read_table(data)["episode_index"].to_pylist()) if e == 0]
        assert np.allclose(ee.T_base_ee[:, :3, 3], np.array(poses)[first, :3], atol=1e-6)
        assert np.allclose(ee.T_base_ee[0, :3, :3], np.eye(3))


def test_an_episode_exports_to_mcap(dataset: Path, tmp_path: Path) -> None:
    """Without labelled steps the export is the episode itself as ROS 2 messages, for Foxglove."""
    from collections import Counter

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = tmp_path / "episode.mcap"
    assert (
        main(["export", str(dataset / "episode_000001"), "--out", str(out), "--db", str(tmp_path / "none.sqlite")]) == 0
    )
    counts, greys = Counter(), []
    with open(out, "rb") as f:
        for _, channel, _, message in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            counts[channel.topic] += 1
            if channel.topic == "/lerobot/observation/images/wrist":
                greys.append(float(np.frombuffer(bytes(message.data), np.uint8).mean()))
    assert counts["/lerobot/joint_states"] == counts["/lerobot/action"] == LENGTHS[1]
    assert np.allclose(greys, [grey(1, i) for i in range(LENGTHS[1])], atol=3)


def test_missing_libraries_are_a_clear_error(dataset: Path, monkeypatch) -> None:
    import builtins

    from guider_viz.errors import GuiderVizError

    real_import = builtins.__import__

    def without_av(name, *args, **kwargs):
        if name in ("av", "pyarrow"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", without_av)
    with pytest.raises(GuiderVizError, match=r"pip install 'guider-viz\[lerobot\]'"):
        open_recording(dataset / "episode_000000")


def test_a_labelled_episode_exports_its_labels_without_a_replay(dataset: Path, tmp_path: Path, capsys) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    episode = dataset / "episode_000000"
    with open_recording(episode) as rec:
        fingerprint = rec.fingerprint
    db = tmp_path / "labels.sqlite"
    with LabelStore(db) as store:
        store.merge(
            [
                RecordingLabels(
                    fingerprint, str(episode), None, None, (StepLabels(0, "reach", 200_000_000, 900_000_000),)
                )
            ],
            "test",
        )
    out = tmp_path / "episode.mcap"
    assert main(["export", str(episode), "--out", str(out), "--db", str(db)]) == 0
    assert "no step replayed (no aligned depth topic" in capsys.readouterr().err
    with open(out, "rb") as f:
        events = [
            (m.log_time, {kv.key: kv.value for kv in e.metadata}["name"])
            for _, c, m, e in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["/guider/events"]
            )
        ]
    assert events == [(200_000_000, "trigger"), (900_000_000, "first_grasp")]
