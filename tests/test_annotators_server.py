"""Two annotators label the same steps differently through a real web server (uvicorn on a free port, httpx):
each sees their own labels, the agreement route and the evaluation report show their agreement, and the
metrics are scored on the adjudicated labels (a flagged step unlabelled), on one annotator's, or on the reviewer's."""

from __future__ import annotations

import csv
import io
import json
import socket
import threading

import httpx
import pytest
import uvicorn

from guider_viz import cli
from guider_viz.annotations import LabelStore
from guider_viz.cache import ResultCache
from guider_viz.web.app import create_app

from conftest import wait_for

TEA = "making_tea_trial1"  # 2 steps: tea bag (tea_bag_2), water container
TOKEN = "annotators-token"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def served(tmp_path_factory, sample_dir):
    root = tmp_path_factory.mktemp("annotators")
    folder = root / "recordings"
    (folder / TEA).mkdir(parents=True)
    for f in (sample_dir / TEA).iterdir():
        (folder / TEA / f.name).symlink_to(f.resolve())
    db = root / "labels.sqlite"
    app = create_app(folder, db, token=TOKEN, cache=ResultCache(root / "cache"))
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=_free_port(), log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    wait_for(lambda: server.started, 20, "uvicorn to start")
    with httpx.Client(
        base_url=f"http://127.0.0.1:{server.config.port}", timeout=120, headers={"Authorization": f"Bearer {TOKEN}"}
    ) as client:
        yield client, db, folder, root / "cache"
    server.should_exit = True
    thread.join(timeout=30)


def _evaluate(client: httpx.Client, rid: str, **body) -> dict:
    started = client.post("/api/evaluations", json={"recordings": [rid], "estimators": ["guider"], **body})
    assert started.status_code == 202, started.text
    job_id = started.json()["id"]
    return wait_for(
        lambda: (lambda j: j if j["state"] in ("done", "failed") else None)(
            client.get(f"/api/evaluations/{job_id}").json()
        ),
        600,
        "the evaluation",
    )


def _steps(client: httpx.Client, job: dict) -> list[dict[str, str]]:
    """The rows of the job's steps.csv."""
    return list(csv.DictReader(io.StringIO(client.get(f"/api/reports/{job['id']}/csv").text)))


def _statuses(client: httpx.Client, job: dict) -> list[str]:
    return [row["status"] for row in _steps(client, job)]


