"""The dashboard's trial state driven directly, without a browser: which labels a tab shows and where they come
from, the first edit storing the steps shown, steps added, moved, undone and deleted (a real SQLite store)."""

from __future__ import annotations

from pathlib import Path

import pytest

from guider_viz.dashboard.trial import TrialState
from guider_viz.errors import LabelError
from guider_viz.session import Session
from guider_viz.workspace import Workspace

TEA = "making_tea_trial1"
ACTOR = "dashboard:test"


@pytest.fixture
def trial(sample_dir: Path, tmp_path: Path):
    workspace = Workspace.open([sample_dir / TEA], db=tmp_path / "labels.sqlite", use_cache=False)
    session = Session(sample_dir / TEA, workspace.settings.recording)
    store = workspace.open_store()
    state = TrialState(session, store, workspace.config, workspace.cache)
    yield state
    state.close()
    store.close()
    session.close()


def test_viewing_shows_the_ground_truth_and_stores_nothing(trial: TrialState):
    truth = trial.session.ground_truth
    assert truth is not None and trial.source() == "ground_truth"
    labels = trial.labels()
    assert labels is not None
    assert [s.first_grasp_ns for s in labels.steps] == [s.grasp_ns for s in truth.steps]
    windows = trial.windows()
    assert [w.trigger_ns for w in windows] == [s.trigger_ns for s in truth.steps]
    assert trial.step_at((windows[1].trigger_ns + windows[1].end_ns) // 2) == 1
    assert trial.store.recording(trial.fingerprint) is None  # viewing copied nothing


def test_the_first_edit_stores_the_steps_shown_with_it(trial: TrialState):
    shown = trial.labels()
    assert shown is not None
    trial.set_step(1, {"name": "pour the water"}, ACTOR)
    assert trial.source() == "store"
    stored = trial.labels()
    assert stored is not None and stored.steps[1].name == "pour the water"
    assert [(s.trigger_ns, s.first_grasp_ns, s.target) for s in stored.steps] == [
        (s.trigger_ns, s.first_grasp_ns, s.target) for s in shown.steps
    ]  # the other labels stayed
    assert stored.scenario == shown.scenario and stored.trial == shown.trial


def test_steps_are_added_moved_undone_and_deleted(trial: TrialState):
    labels = trial.labels()
    assert labels is not None
    count = len(trial.windows())
    last_grasp = labels.steps[-1].first_grasp_ns
    assert last_grasp is not None
    t_ns = last_grasp + 10**9
    assert t_ns < trial.session.recording.end_ns
    added = trial.add_step(t_ns, ACTOR)
    assert added.index == count and [w.trigger_ns for w in trial.windows()][-1] == t_ns
    trial.set_step(count, {"trigger": t_ns + 10**8}, ACTOR)
    assert trial.windows()[count].trigger_ns == t_ns + 10**8
    assert trial.undo(count, ACTOR)
    assert trial.windows()[count].trigger_ns == t_ns
    with pytest.raises(LabelError):  # a first grasp before its trigger is refused, nothing written
        trial.set_step(count, {"first_grasp": t_ns - 10**8}, ACTOR)
    assert trial.labels().steps[count].first_grasp_ns is None
    assert trial.delete_step(count, ACTOR)
    assert len(trial.windows()) == count
    assert [s.first_grasp_ns for s in trial.labels().steps] == [s.first_grasp_ns for s in labels.steps]
