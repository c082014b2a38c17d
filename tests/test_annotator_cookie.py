"""The annotator cookie: parsed and validated by the label store's rules, passed on by the dashboard's guard to
viser (never taken from the browser's own headers), the web app's default annotator; and the step panel's table of
every annotator's labels of a step with their agreement and the adjudicated label."""

from __future__ import annotations

from pathlib import Path

import msgspec
import viser
from fastapi.testclient import TestClient
from websockets.sync.client import connect

from guider_viz.annotations import LabelStore, RecordingLabels, StepLabels, Target
from guider_viz.annotations.store import DEFAULT_ANNOTATOR
from guider_viz.dashboard.annotators_table import annotators_markdown
from guider_viz.dashboard.guard import ANNOTATOR_HEADER
from guider_viz.dashboard.keyboard import ANNOTATOR_ATTRIBUTE, tab_marker
from guider_viz.dashboard.served import GuardedApp
from guider_viz.web.annotator_cookie import ANNOTATOR_COOKIE, annotator_in, cookie_annotator, encoded
from guider_viz.web.app import create_app

from browser import free_port
from conftest import wait_for
from test_web_api import LOCAL, link_recording

TEA = "making_tea_trial1"
S = 1_000_000_000


def test_the_cookie_holds_a_valid_name_url_encoded_and_anything_else_counts_as_none():
    for name in ("ann", "bob b.", "Zoë; x=1", "a,b"):
        assert cookie_annotator(encoded(name)) == name
        assert annotator_in([f"other=1; {ANNOTATOR_COOKIE}={encoded(name)}; z=2"]) == name
    for bad in ("%20ann", "a%09b", "x" * 65, "%ff", ""):
        assert cookie_annotator(bad) is None
    assert cookie_annotator(None) is None and annotator_in([]) is None and annotator_in(["broken; ==; a"]) is None
    assert annotator_in(['x="{json: 1}"; ' + f"{ANNOTATOR_COOKIE}=ann"]) == "ann"  # another app's odd cookie
    assert tab_marker("T", 'a"<b') == f'<span data-guider-tab="T" {ANNOTATOR_ATTRIBUTE}="a&quot;&lt;b" hidden></span>'


class _Echo:
    def close(self) -> None:
        pass


class _App(GuardedApp[_Echo]):
    """The smallest guarded app: each tab records the annotator its browser's cookie named."""

    def __init__(self) -> None:
        self.seen: list[str | None] = []
        super().__init__("127.0.0.1", free_port())

    def open_tab(self, client: viser.ClientHandle) -> _Echo:
        self.seen.append(self.annotator_of(client))
        return _Echo()


def _connect(app: _App, headers: dict[str, str]) -> None:
    """A browser's WebSocket through the guard with ``headers``, until its tab is made."""
    count = len(app.seen)
    ws = connect(
        f"ws://127.0.0.1:{app.guard.port}",
        subprotocols=[f"viser-v{viser.__version__}"],
        additional_headers=headers,
        open_timeout=60,
    )
    try:
        camera = dict(wxyz=(1.0, 0.0, 0.0, 0.0), position=(1.0, 1.0, 1.0), fov=1.0, near=0.01, far=100.0)
        camera |= dict(image_height=80, image_width=80, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0))
        ws.send(msgspec.msgpack.encode({"type": "ViewerCameraMessage", **camera}))  # as viser's client does first
        wait_for(lambda: len(app.seen) > count, what="the tab")
    finally:
        ws.close()


def test_the_guard_passes_the_cookies_annotator_to_the_app_and_never_the_browsers_own_header():
    app = _App()
    try:
        for headers in (
            {"Cookie": f"{ANNOTATOR_COOKIE}={encoded('bob b.')}"},
            {ANNOTATOR_HEADER: "mallory"},  # a browser's header of that name is not the guard's
            {"Cookie": f"{ANNOTATOR_COOKIE}=%20bad"},
        ):
            _connect(app, headers)
        assert app.seen == ["bob b.", None, None]
    finally:
        app.stop()


def test_the_web_app_takes_the_cookies_annotator_when_a_request_names_none(sample_dir: Path, tmp_path: Path):
    folder = tmp_path / "recordings"
    link_recording(sample_dir / TEA, folder / TEA)
    db = tmp_path / "labels.sqlite"
    with TestClient(create_app(folder, db), **LOCAL) as client:
        rid = client.get("/api/recordings").json()[0]["id"]
        url = f"/api/recordings/{rid}/steps/0/labels"
        client.cookies.set(ANNOTATOR_COOKIE, encoded("ann b."))
        assert client.patch(url, json={"name": "tea bag"}).status_code == 200  # as the cookie's annotator
        assert client.patch(url, json={"name": "bag"}, headers={"X-Annotator": "bob"}).status_code == 200
        client.cookies.set(ANNOTATOR_COOKIE, "%20bad")  # not a name: the default annotator
        assert client.get(url).json()["source"] == "ground_truth"
    with LabelStore(db) as store:
        assert store.annotators() == ["ann b.", "bob"]


def _labels(by: dict[str, StepLabels]) -> dict[str, RecordingLabels]:
    return {who: RecordingLabels("fp", "p", "s", "t", (step,), 0, 60 * S, None, who) for who, step in by.items()}


def test_the_panels_table_shows_every_annotator_the_agreement_and_the_adjudicated_label():
    cup, bag = Target((0.4, 0.1, 0.0), 3, "cup"), Target((0.0, 0.4, 0.0), 5, None)
    agreed = annotators_markdown(
        _labels(
            {"ann": StepLabels(0, None, 10 * S, 20 * S, cup), "bob": StepLabels(0, None, 10 * S, 20 * S + S // 5, cup)}
        ),
        0,
        0,
        "bob",
    )
    assert "agreed" in agreed and "| bob (you) | 10.00 s | cup | 20.20 s |" in agreed
    assert "| *adjudicated* | 10.00 s | cup | 20.10 s |" in agreed and "first grasp spread 0.20 s" in agreed
    flagged = annotators_markdown(
        _labels({"ann": StepLabels(0, None, 10 * S, 20 * S, cup), "bob": StepLabels(0, None, 10 * S, None, bag)}),
        0,
        0,
        DEFAULT_ANNOTATOR,
    )
    assert "**flagged**" in flagged and "same target: **no**" in flagged and "| bob | 10.00 s | #5 | – |" in flagged
    assert "| *adjudicated* | – | – | – |" in flagged
    assert "nobody has labelled it" in annotators_markdown(_labels({"ann": StepLabels(0)}), 1, 0, "ann")
