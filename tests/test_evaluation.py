"""Replay, cache, evaluation and reports on a simulated recording, end to end."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from guider_viz.annotations import LabelStore, Target
from guider_viz.cache import ResultCache
from guider_viz.cli import main
from guider_viz.engines import LocalEngine
from guider_viz.evaluation import EvaluationConfig, evaluate, resolve_target, windows_for
from guider_viz.intent import ESTIMATOR_NAMES
from guider_viz.metrics import StepStatus
from guider_viz.perception.pipeline import Pipeline
from guider_viz.perception.products import PerceptionMode
from guider_viz.replay import Latency, ReplayConfig, replay_step, step_windows
from guider_viz.report import figure_count, write_report
from guider_viz.session import Session

FIXED = ReplayConfig(Latency.FIXED, 0.5)


@pytest.fixture(scope="module")
def recording(sample_dir: Path) -> Path:
    return sample_dir / "fetching_medicine_trial1"


def test_step_windows_end_at_the_next_trigger():
    windows = step_windows([30, 10, 20], 50)
    assert [(w.index, w.trigger_ns, w.end_ns) for w in windows] == [(0, 10, 20), (1, 20, 30), (2, 30, 50)]
    assert step_windows([], 50) == ()


def test_replay_latency_modes(recording):
    session = Session(recording)
    window = step_windows(session.recording.trigger_times_ns(), session.recording.end_ns)[0]
    fixed = replay_step(
        session, window, Pipeline(), PerceptionMode.GRASP, ("guider",), EvaluationConfig().intent, FIXED
    )
    assert fixed.start_ns == window.trigger_ns + 500_000_000
    assert fixed.frame_ns <= window.trigger_ns  # the frame the system had at the trigger, not a later one
    faithful = replay_step(
        session, window, Pipeline(), PerceptionMode.GRASP, ("guider",), EvaluationConfig().intent, ReplayConfig()
    )
    assert faithful.start_ns == window.trigger_ns + int(round(faithful.runtime_s * 1e9))
    trace = faithful.traces["guider"]
    assert trace.times_ns[0] == faithful.start_ns and trace.times_ns[-1] < window.end_ns
    np.testing.assert_allclose(trace.probabilities.sum(axis=1), 1.0)
    samples = session.tcp.between(faithful.start_ns, window.end_ns)
    assert len(trace.times_ns) == len(samples.times_ns) + 1  # the prior row, then every recorded sample


def test_evaluation_is_cached_and_deterministic(recording, tmp_path):
    config = EvaluationConfig(estimators=("guider", "dragan"), replay=FIXED)
    cache = ResultCache(tmp_path / "cache")
    first = evaluate([recording], config, None, cache)
    assert len(first) == 2 * 2  # two steps, two estimators
    assert any((tmp_path / "cache").rglob("*.pkl.z"))
    again = evaluate([recording], config, None, cache)
    assert [e.metrics for e in again] == [e.metrics for e in first]
    uncached = evaluate([recording], config, None, ResultCache(tmp_path / "other", enabled=False))
    for a, b in zip(first, uncached):  # same inputs, same results, except the runtime
        assert (a.metrics.tcp_ns, a.metrics.stability, a.metrics.target_within) == (
            b.metrics.tcp_ns,
            b.metrics.stability,
            b.metrics.target_within,
        )
    assert not (tmp_path / "other").exists()


def test_labels_drive_the_evaluation(recording, tmp_path):
    session = Session(recording)
    db = tmp_path / "labels.sqlite"
    config = EvaluationConfig(estimators=("guider",), replay=FIXED)
    # No labels in the store: the simulator's ground truth is used.
    scored = evaluate([recording], config, db, ResultCache(tmp_path / "c", enabled=False))
    assert all(e.metrics.status is StepStatus.OK for e in scored)
    # Labels in the store win; a step without a first-grasp label is reported as unlabelled, not a crash.
    with LabelStore(db) as store:
        fp = session.recording.fingerprint
        store.upsert_recording(fp, str(recording), "fetching_medicine", "1")
        truth = session.ground_truth
        store.set_trigger(fp, 0, truth.steps[0].trigger_ns, "test")
        target = truth.object(truth.steps[0].target_object_id)
        store.set_target(fp, 0, target.grasp_point_base, None, target.name, "test")
    scored = evaluate([recording], config, db, ResultCache(tmp_path / "c", enabled=False))
    assert len(scored) == 2
    assert scored[0].metrics.status is StepStatus.UNLABELLED
    assert [m.value for m in scored[0].metrics.missing] == ["first_grasp"]
    assert scored[0].metrics.target_within is True


def test_resolve_target_needs_a_nearby_candidate(recording):
    session = Session(recording)
    window = windows_for(session, None)[0]
    replay = replay_step(
        session, window, Pipeline(), PerceptionMode.GRASP, ("guider",), EvaluationConfig().intent, FIXED
    )
    c = replay.candidates[0]
    assert resolve_target(replay.candidates, Target(tuple(c.points_base[0])), 0.03) == c.object_id
    far = tuple(c.points_base[0] + np.array([0.0, 0.0, 0.5]))
    assert resolve_target(replay.candidates, Target(far), 0.05) is None
    assert resolve_target(replay.candidates, None, 0.03) is None


def test_report_files_and_determinism(recording, tmp_path):
    config = EvaluationConfig(estimators=ESTIMATOR_NAMES, replay=FIXED)
    cache = ResultCache(tmp_path / "cache")
    evaluations = evaluate([recording], config, None, cache)
    out_a, out_b = tmp_path / "a", tmp_path / "b"
    ticks: list[int] = []
    write_report(evaluations, out_a, progress=lambda: ticks.append(1))
    pngs = sorted((out_a / "figures").glob("*.png"))
    assert (
        len(ticks) == figure_count(evaluations) == len(pngs) == 2 + len(ESTIMATOR_NAMES) + 1
    )  # steps, distance, runtime
    assert all(png.with_suffix(".svg").exists() for png in pngs)
    for png in pngs:  # cropped to what is drawn, with savefig's 0.1 inch pad (10 px at 100 dpi)
        ink = np.argwhere(np.asarray(Image.open(png).convert("L")) < 250)
        height, width = np.asarray(Image.open(png).convert("L")).shape
        (top, left), (bottom, right) = ink.min(axis=0), ink.max(axis=0)
        assert max(top, left, height - 1 - bottom, width - 1 - right) <= 14, png.name
    fresh = evaluate([recording], config, None, ResultCache(tmp_path / "fresh", enabled=False))
    with LocalEngine(2) as engine:  # belief figures drawn in two processes: the same bytes as inline (below)
        write_report(fresh, out_b, engine=engine)
    for name in (
        "steps.csv",
        "summary.json",
        "summary.md",
        "tables.tex",
        "report.html",
        "figures/runtime_per_stage.svg",
    ):
        assert (out_a / name).exists(), name
    rows = list(csv.DictReader(io.StringIO((out_a / "steps.csv").read_text())))
    assert len(rows) == 2 * len(ESTIMATOR_NAMES)
    assert list(rows[0])[:13] == [
        "scenario",
        "trial",
        "step",
        "estimator",
        "mode",
        "target_within",
        "tcp_s",
        "rtcp_s",
        "stability",
        "human_time_s",
        "runtime_s",
        "dist_trigger_m",
        "dist_tcp_m",
    ]
    strip = lambda text: [{k: v for k, v in r.items() if k != "runtime_s"} for r in csv.DictReader(io.StringIO(text))]  # noqa: E731
    assert strip((out_a / "steps.csv").read_text()) == strip((out_b / "steps.csv").read_text())
    belief = sorted(p.name for p in (out_a / "figures").glob("belief_*.svg"))
    assert len(belief) == 2  # one per step, a panel per estimator
    assert all((out_a / "figures" / n).read_bytes() == (out_b / "figures" / n).read_bytes() for n in belief)
    summary = json.loads((out_a / "summary.json").read_text())
    overall = next(a for a in summary["aggregates"] if a["scenario"] == "overall" and a["estimator"] == "guider")
    assert overall["steps"] == 2 and overall["target_within"] == 2
    assert "\\toprule" in (out_a / "tables.tex").read_text()


def test_evaluate_command(recording, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("GUIDER_VIZ_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "report"
    assert (
        main(
            [
                "evaluate",
                str(recording),
                "--estimator",
                "guider,vosa",
                "--latency",
                "fixed",
                "--out",
                str(out),
                "--db",
                str(tmp_path / "labels.sqlite"),
            ]
        )
        == 0
    )
    assert "4 step evaluations" in capsys.readouterr().out
    assert (out / "report.html").exists()
    assert main(["evaluate", str(recording), "--estimator", "oracle", "--out", str(out)]) == 2
    assert "unknown estimators oracle" in capsys.readouterr().err


def _candidate(candidate_id: int, object_id: int, points: np.ndarray):
    from guider_viz.types import Candidate, CandidateKind

    return Candidate(
        candidate_id,
        CandidateKind.GRASP_REGION,
        object_id,
        np.zeros((2, 2), bool),
        points,
        points.mean(axis=0),
        np.array([0.0, 0.0, -1.0]),
        0.03,
        0.5,
    )


def test_resolve_target_off_the_surface():
    angles = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    ring = np.column_stack([0.05 * np.cos(angles), 0.05 * np.sin(angles), np.full(60, 0.05)])  # a tape roll's rim
    neighbour = ring + np.array([0.13, 0.0, 0.0])
    candidates = [_candidate(1, 7, ring), _candidate(2, 8, neighbour)]
    # The grasp point in the hole is 5 cm from every rim point, but inside the ring's box.
    assert resolve_target(candidates, Target((0.0, 0.0, 0.045)), 0.03) == 7
    # The labelled candidate wins when the point is near it.
    assert resolve_target(candidates, Target((0.09, 0.0, 0.05), candidate_id=2), 0.05) == 8
    assert resolve_target(candidates, Target((0.0, 0.0, 0.5)), 0.05) is None


def test_a_recording_without_steps_evaluates_to_a_report_that_says_so(tmp_path, monkeypatch, capsys):
    from conftest import real_data

    from guider_viz.report.tables import NO_STEPS

    bag = real_data("realsense_ros1_bag", "test_rs.bag")  # a real RealSense bag: no Joy topic, so no trigger presses
    monkeypatch.setenv("GUIDER_VIZ_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "report"
    assert main(["evaluate", str(bag), "--out", str(out), "--db", str(tmp_path / "labels.sqlite")]) == 0
    captured = capsys.readouterr()
    assert "warning: no steps in test_rs.bag" in captured.err
    assert "0 step evaluations" in captured.out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 0 and summary["note"] == NO_STEPS and summary["aggregates"] == []
    assert NO_STEPS in (out / "summary.md").read_text()
    assert NO_STEPS in (out / "tables.tex").read_text() and r"\end{table}" in (out / "tables.tex").read_text()
    assert NO_STEPS in (out / "report.html").read_text()
    assert list(csv.DictReader(io.StringIO((out / "steps.csv").read_text()))) == []
    assert (out / "steps.csv").read_text().startswith("scenario,trial,step")
    assert not list((out / "figures").glob("*"))  # no figure of empty data


def test_figures_of_empty_data_say_so():
    from guider_viz.report import figures

    for figure in (figures.runtime_figure([]), figures.distance_figure([], "guider")):
        texts = [t.get_text() for t in figure.axes[0].texts]
        assert texts and texts[0].startswith("no ")
        figures.plt.close(figure)
