"""Annotators and suggested labels in the dashboard, driven over viser's WebSocket protocol against the real
viser server and a real SQLite store: each tab names its annotator once and labels as them; the panel shows the
suggested first grasp and trigger and writes them only when "accept suggestion" is pressed."""

from __future__ import annotations

from pathlib import Path

import pytest

from guider_viz.annotations import LabelStore
from guider_viz.annotations.agreement import agreement
from guider_viz.dashboard.app import Dashboard, DashboardOptions
from guider_viz.dashboard.suggested import ACCEPT
from guider_viz.suggestions import fingers_closing

from browser import free_port
from conftest import wait_for
from test_dashboard_labels import Browser

TEA = "making_tea_trial1"


@pytest.fixture
def dashboard(sample_dir: Path, tmp_path: Path, tmp_path_factory):
    d = Dashboard(
        [sample_dir / TEA],
        DashboardOptions(
            port=free_port(), db_path=tmp_path / "labels.sqlite", cache_dir=tmp_path_factory.mktemp("replays")
        ),
    )
    yield d
    d.stop()


def _as(browser: Browser, name: str):
    """Name the tab's annotator; returns its panel once the recording is shown again for them."""
    browser.set(browser.tab.annotator_field, name)
    return wait_for(
        lambda: (
            browser.tab.annotator == name
            and browser.tab._panel is not None
            and browser.tab._panel.trial.annotator == name
            and browser.tab._panel
        ),
        what=f"{name}'s panel",
    )


def test_two_tabs_label_as_two_annotators_and_a_suggestion_is_written_only_when_accepted(dashboard, sample_dir):
    ann, bob = Browser(dashboard), Browser(dashboard)
    try:
        ann_panel, bob_panel = _as(ann, "ann"), _as(bob, "bob")
        fingerprint = ann_panel.trial.fingerprint
        rec = ann_panel.trial.session.recording
        window = ann_panel.trial.windows()[0]
        ann.tab._timeline.seek(window.trigger_ns + 5_000_000_000)  # inside step 1
        wait_for(
            lambda: ann_panel._index == 0 and ann_panel.suggested.button.disabled is False, what="step 1's suggestion"
        )
        expected = fingers_closing(rec, window.trigger_ns, window.end_ns)
        assert f"first grasp {(expected - rec.start_ns) / 1e9:.2f} s (fingers)" in ann_panel.suggested.text.content
        with LabelStore(dashboard.store.path) as store:
            assert store.annotators() == []  # shown, never written
        assert ann_panel.suggested.button.label == ACCEPT
        ann.set(ann_panel.suggested.button, True)  # a click
        wait_for(lambda: "suggestion accepted" in ann_panel.message.content, what="the confirmation")
        with LabelStore(dashboard.store.path) as store:
            assert store.step(fingerprint, 0, annotator="ann").first_grasp_ns == expected
            assert store.step(fingerprint, 0) is None and store.annotators() == ["ann"]
        # the labels now hold the suggestions: after the redraw nothing is offered any more
        wait_for(
            lambda: ann_panel.suggested.button.disabled and "= label" in ann_panel.suggested.text.content,
            what="the suggestion shown as the label",
        )
        assert ann_panel.suggested.button.disabled

        bob.tab._timeline.seek(expected + 700_000_000)  # bob labels the first grasp 0.7 s later, by hand
        wait_for(lambda: bob_panel._index == 0, what="bob's step 1")
        bob.set(bob_panel.label_buttons, "first grasp here")
        wait_for(lambda: "first grasp saved" in bob_panel.message.content, what="bob's label")
        with LabelStore(dashboard.store.path) as store:
            result = agreement({fingerprint: store.annotations(fingerprint)})
        assert result.annotators == ("ann", "bob")
        assert result.first_grasp.max_s == pytest.approx(0.7, abs=0.05)
        assert [s.status for _, s in result.steps][0] == "flagged"  # 0.7 s apart: more than the 0.5 s of agreement

        ann.set(ann.tab.annotator_field, " bad")
        wait_for(lambda: "annotator must be" in ann.tab.status.content, what="the refusal")
        assert ann.tab.annotator == "ann"
    finally:
        ann.close()
        bob.close()
