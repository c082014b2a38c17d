"""The dashboard and `evaluate` resolve a scenario's settings the same way and share one cache entry
(issue 12: the dashboard used to replay without the scenario's overrides under the same cache key)."""

from __future__ import annotations

import time
from pathlib import Path

from guider_viz.annotations import LabelStore
from guider_viz.cache import ResultCache, config_hash
from guider_viz.dashboard.app import dashboard_options
from guider_viz.dashboard.trial import TrialState
from guider_viz.evaluation import evaluate_recording
from guider_viz.session import Session
from guider_viz.workspace import Workspace

TEA = "making_tea_trial1"
#: Not the default clearance, so a replay that skipped the scenario's override would show it.
OVERRIDE = "[perception.scenarios.making_tea.geometry]\nclearance_m = 0.02\n"


def test_dashboard_and_evaluate_use_the_scenario_overrides_and_one_cache_entry(sample_dir: Path, tmp_path: Path):
    config_file = tmp_path / "guider-viz.toml"
    config_file.write_text(OVERRIDE)
    recording = sample_dir / TEA
    options = dashboard_options(
        [recording], "127.0.0.1", 8080, config_file, tmp_path / "labels.sqlite", tmp_path / "cache"
    )
    config = options.evaluation
    resolved = config.perception.for_scenario("making_tea")
    assert resolved.geometry.clearance_m == 0.02 != config.perception.geometry.clearance_m
    cache = ResultCache(tmp_path / "cache")
    session = Session(recording, config.recording)
    store = LabelStore(tmp_path / "labels.sqlite")
    state = TrialState(session, store, config, cache)
    try:
        window = state.windows()[0]
        deadline = time.monotonic() + 600
        while state.request(window) is None and state.failure(window) is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert state.failure(window) is None and state.request(window) is not None
    finally:
        state.close()
        store.close()
        session.close()
    expected_key = config_hash(config.estimators, config.mode, resolved, config.intent, config.replay)
    workspace = Workspace.open(
        [recording], config_file, tmp_path / "labels.sqlite", tmp_path / "cache", estimators=config.estimators
    )
    assert workspace.pipeline_for("making_tea").cache_key == expected_key  # what the workspace hands every entry point
    fingerprint_dir = next((tmp_path / "cache").iterdir())
    assert [p.name for p in fingerprint_dir.iterdir()] == [expected_key]
    entry = next((fingerprint_dir / expected_key).iterdir())
    written = entry.stat().st_mtime_ns

    evaluate_recording(recording, config, tmp_path / "labels.sqlite", cache, steps={0})
    assert [p.name for p in fingerprint_dir.iterdir()] == [expected_key]  # evaluate found the dashboard's entry
    assert entry.stat().st_mtime_ns == written  # and read it instead of replaying again
