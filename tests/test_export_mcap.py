"""`guider-viz export REC --out OUT.mcap`: the file reads back with the mcap library and with rosbags, keeps the
original topics message for message, every new topic decodes, and its times are the report's."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from guider_viz.cache import ResultCache
from guider_viz.cli import main
from guider_viz.evaluation import EvaluationConfig
from guider_viz.export.to_mcap import CANDIDATES_TOPIC, EVENTS_TOPIC, belief_topic
from guider_viz.export.trial import collect_trial
from guider_viz.intent import ESTIMATOR_NAMES
from guider_viz.replay import Latency, ReplayConfig

from export_trial import REPLAY, make_trial, report_rows

NS = 1_000_000_000


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("export_mcap")
    recording = make_trial(folder)
    db = folder / "labels.sqlite"
    assert main(["labels", "import-ground-truth", str(recording), "--db", str(db)]) == 0
    out = folder / "out" / "trial.mcap"
    assert main(["export", str(recording), "--out", str(out), "--db", str(db), *REPLAY]) == 0
    config = EvaluationConfig(estimators=ESTIMATOR_NAMES, replay=ReplayConfig(Latency.FIXED, 0.4))
    trial = collect_trial(recording, config, db, ResultCache(folder / "cache", enabled=False))
    yield {"recording": recording, "out": out, "db": db, "folder": folder, "trial": trial}
    trial.close()


def _mcap_messages(path: Path) -> dict[str, list]:
    """topic -> [(schema name, log time, raw bytes, decoded)] through the mcap library's ROS 2 decoder."""
    out = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            out[channel.topic].append((schema.name, message.log_time, message.data, decoded))
    return out


def _meta(event) -> dict[str, str]:
    return {kv.key: kv.value for kv in event.metadata}


def test_original_topics_are_kept_message_for_message(exported) -> None:
    ours, theirs = _mcap_messages(exported["out"]), _mcap_messages(next(exported["recording"].glob("*.mcap")))
    assert set(theirs) <= set(ours)
    for topic, messages in theirs.items():
        assert [(m[0], m[1], m[2]) for m in ours[topic]] == [(m[0], m[1], m[2]) for m in messages], topic


def test_every_message_decodes_with_rosbags(exported) -> None:
    counts: dict[str, int] = defaultdict(int)
    with AnyReader([exported["out"]], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            counts[connection.topic] += 1
    mcap = _mcap_messages(exported["out"])
    assert counts == {topic: len(m) for topic, m in mcap.items()}
    assert types[EVENTS_TOPIC] == "foxglove_msgs/msg/Event"
    assert types[CANDIDATES_TOPIC] == "visualization_msgs/msg/MarkerArray"
    assert types["/guider/overlay/saliency"] == "sensor_msgs/msg/CompressedImage"


def test_belief_series_are_the_traces(exported) -> None:
    mcap = _mcap_messages(exported["out"])
    (step,) = exported["trial"].steps
    assert set(step.replay.traces) == set(ESTIMATOR_NAMES)
    for estimator, trace in step.replay.traces.items():
        assert trace.candidate_ids
        for j, candidate_id in enumerate(trace.candidate_ids):
            series = mcap[belief_topic(estimator, 1, candidate_id)]
            assert [m[0] for m in series[:1]] == ["std_msgs/msg/Float64"]
            assert np.array_equal([m[1] for m in series], trace.times_ns)
            assert np.array_equal([m[3].data for m in series], trace.probabilities[:, j])


def test_candidates_and_overlays_decode(exported) -> None:
    mcap = _mcap_messages(exported["out"])
    (step,) = exported["trial"].steps
    ((_, t, _, array),) = mcap[CANDIDATES_TOPIC]
    assert t == step.replay.frame_ns
    points = {m.id: m for m in array.markers if m.ns == "points"}
    assert set(points) == {c.candidate_id for c in step.replay.candidates}
    for c in step.replay.candidates:
        drawn = np.array([[p.x, p.y, p.z] for p in points[c.candidate_id].points])
        assert drawn.shape[1] == 3 and len(drawn) > 0
        assert np.allclose(drawn.mean(axis=0), c.points_base.mean(axis=0), atol=0.01)
        assert points[c.candidate_id].header.frame_id == "panda_link0"
    spheres = mcap["/guider/belief_markers/guider"]
    assert spheres[0][1] == step.replay.traces["guider"].times_ns[0]
    assert spheres[-1][3].markers[0].action == 3  # cleared at the end of the step
    overlays = [t for t in mcap if t.startswith("/guider/overlay/")]
    assert {"/guider/overlay/saliency", "/guider/overlay/instances", "/guider/overlay/grasp"} <= set(overlays)
    for topic in overlays:
        ((_, t, _, image),) = mcap[topic]
        assert t == step.replay.frame_ns
        decoded = cv2.imdecode(np.frombuffer(bytes(image.data), dtype=np.uint8), cv2.IMREAD_COLOR)
        assert decoded.shape == (240, 320, 3)


def test_event_times_match_the_report(exported) -> None:
    rows = {
        r["estimator"]: r for r in report_rows(exported["recording"], exported["folder"] / "report", exported["db"])
    }
    assert set(rows) == set(ESTIMATOR_NAMES)
    events = defaultdict(list)
    for _, t, _, event in _mcap_messages(exported["out"])[EVENTS_TOPIC]:
        meta = _meta(event)
        start = event.start_time.sec * NS + event.start_time.nanosec
        end = event.end_time.sec * NS + event.end_time.nanosec
        assert t == start
        events[meta["name"]].append((start, end, meta))
    truth = exported["trial"].session.ground_truth.steps[0]
    assert [e[:2] for e in events["trigger"]] == [(truth.trigger_ns, truth.trigger_ns)]
    assert [e[:2] for e in events["first_grasp"]] == [(truth.grasp_ns, truth.grasp_ns)]
    ((t_s, _, _),) = events["evolving_start"]
    assert t_s == truth.trigger_ns + int(0.4 * NS)
    for row in rows.values():
        assert row["human_time_s"] == f"{(truth.grasp_ns - t_s) / NS:.3f}"
    confident = {meta["estimator"]: (start, end, meta) for start, end, meta in events["confident_prediction"]}
    assert set(confident) == {name for name, row in rows.items() if row["tcp_s"]}
    for name, (start, end, meta) in confident.items():
        assert start == t_s
        assert f"{(end - start) / NS:.3f}" == rows[name]["tcp_s"] == meta["tcp_s"]
        assert meta["rtcp_s"] == rows[name]["rtcp_s"] and meta["stability"] == rows[name]["stability"]
    ((_, _, target),) = events["target"]
    assert target["object_name"] == "medicine_pack_2"


def test_bad_exports_are_refused(exported, tmp_path: Path, capsys) -> None:
    recording = exported["recording"]
    assert main(["export", str(recording.parent), "--out", str(tmp_path / "x.mcap")]) == 2
    assert "one recording, not a folder" in capsys.readouterr().err
    assert main(["export", str(recording), "--out", str(tmp_path / "x.txt")]) == 2
    assert "--format mcap or rerun" in capsys.readouterr().err
    source = next(recording.glob("*.mcap"))
    before = source.read_bytes()
    assert main(["export", str(recording), "--out", str(source), "--no-cache"]) == 2
    assert "overwrite its own recording" in capsys.readouterr().err
    assert source.read_bytes() == before
