"""Labelling in the dashboard, driven as a browser drives it: a WebSocket speaking viser's protocol to the real
viser server (GUI updates, clicks on scene nodes and on the scene), a real SQLite label store.

The program's own widget updates are never taken for a user's edit (the label-losing sequence of issue 17),
the belief plot belongs to its recording's Step folder, every value from a GUI event is checked (a bad one gets
a message in the panel, never a traceback), steps are added, deleted and moved from the dashboard with the
store's validation, and viewing a trial copies nothing into the store.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from guider_viz.dashboard.app import Dashboard, DashboardOptions, TabView
from guider_viz.dashboard.step_panel import FOLLOW, LABELLED_POINT
from guider_viz.evaluation import resolve_target

from browser import free_port
from conftest import wait_for

TEA = "making_tea_trial1"
MEDICINE = "fetching_medicine_trial1"


class Browser:
    """One tab as viser's web client is to the server: a WebSocket reading all it is sent and sending events."""

    def __init__(self, dashboard: Dashboard) -> None:
        known = {id(t) for t in dashboard.tabs()}
        self._ws = connect(  # through the guard, as a page does (viser's own port closes other connections)
            f"ws://127.0.0.1:{dashboard.guard.port}",
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,
            open_timeout=60,
        )
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()
        # A client counts as connected once it reports its camera, as viser's web client does first.
        self.send(
            "ViewerCameraMessage",
            wxyz=(1.0, 0.0, 0.0, 0.0),
            position=(1.0, 1.0, 1.0),
            fov=1.0,
            near=0.01,
            far=100.0,
            image_height=800,
            image_width=860,
            look_at=(0.0, 0.0, 0.0),
            up_direction=(0.0, 0.0, 1.0),
        )
        self.tab: TabView = wait_for(
            lambda: next((t for t in dashboard.tabs() if id(t) not in known), None), what="the tab's view"
        )

    def _drain(self) -> None:
        try:
            while True:
                self._ws.recv()
        except ConnectionClosed:
            pass

    def send(self, message_type: str, **fields) -> None:
        self._ws.send(msgspec.msgpack.encode({"type": message_type, **fields}))

    def set(self, handle, value) -> None:
        """What a person's edit of a widget sends (also a click on one button of a group: its label)."""
        self.send("GuiUpdateMessage", uuid=handle._impl.uuid, updates={"value": value})

    def click_node(self, name: str) -> None:
        # The web client echoes the owner of the node (this tab's scene) it was told when the node was added.
        self.send(
            "SceneNodeClickMessage",
            name=name,
            instance_index=None,
            ray_origin=(0.0, 0.0, 1.0),
            ray_direction=(0.0, 0.0, -1.0),
            screen_pos=(0.5, 0.5),
            modifier=None,
            owner=self.tab.client.scene._owner_id,
        )

    def click_scene(self, origin, direction) -> None:
        self.send(
            "ScenePointerMessage",
            event_type="click",
            ray_origin=tuple(map(float, origin)),
            ray_direction=tuple(map(float, direction)),
            screen_pos=((0.5, 0.5),),
            modifier=None,
        )

    def close(self) -> None:
        self._ws.close()
        self._reader.join(10)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("replays")  # shared: each step is computed once for the module


@pytest.fixture
def dashboard(sample_dir: Path, tmp_path: Path, cache_dir: Path):
    d = Dashboard(
        [sample_dir / TEA, sample_dir / MEDICINE],
        DashboardOptions(port=free_port(), db_path=tmp_path / "labels.sqlite", cache_dir=cache_dir),
    )
    yield d
    d.stop()


@pytest.fixture
def browser(dashboard):
    b = Browser(dashboard)
    yield b
    b.close()


def computed(tab: TabView):
    """The tab's panel once its step's replay is drawn."""
    return wait_for(
        lambda: (
            tab._panel is not None
            and tab._panel._view is not None
            and tab._panel._view.replay is not None
            and "candidates" in tab._panel.metrics.content
            and tab._panel
        ),
        what="the step's replay",
    )


def target_changes(store, fingerprint: str, index: int) -> list:
    return [e for e in store.history(fingerprint, index) if e.field == "target"]


