"""The Workspace: settings read once for every entry point, one label policy, reports that carry their settings."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from guider_viz import __version__
from guider_viz.annotations.store import DEFAULT_ANNOTATOR
from guider_viz.cache import ResultCache
from guider_viz.dashboard.app import workspace_options
from guider_viz.errors import ConfigError
from guider_viz.evaluation import replay_key
from guider_viz.perception.products import PerceptionMode
from guider_viz.report import write_report
from guider_viz.session import Session
from guider_viz.web.app import create_app
from guider_viz.workspace import Settings, Workspace

CONFIG = """
[topics]
joy = "/teleop/joy"

[recording]
trigger_button = 3

[intent]
estimators = ["guider", "dragan"]

[intent.guider]
beta = 2.0

[perception.geometry]
clearance_m = 0.012

[perception.scenarios.making_tea.geometry]
clearance_m = 0.02
"""


def test_settings_come_from_one_file_with_every_section(tmp_path: Path):
    path = tmp_path / "guider-viz.toml"
    path.write_text(CONFIG)
    settings = Settings.load(path)
    assert settings.source == path
    assert settings.recording.topics == {"joy": "/teleop/joy"} and settings.recording.trigger_button == 3
    assert settings.intent.guider.beta == 2.0
    assert settings.evaluation.estimators == ("guider", "dragan")  # [intent] estimators, when the command names none
    assert Settings.load(path, ["guider"]).evaluation.estimators == ("guider",)
    assert settings.perception.geometry.clearance_m == 0.012
    assert settings.perception.for_scenario("making_tea").geometry.clearance_m == 0.02
    assert Settings.load(None).evaluation.estimators == ("guider",)


@pytest.mark.parametrize(
    "text, problem",
    [
        ("[perception\n", "invalid TOML"),
        ("[recording]\ntrigger_buton = 1\n", "trigger_buton"),
        ("[intent]\nestimators = ['nobody']\n", "nobody"),
        ("[perception.geometry]\nclearance_m = 'wide'\n", "clearance_m"),
    ],
)
def test_a_bad_config_names_the_file_and_the_problem(tmp_path: Path, text: str, problem: str):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        Settings.load(path)
    assert problem in str(caught.value)
    assert str(caught.value).startswith(str(path))


def test_pipeline_for_resolves_the_scenario_and_keys_the_cache_by_what_runs(tmp_path: Path):
    path = tmp_path / "guider-viz.toml"
    path.write_text(CONFIG)
    workspace = Workspace.open([tmp_path], cache_dir=tmp_path / "cache")
    assert workspace.settings.source == path  # found beside the recordings
    assert workspace.db_path == tmp_path.resolve() / "labels.sqlite"
    tea, other, none = (workspace.pipeline_for(s) for s in ("making_tea", "fetching_medicine", None))
    assert tea.perception.geometry.clearance_m == 0.02
    assert other.perception.geometry.clearance_m == none.perception.geometry.clearance_m == 0.012
    assert tea.cache_key != other.cache_key == none.cache_key
    assert tea.cache_key == replay_key(workspace.config, tea.pipeline)
    object_mode = workspace.with_evaluation(mode=PerceptionMode.OBJECT)
    assert object_mode.pipeline_for("making_tea").cache_key != tea.cache_key
    assert object_mode.settings.intent == workspace.settings.intent and object_mode.db_path == workspace.db_path


def test_labels_are_the_ground_truth_until_the_store_has_steps(sample_dir: Path, tmp_path: Path):
    recording = sample_dir / "making_tea_trial1"
    workspace = Workspace.open([recording], db=tmp_path / "labels.sqlite", use_cache=False)
    session = Session(recording, workspace.settings.recording)
    try:
        truth = workspace.labels(session)
        assert truth is not None and truth.steps and truth.scenario == "making_tea"
        assert not workspace.db_path.exists()  # reading wrote nothing
        with workspace.open_store() as store:
            assert workspace.labels(session, store) == truth
            first = truth.steps[0]
            store.set_step(
                session.recording.fingerprint, 0, {"name": "renamed"}, "test", **workspace.shown(session, store)
            )
            assert workspace.shown(session, store) == {"annotator": DEFAULT_ANNOTATOR}  # seeded once, at the first edit
            stored = workspace.labels(session, store)
        assert stored is not None and stored.steps[0].name == "renamed"
        assert stored.steps[0].trigger_ns == first.trigger_ns and stored.steps[0].target == first.target
        assert [s.first_grasp_ns for s in stored.steps[1:]] == [s.first_grasp_ns for s in truth.steps[1:]]
        assert workspace.labels(session) == stored  # the workspace's own store, opened for the read
    finally:
        session.close()


def test_report_carries_its_settings_and_version(tmp_path: Path):
    path = tmp_path / "guider-viz.toml"
    path.write_text(CONFIG)
    settings = Settings.load(path, mode=PerceptionMode.OBJECT)
    write_report([], tmp_path / "report", settings)
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    recorded = summary["settings"]
    assert recorded["guider_viz_version"] == __version__
    assert recorded["config_file"] == str(path)
    assert recorded["mode"] == "object" and recorded["estimators"] == ["guider", "dragan"]
    assert recorded["intent"]["guider"]["beta"] == 2.0
    assert recorded["recording"]["topics"] == {"joy": "/teleop/joy"}
    assert recorded["perception"]["scenarios"]["making_tea"]["geometry"]["clearance_m"] == 0.02
    assert summary["format"] == "guider-viz-summary/1"  # the aggregates follow as before
    page = (tmp_path / "report" / "report.html").read_text()
    assert "intent.guider.beta</td><td>2.0" in page and f"guider_viz_version</td><td>&quot;{__version__}" in page


def test_serve_hands_one_workspace_to_both_servers(sample_dir: Path, tmp_path: Path):
    path = tmp_path / "guider-viz.toml"
    path.write_text(CONFIG)
    workspace = Workspace.open([sample_dir], path, tmp_path / "labels.sqlite", tmp_path / "cache")
    options = workspace_options(workspace, "127.0.0.1", 8080)
    assert options.evaluation == workspace.config and options.db_path == workspace.db_path
    assert options.cache_dir == tmp_path / "cache"
    with TestClient(create_app(sample_dir, workspace=workspace), base_url="http://127.0.0.1") as client:
        web = client.app.state.web
        assert web.settings is workspace.settings and web.store.path == workspace.db_path
        assert web.catalog.recording.trigger_button == 3 and web.jobs.cache is workspace.cache


def test_a_web_app_without_a_workspace_reads_the_folders_config(tmp_path: Path):
    (tmp_path / "guider-viz.toml").write_text(CONFIG)
    cache = ResultCache(tmp_path / "cache")
    with TestClient(
        create_app(tmp_path, tmp_path / "labels.sqlite", cache=cache), base_url="http://127.0.0.1"
    ) as client:
        web = client.app.state.web
        assert web.settings.recording.topics == {"joy": "/teleop/joy"} and web.jobs.cache is cache


def test_serve_reads_its_config_option(sample_dir: Path, tmp_path: Path):
    bad = tmp_path / "broken.toml"
    bad.write_text("[intent]\nestimators = ['nobody']\n")
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "guider_viz.cli",
            "serve",
            str(sample_dir),
            "--config",
            str(bad),
            "--db",
            str(tmp_path / "labels.sqlite"),
            "--port",
            "0",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2, run.stderr
    assert "broken.toml" in run.stderr and "nobody" in run.stderr and "Traceback" not in run.stderr