def test_two_annotators_label_differently_and_the_report_shows_agreement_and_adjudicated_metrics(served):
    client, db, _, _ = served
    rid = {r["name"]: r["id"] for r in client.get("/api/recordings").json()}[TEA]
    steps = f"/api/recordings/{rid}/steps"
    truth = [client.get(f"{steps}/{i}/labels").json() for i in (0, 1)]  # the ground truth, shown to everyone
    assert [t["source"] for t in truth] == ["ground_truth"] * 2
    cup = {"point_base": [0.4546, 0.1501, 0.045], "object_name": "cup"}
    later = str(int(truth[0]["first_grasp_ns"]) + 300_000_000)  # 0.3 s later: still agreement (within 0.5 s)

    ann = {"X-Annotator": "ann"}
    bob = {"X-Annotator": "bob"}
    assert client.patch(f"{steps}/0/labels", json={"name": "tea bag"}, headers=ann).status_code == 200
    assert client.patch(f"{steps}/0/labels", json={"first_grasp_ns": later}, headers=bob).status_code == 200
    changed = client.patch(f"{steps}/1/labels", json={"target": cup}, headers=bob)
    assert changed.status_code == 200 and changed.json()["target"]["object_name"] == "cup"
    # each annotator sees their own labels; the default annotator still sees the ground truth, never written
    assert client.get(f"{steps}/1/labels", headers=ann).json()["target"]["object_name"] == "water_container"
    assert client.get(f"{steps}/0/labels", headers=bob).json()["first_grasp_ns"] == later
    assert client.get(f"{steps}/1/labels").json()["source"] == "ground_truth"
    bad = client.patch(f"{steps}/0/labels", json={"name": "x"}, headers={"X-Annotator": "a\tb"})
    assert bad.status_code == 422 and "annotator must be" in bad.json()["error"]
    with LabelStore(db) as store:
        assert store.annotators() == ["ann", "bob"]

    agreement = client.get(f"/api/recordings/{rid}/agreement").json()
    assert agreement["annotators"] == ["ann", "bob"] and agreement["flagged"] == 1
    # ann: tea_bag_2, water_container; bob: tea_bag_2, cup: p_o = 1/2, p_e = 1/4, Cohen's kappa = 1/3
    assert agreement["target"]["kappa_kind"] == "Cohen"
    assert agreement["target"]["kappa"] == pytest.approx(1 / 3)
    assert agreement["first_grasp_s"]["max"] == pytest.approx(0.3) and agreement["trigger_s"]["max"] == 0.0
    assert [s["status"] for s in agreement["steps"]] == ["agreed", "flagged"]
    assert agreement["steps"][0]["labels"]["bob"]["first_grasp_ns"] == later  # every annotator's labels, per step
    assert agreement["steps"][1]["labels"]["bob"]["target"]["object_name"] == "cup"

    adjudicated = _evaluate(client, rid)
    assert adjudicated["state"] == "done", adjudicated
    first, flagged = _statuses(client, adjudicated)
    assert first == "ok" and flagged.startswith("unlabelled")  # the flagged step has no adjudicated label
    page = client.get(f"/api/reports/{adjudicated['id']}/html").text
    assert page.index('id="agreement"') < page.index("<h2>Comparison</h2>")  # next to the metrics
    assert "Cohen kappa 0.333" in page and "Annotators: ann, bob" in page and "1 flagged steps" in page

    as_bob = _evaluate(client, rid, annotator="bob")
    reviewed = _evaluate(client, rid, reviewer="ann")  # ann's labels decide both steps
    assert _statuses(client, as_bob) == _statuses(client, reviewed) == ["ok", "ok"]
    assert "reviewer ann" in client.get(f"/api/reports/{reviewed['id']}/html").text
    # step 2 scored on bob's cup and on ann's water container: the same belief, different targets
    bob_step, ann_step = _steps(client, as_bob)[1], _steps(client, reviewed)[1]
    assert (bob_step["target_within"], bob_step["dist_trigger_m"]) != (
        ann_step["target_within"],
        ann_step["dist_trigger_m"],
    )


def test_an_annotator_is_one_header_and_evaluations_refuse_a_bad_name(served):
    client, _, _, _ = served
    rid = {r["name"]: r["id"] for r in client.get("/api/recordings").json()}[TEA]
    refused = client.post("/api/evaluations", json={"recordings": [rid], "annotator": "a\tb"})
    assert refused.status_code == 422 and "annotator must be" in refused.json()["error"]
    assert client.get(f"/api/recordings/{rid}/steps/0/labels", headers={"X-Annotator": "x" * 65}).status_code == 422


def test_evaluate_on_the_command_line_scores_one_annotator_and_reports_the_agreement(served, tmp_path, monkeypatch):
    """After the first test's labels: ``evaluate --annotator bob`` scores bob's labels; the report shows agreement."""
    _, db, folder, cache = served
    monkeypatch.setenv("GUIDER_VIZ_CACHE", str(cache))  # the server's replays
    out = tmp_path / "report"
    assert (
        cli.main(
            ["evaluate", str(folder), "--db", str(db), "--out", str(out), "--estimator", "guider", "--annotator", "bob"]
        )
        == 0
    )
    rows = list(csv.DictReader(io.StringIO((out / "steps.csv").read_text())))
    assert [r["status"] for r in rows] == ["ok", "ok"]
    agreement = json.loads((out / "agreement.json").read_text())
    assert agreement["annotators"] == ["ann", "bob"] and agreement["target"]["kappa"] == pytest.approx(1 / 3)
    assert "Cohen kappa 0.333" in (out / "agreement.md").read_text()
    assert 'id="agreement"' in (out / "report.html").read_text()
    adjudicated = tmp_path / "adjudicated"
    assert cli.main(["evaluate", str(folder), "--db", str(db), "--out", str(adjudicated), "--estimator", "guider"]) == 0
    statuses = [r["status"] for r in csv.DictReader(io.StringIO((adjudicated / "steps.csv").read_text()))]
    assert statuses[0] == "ok" and statuses[1].startswith("unlabelled")