def test_the_programs_own_widget_updates_never_lose_a_label(dashboard, browser):
    """Issue 17's sequence: candidate sphere, pick a point in 3D, undo twice: the ground truth target is back."""
    panel = computed(browser.tab)
    trial, store = panel.trial, dashboard.store
    truth = trial.labels().steps[0]
    assert truth.target is not None and trial.source() == "ground_truth"
    wait_for(lambda: panel.target.value == LABELLED_POINT, what="the ground truth's target in the dropdown")
    assert store.recording(trial.fingerprint) is None, "viewing a trial wrote into the store"

    candidates = panel._view.replay.candidates
    same = resolve_target(candidates, truth.target, trial.config.target_radius_m)
    chosen = next((c for c in candidates if c.object_id == same), candidates[0])
    browser.click_node(f"/step/candidate_{chosen.candidate_id}/handle")
    wait_for(
        lambda: (
            store.step(trial.fingerprint, 0) is not None
            and store.step(trial.fingerprint, 0).target.candidate_id == chosen.candidate_id
        ),
        what="the picked candidate",
    )
    wait_for(lambda: panel.target.value.startswith(f"#{chosen.candidate_id} "), what="the dropdown showing it")
    time.sleep(1.0)  # room for any echo of the redraw to (wrongly) write again
    assert len(target_changes(store, trial.fingerprint, 0)) == 2  # the adopted ground truth, then the one click
    picked = store.step(trial.fingerprint, 0).target
    assert picked.object_name == (truth.target.object_name if chosen.object_id == same else None)
    assert (store.step(trial.fingerprint, 0).trigger_ns, store.step(trial.fingerprint, 0).first_grasp_ns) == (
        truth.trigger_ns,
        truth.first_grasp_ns,
    )

    browser.set(panel.pick_point, True)
    wait_for(lambda: panel.message.content.startswith("click a point"), what="point picking armed")  # its callback set
    point = browser.tab._scene.points[len(browser.tab._scene.points) // 2]
    browser.click_scene(point + np.array([0.0, 0.0, 0.5]), (0.0, 0.0, -1.0))
    wait_for(lambda: store.step(trial.fingerprint, 0).target.candidate_id is None, what="the picked point")
    wait_for(lambda: panel.pick_point.value is False, what="point picking disarmed")  # after the store's write

    for expected in (picked, truth.target):
        browser.set(panel.label_buttons, "undo")
        wait_for(lambda expected=expected: store.step(trial.fingerprint, 0).target == expected, what="an undo")
    wait_for(lambda: panel.target.value == LABELLED_POINT, what="the dropdown back on the labelled point")
    time.sleep(1.0)
    assert store.step(trial.fingerprint, 0) == truth, "the ground truth was not restored"
    assert len(target_changes(store, trial.fingerprint, 0)) == 5  # truth, candidate, point, two undos: no echo

    browser.set(panel.pick_point, True)  # armed, then cancelled: a click in 3D labels nothing
    wait_for(lambda: panel.message.content.startswith("click a point"), what="point picking armed again")
    browser.set(panel.pick_point, False)
    wait_for(lambda: panel.message.content == "point picking cancelled", what="point picking cancelled")
    browser.click_scene(point + np.array([0.0, 0.0, 0.5]), (0.0, 0.0, -1.0))
    time.sleep(1.0)
    assert store.step(trial.fingerprint, 0) == truth and len(target_changes(store, trial.fingerprint, 0)) == 5


def test_every_value_from_a_gui_event_is_checked_and_a_bad_one_gets_a_message(dashboard, browser, capfd):
    panel = computed(browser.tab)
    timeline = browser.tab._timeline
    before = timeline.t_ns
    for bad in (1e308, -5.0, float("nan"), float("inf")):
        browser.set(timeline.slider, bad)
        wait_for(lambda: "ignored a time" in timeline.readout.content, what=f"the slider's refusal of {bad}")
        assert timeline.t_ns == before
        timeline.readout.content = ""
    browser.set(timeline.slider, 12.5)
    wait_for(lambda: timeline.t_ns == timeline.start_ns + 12_500_000_000, what="a good slider value")
    browser.set(panel.target, "#999 (object 1)")
    wait_for(lambda: "no such target" in panel.message.content, what="the target's refusal")
    browser.set(panel.step_choice, "step 42")
    wait_for(lambda: "no such step" in panel.message.content, what="the step's refusal")
    browser.set(browser.tab.picker, "../../etc/passwd")
    wait_for(lambda: "no such recording" in browser.tab.status.content, what="the recording's refusal")
    browser.set(panel.label_buttons, "format disk")
    wait_for(lambda: "unknown action" in panel.message.content, what="the action's refusal")
    assert dashboard.store.change_token() == 0, "a refused value was written"
    assert "Traceback" not in capfd.readouterr().err


def test_the_belief_plot_belongs_to_its_recordings_step_folder(dashboard, browser):
    tab = browser.tab
    panel = computed(tab)
    wait_for(lambda: "computing" not in (panel.plot._plot.title or ""), what="the belief plot")
    old_plot, old_folder = panel.plot._plot, panel.folder
    assert old_plot._impl.parent_container_id == old_folder._impl.uuid
    assert old_plot.scales["x"]["time"] is False  # seconds since t_s, not clock times of 1 January 1970
    browser.set(tab.picker, MEDICINE)
    new_panel = wait_for(lambda: tab._panel is not None and tab._panel is not panel and tab._panel, what="the switch")
    assert old_plot._impl.removed and old_folder._impl.removed  # nothing of the previous recording stays
    computed(tab)
    new_plot = wait_for(
        lambda: "computing" not in (new_panel.plot._plot.title or "") and new_panel.plot._plot,
        what="the new belief plot",
    )
    assert new_plot._impl.parent_container_id == new_panel.folder._impl.uuid
    assert new_plot.order == new_panel.plot._order  # in the place it was made, above the report buttons


def test_steps_are_chosen_moved_added_and_deleted_from_the_dashboard(dashboard, browser):
    panel = computed(browser.tab)
    trial, store, timeline = panel.trial, dashboard.store, browser.tab._timeline
    truth = trial.labels().steps
    # Choose step 2, put the playhead inside step 1's window: "trigger here" moves step 2's trigger there.
    browser.set(panel.step_choice, "step 2")
    wait_for(lambda: panel._index == 1, what="step 2 chosen")
    t_move = truth[0].first_grasp_ns + 2 * 10**9
    timeline.seek(t_move)
    wait_for(lambda: panel._index == 1 and timeline.t_ns == t_move, what="the playhead in step 1's window")
    browser.set(panel.label_buttons, "trigger here")
    wait_for(
        lambda: store.step(trial.fingerprint, 1) is not None and store.step(trial.fingerprint, 1).trigger_ns == t_move,
        what="step 2's trigger moved",
    )
    wait_for(lambda: "step 2: trigger saved at" in panel.message.content, what="the confirmation")
    # A refusal says why, in seconds since the start.
    timeline.seek(truth[0].trigger_ns + 10**9)
    wait_for(lambda: timeline.t_ns == truth[0].trigger_ns + 10**9, what="the playhead")
    browser.set(panel.label_buttons, "trigger here")
    wait_for(lambda: "trigger here refused" in panel.message.content, what="the refusal")
    start = trial.session.recording.start_ns
    assert f"{(truth[0].first_grasp_ns - start) / 1e9:.3f} s" in panel.message.content
    assert " ns" not in panel.message.content
    # Add a step after the last one, then delete it: the trial has its two steps again.
    browser.set(panel.step_choice, FOLLOW)
    wait_for(lambda: "labels go to the step under the playhead" in panel.message.content, what="the step unpinned")
    t_new = trial.session.recording.end_ns - 10**9
    timeline.seek(t_new)
    wait_for(lambda: timeline.t_ns == t_new, what="the playhead at the end")
    browser.set(panel.step_buttons, "add step here")
    wait_for(
        lambda: len(trial.windows()) == 3 and store.recording(trial.fingerprint).step_count == 3, what="a new step"
    )
    wait_for(lambda: "step 3 added" in panel.message.content and panel._index == 2, what="the new step active")
    browser.set(panel.step_buttons, "delete step")
    wait_for(
        lambda: store.recording(trial.fingerprint).step_count == 2 and len(trial.windows()) == 2, what="the deletion"
    )
    wait_for(lambda: "step 3 deleted" in panel.message.content, what="the deletion's confirmation")
    assert [s.name for s in store.steps(trial.fingerprint)] == [s.name for s in truth]


def test_the_sliders_event_marks_follow_the_labels(dashboard, browser):
    panel = computed(browser.tab)
    timeline, trial = browser.tab._timeline, panel.trial
    marks = lambda: [m.value for m in timeline.slider._impl.props._marks or ()]  # noqa: E731 - what the page was sent
    old = round((trial.labels().steps[0].first_grasp_ns - timeline.start_ns) / 1e9, 2)
    t = trial.windows()[0].trigger_ns + 30 * 10**9
    new = round((t - timeline.start_ns) / 1e9, 2)
    assert old in marks() and new not in marks()
    timeline.seek(t)
    wait_for(lambda: panel._index == 0 and timeline.t_ns == t, what="the playhead in step 1")
    browser.set(panel.label_buttons, "first grasp here")
    wait_for(lambda: new in marks(), what="the new first grasp marked on the slider")
    assert old not in marks()
