"""`guider-viz export REC --format rerun --out OUT.rrd`: the file loads back with Rerun's own reader and holds
the robot, a cloud per RGB-D frame, the candidates, every belief series and the labels at their times."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from guider_viz.cache import ResultCache
from guider_viz.cli import main
from guider_viz.evaluation import EvaluationConfig
from guider_viz.export.to_rerun import belief_entity, candidate_entity
from guider_viz.export.trial import collect_trial
from guider_viz.intent import ESTIMATOR_NAMES
from guider_viz.replay import Latency, ReplayConfig

from export_trial import REPLAY, make_trial


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("export_rerun")
    recording = make_trial(folder)
    out = folder / "trial.rrd"
    assert (
        main(
            [
                "export",
                str(recording),
                "--format",
                "rerun",
                "--out",
                str(out),
                "--db",
                str(folder / "labels.sqlite"),
                *REPLAY,
            ]
        )
        == 0
    )
    config = EvaluationConfig(estimators=ESTIMATOR_NAMES, replay=ReplayConfig(Latency.FIXED, 0.4))
    trial = collect_trial(recording, config, None, ResultCache(folder / "cache", enabled=False))
    rows: dict[str, list] = defaultdict(list)  # entity -> record batches with a time column
    for chunk in RrdReader(out).store().stream():
        rows[chunk.entity_path].append(chunk.to_record_batch())
    yield {"out": out, "trial": trial, "rows": rows}
    trial.close()


def _column(batches: list, name: str) -> list:
    return [v for b in batches if name in b.schema.names for v in b.column(name).to_pylist()]


def _times_ns(batches: list) -> list[int]:
    return [int(np.datetime64(t, "ns").astype(np.int64)) for t in _column(batches, "time")]


def test_robot_cloud_and_candidates_are_there(exported) -> None:
    rows, trial = exported["rows"], exported["trial"]
    assert any(e.startswith("/panda/visual_geometries/panda_link") for e in rows)  # the URDF, by Rerun's loader
    joint_times = _times_ns(rows["/transforms"])
    states = trial.session.recording.joint_states
    assert len(states.names) == 9  # the arm's seven and two fingers
    assert len(joint_times) == len(states.names) * len(states)  # every joint, every sample
    cloud_times = sorted(_times_ns(rows["/cloud"]))  # chunks come in no set order
    assert cloud_times == trial.session.recording.color.times_ns.tolist()  # every frame has its depth here
    positions = _column(rows["/cloud"], "Points3D:positions")
    assert all(0 < len(p) <= 20_000 for p in positions)
    (step,) = trial.steps
    for c in step.replay.candidates:
        batches = rows["/" + candidate_entity(1, c.candidate_id)]
        (points,) = [p for p in _column(batches, "Points3D:positions") if p]
        assert np.allclose(np.array(points), c.points_base, atol=1e-6)
        assert min(_times_ns(batches)) == step.replay.frame_ns
        assert "/" + candidate_entity(1, c.candidate_id) + "/approach" in rows
    assert "/overlays/step_1/saliency" in rows


def test_belief_series_are_the_traces(exported) -> None:
    rows, (step,) = exported["rows"], exported["trial"].steps
    for estimator, trace in step.replay.traces.items():
        for j, candidate_id in enumerate(trace.candidate_ids):
            batches = rows["/" + belief_entity(estimator, 1, candidate_id)]
            series = sorted(zip(_times_ns(batches), (v[0] for v in _column(batches, "Scalars:scalars"))))
            assert [t for t, _ in series] == trace.times_ns.tolist()
            assert np.allclose([p for _, p in series], trace.probabilities[:, j])


def test_labels_are_on_the_timeline(exported) -> None:
    rows, trial = exported["rows"], exported["trial"]
    truth = trial.session.ground_truth.steps[0]
    assert _times_ns(rows["/events/trigger"]) == [truth.trigger_ns]
    assert _times_ns(rows["/events/first_grasp"]) == [truth.grasp_ns]
    assert sorted(_times_ns(rows["/events/target"])) == [truth.trigger_ns, truth.grasp_ns]  # a span: start and end
    texts = sorted(v[0] for v in _column(rows["/events/target"], "TextLog:text"))
    assert texts[0] == "target ends" and "object_name=medicine_pack_2" in texts[1]
    assert _times_ns(rows["/events/evolving_start"]) == [truth.trigger_ns + 400_000_000]


def test_missing_rerun_is_a_clear_error(monkeypatch, tmp_path: Path) -> None:
    import builtins

    from guider_viz.errors import GuiderVizError
    from guider_viz.export.to_rerun import rerun_module

    real_import = builtins.__import__

    def no_rerun(name, *args, **kwargs):
        if name == "rerun":
            raise ImportError("No module named 'rerun'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_rerun)
    with pytest.raises(GuiderVizError, match=r"pip install 'guider-viz\[export\]'"):
        rerun_module()
