"""The web app through FastAPI's TestClient: every API route and page, bad inputs, the security rules,
background evaluations and reports, the `serve` command, and the API writing labels while another
LabelStore writes the same file."""

from __future__ import annotations

import argparse
import json
import socket
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from guider_viz.annotations import LabelStore
from guider_viz.cache import ResultCache
from guider_viz.evaluation import evaluate_recording
from guider_viz.report.tables import STEP_COLUMNS
from guider_viz.web import api, jobs, pages
from guider_viz.web.app import create_app
from guider_viz.web import cli as web_cli
from guider_viz.web.catalog import recording_id
from guider_viz.web.security import COOKIE, MAX_BODY_BYTES, access_token

from conftest import write_small_recording

TEA = "making_tea_trial1"
LOCAL = {"base_url": "http://127.0.0.1", "client": ("127.0.0.1", 50000)}
DASHBOARD = "http://127.0.0.1:8080"
TOKEN = "s3cret-token"


def link_recording(source: Path, target: Path) -> None:
    """A rosbag2 folder whose files are symbolic links to ``source``'s (no copy of 50 MB)."""
    target.mkdir(parents=True)
    for f in source.iterdir():
        (target / f.name).symlink_to(f.resolve())


@pytest.fixture(scope="module")
def folder(tmp_path_factory, sample_dir) -> Path:
    """A sample trial with ground truth, a tiny recording without, and a broken one."""
    root = tmp_path_factory.mktemp("web") / "recordings"
    link_recording(sample_dir / TEA, root / TEA)
    write_small_recording(root / "small_bag")
    (root / "broken").mkdir()
    (root / "broken" / "metadata.yaml").write_text("rosbag2_bagfile_information: [not, a, mapping")
    return root


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> ResultCache:
    return ResultCache(tmp_path_factory.mktemp("cache"))


def client_for(folder: Path, db: Path, cache: ResultCache, token: str | None = None, **kwargs) -> TestClient:
    app = create_app(folder, db, token=token, cache=cache, dashboard_url=DASHBOARD)
    return TestClient(app, **{**LOCAL, **kwargs})


@pytest.fixture
def db(tmp_path) -> Path:
    return tmp_path / "labels.sqlite"


@pytest.fixture
def client(folder, db, cache):
    with client_for(folder, db, cache) as c:
        yield c


def ids(client: TestClient) -> dict[str, str]:
    return {r["name"]: r["id"] for r in client.get("/api/recordings").json()}


def wait_for(client: TestClient, job_id: str) -> dict:
    for _ in range(600):
        job = client.get(f"/api/evaluations/{job_id}").json()
        if job["state"] in ("done", "failed"):
            return job
        time.sleep(0.1)
    raise AssertionError(f"evaluation {job_id} did not finish: {job}")


@pytest.fixture(scope="module")
def evaluated(folder, cache, tmp_path_factory):
    """A client whose app has evaluated the sample trial with two estimators, and that job."""
    with client_for(folder, tmp_path_factory.mktemp("db") / "labels.sqlite", cache) as c:
        tea = ids(c)[TEA]
        started = c.post("/api/evaluations", json={"recordings": [tea], "estimators": ["guider", "dragan"]})
        assert started.status_code == 202, started.text
        yield c, wait_for(c, started.json()["id"])


def assert_error(response, status: int, words: str = "") -> dict:
    assert response.status_code == status, response.text
    body = response.json()
    assert set(body) == {"error", "detail"} and isinstance(body["error"], str) and body["error"]
    assert words.lower() in body["error"].lower()
    assert "Traceback" not in response.text
    return body


# -- recordings ----------------------------------------------------------------------------------------------------


def test_the_list_names_every_recording_and_the_broken_one_with_its_error(client, folder):
    listed = {r["name"]: r for r in client.get("/api/recordings").json()}
    assert set(listed) == {TEA, "small_bag", "broken"}
    tea = listed[TEA]
    assert (tea["scenario"], tea["trial"], tea["step_count"]) == ("making_tea", "1", 2)
    assert tea["duration_s"] == pytest.approx(129.92)
    assert tea["labels"] == {
        "source": "ground_truth",
        "fields_set": 8,
        "fields_total": 8,
        "complete_steps": 2,
        "steps": 2,
    }
    small = listed["small_bag"]
    assert small["step_count"] == 1 and small["labels"]["source"] == "none" and small["labels"]["fields_set"] == 0
    broken = listed["broken"]
    assert "not a rosbag2 metadata file" in broken["error"] and broken["labels"] is None
    assert str(folder.resolve()) not in broken["error"]  # named relative to the folder
    assert all(len(r["id"]) == 16 and "/" not in r["id"] for r in listed.values())


def test_the_list_filters_by_scenario(client):
    assert [r["name"] for r in client.get("/api/recordings", params={"scenario": "making_tea"}).json()] == [TEA]
    assert client.get("/api/recordings", params={"scenario": "no such scenario"}).json() == []
    both = client.get("/api/recordings", params=[("scenario", "making_tea"), ("scenario", "fetching_medicine")])
    assert [r["name"] for r in both.json()] == [TEA]


def test_an_unknown_query_parameter_is_refused_not_ignored(client):
    misspelt = client.get("/api/recordings", params={"scenarios": "making_tea"})
    assert misspelt.status_code == 422
    assert misspelt.json()["error"] == "unknown query parameter 'scenarios'; this operation takes ['scenario']"
    none = client.get("/api/evaluations", params={"page": "2"})
    assert none.status_code == 422 and none.json()["error"].endswith("this operation takes none")


def test_the_app_starts_again_after_a_shutdown_with_the_labels_kept(folder, db, cache):
    app = create_app(folder, db, cache=cache)
    for name in ("first run", "second run"):
        with TestClient(app, **LOCAL) as c:
            url = labels_url(c, "small_bag")
            assert c.get(url).json()["name"] == (None if name == "first run" else "first run")
            assert c.patch(url, json={"name": name}).status_code == 200


def test_a_label_database_that_cannot_be_opened_fails_when_the_app_is_made(folder, tmp_path, cache):
    from guider_viz.errors import LabelError

    (tmp_path / "labels.sqlite").write_text("this is not SQLite")
    with pytest.raises(LabelError, match="not a label database"):
        create_app(folder, tmp_path / "labels.sqlite", cache=cache)


def test_a_recording_shows_topics_steps_labels_and_links(client):
    rid = ids(client)[TEA]
    d = client.get(f"/api/recordings/{rid}").json()
    assert d["start_ns"] == "1772445600000000000" and d["end_ns"] == "1772445729920000000"
    assert any(t["topic"] == "/joy" and t["count"] > 0 for t in d["topics"])
    assert d["dashboard_url"] == f"{DASHBOARD}/?recording={TEA}"
    step = d["steps"][1]
    assert step["labels"]["name"] == "water container" and step["labels"]["trigger_s"] == pytest.approx(68.26)
    assert step["dashboard_url"] == f"{DASHBOARD}/?recording={TEA}&step=2"  # people's numbering, from 1
    assert set(step["thumbnails"]) == {"trigger", "first_grasp"}
    assert step["metrics"] == [] and d["evaluation"] is None


@pytest.mark.parametrize(
    "url",
    [
        "/api/recordings/0000000000000000",
        "/api/recordings/..%2F..%2Fetc%2Fpasswd",
        "/api/recordings/..%2F..%2Fetc%2Fpasswd/steps/0/labels",
        "/api/recordings/%2e%2e",
        "/api/recordings/making_tea_trial1",
        "/api/recordings/0000000000000000/steps/0/thumbnails/trigger",
        "/api/nothing-here",
    ],
)
def test_unknown_ids_and_path_traversal_are_404(client, url):
    assert_error(client.get(url), 404)


def test_static_files_refuse_path_traversal(client):
    assert client.get("/static/style.css").status_code == 200
    for url in ("/static/..%2F..%2Fpyproject.toml", "/static/%2e%2e/%2e%2e/pyproject.toml"):
        response = client.get(url)
        assert response.status_code == 404 and "guider-viz" not in response.text.split("<title>")[0]


def test_a_broken_recording_is_listed_but_its_steps_are_a_conflict(client):
    rid = ids(client)["broken"]
    d = client.get(f"/api/recordings/{rid}").json()
    assert d["error"] and d["steps"] == [] and d["fingerprint"] is None
    assert_error(client.get(f"/api/recordings/{rid}/steps/0/labels"), 409, "cannot be read")
    assert_error(client.get(f"/api/recordings/{rid}/steps/0/thumbnails/trigger"), 409)
    assert_error(client.patch(f"/api/recordings/{rid}/steps/0/labels", json={"name": "x"}), 409)


def test_thumbnails_are_jpegs_of_the_frames_at_trigger_and_first_grasp(client):
    rid = ids(client)[TEA]
    images = []
    for event in ("trigger", "first_grasp"):
        response = client.get(f"/api/recordings/{rid}/steps/0/thumbnails/{event}")
        assert response.status_code == 200 and response.headers["content-type"] == "image/jpeg"
        image = cv2.imdecode(np.frombuffer(response.content, np.uint8), cv2.IMREAD_COLOR)
        assert image.shape == (240, 320, 3)
        images.append(image.astype(int))
    assert np.abs(images[0] - images[1]).mean() > 5  # two different moments


def test_thumbnail_errors(client):
    names = ids(client)
    tea, small = names[TEA], names["small_bag"]
    assert_error(client.get(f"/api/recordings/{tea}/steps/0/thumbnails/sideways"), 422)
    assert_error(client.get(f"/api/recordings/{tea}/steps/2/thumbnails/trigger"), 404, "does not exist")
    assert client.get(f"/api/recordings/{small}/steps/0/thumbnails/trigger").status_code == 200
    assert_error(client.get(f"/api/recordings/{small}/steps/0/thumbnails/first_grasp"), 404, "no first grasp")


# -- labels --------------------------------------------------------------------------------------------------------


def labels_url(client: TestClient, name: str = TEA, step: int = 0) -> str:
    return f"/api/recordings/{ids(client)[name]}/steps/{step}/labels"


def test_labels_show_ground_truth_until_edited_then_the_store(client, db):
    url = labels_url(client)
    before = client.get(url).json()
    assert before["source"] == "ground_truth" and before["name"] == "tea bag" and before["missing"] == []
    assert before["trigger_ns"] == "1772445610800000000" and before["first_grasp_s"] == pytest.approx(50.94)
    edited = client.patch(url, json={"name": "green tea bag"}).json()
    assert edited["source"] == "store" and edited["name"] == "green tea bag"
    assert {k: edited[k] for k in ("trigger_ns", "first_grasp_ns", "target")} == {
        k: before[k] for k in ("trigger_ns", "first_grasp_ns", "target")
    }
    other = client.get(labels_url(client, step=1)).json()
    assert other["name"] == "water container" and other["source"] == "store" and other["missing"] == []
    with LabelStore(db) as store:
        fingerprint = client.get(f"/api/recordings/{ids(client)[TEA]}").json()["fingerprint"]
        history = store.history(fingerprint, 0)
    assert [(h.actor, h.field, h.new) for h in history if h.actor == "api"] == [("api", "name", "green tea bag")]


def test_put_replaces_every_field_and_patch_only_those_sent(client):
    url = labels_url(client)
    start = 1772445600000000000
    body = {"name": "cup", "trigger_ns": str(start + 5_000_000_001), "first_grasp_ns": str(start + 9_000_000_000)}
    put = client.put(url, json=body)
    assert put.status_code == 200, put.text
    got = put.json()
    assert (got["name"], got["trigger_ns"], got["first_grasp_ns"], got["target"]) == (
        "cup",
        "1772445605000000001",
        "1772445609000000000",
        None,
    )  # exact beyond 2**53; target cleared
    assert got["trigger_s"] == pytest.approx(5.000000001) and got["missing"] == ["target"]
    target = {"point_base": [0.5, -0.1, 0.02], "candidate_id": 3, "object_name": "cup_1"}
    patched = client.patch(url, json={"target": target, "first_grasp_ns": None}).json()
    assert patched["target"] == target and patched["first_grasp_ns"] is None
    assert (patched["name"], patched["trigger_ns"]) == ("cup", "1772445605000000001")
    assert client.get(url).json() == patched


START = 1772445600000000000
MALFORMED = {
    "time as a number": {"trigger_ns": START + 1},
    "negative time": {"trigger_ns": "-5"},
    "time in seconds": {"trigger_ns": "10.8"},
    "time beyond int64": {"trigger_ns": "9" * 19},
    "time before the recording": {"trigger_ns": str(START - 1)},
    "time after the recording": {"trigger_ns": str(START + 200_000_000_000)},
    "grasp before trigger": {"trigger_ns": str(START + 20_000_000_000), "first_grasp_ns": str(START + 10_000_000_000)},
    "grasp before the stored trigger": {"first_grasp_ns": str(START + 1_000_000_000)},
    "two coordinates": {"target": {"point_base": [0.1, 0.2]}},
    "coordinates as strings": {"target": {"point_base": ["0.1", "0.2", "0.3"]}},
    "negative candidate": {"target": {"point_base": [0.1, 0.2, 0.3], "candidate_id": -1}},
    "huge candidate": {"target": {"point_base": [0.1, 0.2, 0.3], "candidate_id": 2**70}},
    "boolean candidate": {"target": {"point_base": [0.1, 0.2, 0.3], "candidate_id": True}},
    "unknown target key": {"target": {"point_base": [0.1, 0.2, 0.3], "colour": "red"}},
    "empty name": {"name": ""},
    "blank name": {"name": "   "},
    "long name": {"name": "x" * 201},
    "name not a string": {"name": 7},
    "unknown field": {"nmae": "typo"},
    "not an object": ["name", "x"],
}


MALFORMED_CASES = [
    (m, c) for c in MALFORMED for m in ("put", "patch") if (m, c) != ("put", "grasp before the stored trigger")
]  # PUT clears the stored trigger


@pytest.mark.parametrize("method, case", MALFORMED_CASES, ids=[f"{m}-{c}" for m, c in MALFORMED_CASES])
def test_malformed_labels_are_refused_and_change_nothing(client, method, case):
    url = labels_url(client)
    before = client.get(url).json()
    body = assert_error(getattr(client, method)(url, json=MALFORMED[case]), 422)
    assert any(word in body["error"] for word in ("invalid", "ns", "before", "outside the recording"))
    assert client.get(url).json() == before


@pytest.mark.parametrize(
    "raw, status",
    [
        ('{"name": "x"', 422),
        ('{"trigger_ns": NaN}', 422),
        ('{"target": {"point_base": [1e400, 0, 0]}}', 422),
        ('{"name": "\\ud800"}', 422),
        (b'{"name": "\xff"}', 400),
    ],
)
def test_bodies_that_are_not_valid_json_labels_are_refused(client, raw, status):
    url = labels_url(client)
    response = client.patch(url, content=raw, headers={"Content-Type": "application/json"})
    assert_error(response, status)


def test_steps_out_of_range_are_404_and_writing_one_past_the_last_never_adds_a_step(client):
    assert_error(client.get(labels_url(client, step=2)), 404, "does not exist")
    for _ in range(3):  # repeated writes past the last step add nothing
        assert_error(client.patch(labels_url(client, step=2), json={"name": "x"}), 404, "post to its steps adds one")
        assert_error(client.put(labels_url(client, step=2), json={"name": "x"}), 404, "does not exist")
    assert_error(client.get(labels_url(client, step=-1)), 422)
    assert_error(client.get(labels_url(client, step=10**30)), 422)
    assert client.get(f"/api/recordings/{ids(client)[TEA]}").json()["step_count"] == 2


def test_steps_are_added_by_time_and_deleted_through_the_api(client):
    rid = ids(client)[TEA]
    steps_url = f"/api/recordings/{rid}/steps"
    added = client.post(steps_url, json={"trigger_ns": str(START + 60 * 10**9), "name": "spoon"})
    assert added.status_code == 201, added.text
    assert (added.json()["index"], added.json()["name"], added.json()["trigger_s"]) == (1, "spoon", 60.0)
    detail = client.get(f"/api/recordings/{rid}").json()
    assert detail["step_count"] == 3 and [s["labels"]["name"] for s in detail["steps"]] == [
        "tea bag",
        "spoon",
        "water container",
    ]
    assert_error(
        client.post(steps_url, json={"trigger_ns": str(START + 30 * 10**9)}),
        422,
        "step 2's trigger at 30.000 s is not after step 1's first grasp at 50.940 s",
    )
    assert_error(client.post(steps_url, json={"trigger_ns": str(START - 10**9)}), 422, "outside the recording")
    assert client.delete(f"{steps_url}/1").json() == {"recording_id": rid, "index": 1, "step_count": 2}
    assert [s["labels"]["name"] for s in client.get(f"/api/recordings/{rid}").json()["steps"]] == [
        "tea bag",
        "water container",
    ]
    assert client.delete(f"{steps_url}/1").status_code == 200
    assert client.get(f"/api/recordings/{rid}").json()["step_count"] == 1  # "2/3 forever" no more
    assert_error(client.delete(f"{steps_url}/1"), 404, "does not exist")


def test_labels_are_validated_in_the_store_with_times_in_seconds(client):
    url = labels_url(client)
    before = client.get(url).json()
    assert_error(
        client.patch(url, json={"first_grasp_ns": str(START + 70 * 10**9)}),
        422,
        "step 2's trigger at 68.260 s is not after step 1's first grasp at 70.000 s",
    )
    assert_error(client.patch(url, json={"target": {"point_base": [1000.0, 0.0, 0.0]}}), 422, "outside the workspace")
    assert_error(
        client.patch(url, json={"trigger_ns": str(START + 55 * 10**9)}),
        422,
        "first grasp at 50.940 s is before the trigger at 55.000 s",
    )
    assert client.get(url).json() == before  # nothing written, still the ground truth


def test_eight_clients_putting_one_step_only_ever_leave_a_state_one_of_them_sent(client):
    """PUT is one transaction: every read (and the final state) is one client's body, never a mix."""
    url, rounds, writers = labels_url(client), 12, 8

    def body(writer: int, k: int) -> dict:
        n = writer * 100 + k
        return {
            "name": f"client {n}",
            "trigger_ns": str(START + 10 * 10**9 + n),
            "first_grasp_ns": str(START + 40 * 10**9 + n),
            "target": {"point_base": [0.5, 0.001 * n, 0.02], "candidate_id": n, "object_name": f"object {n}"},
        }

    sent = {json.dumps(body(w, k), sort_keys=True) for w in range(writers) for k in range(rounds)}
    reads: list[dict] = []
    failures: list[str] = []
    barrier = threading.Barrier(writers)

    def put(writer: int) -> None:
        barrier.wait()
        for k in range(rounds):
            response = client.put(url, json=body(writer, k))
            if response.status_code != 200:
                failures.append(response.text)
            reads.append(client.get(url).json())

    threads = [threading.Thread(target=put, args=(w,)) for w in range(writers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert failures == []
    fields = ("name", "trigger_ns", "first_grasp_ns", "target")
    states = [json.dumps({f: r[f] for f in fields}, sort_keys=True) for r in reads + [client.get(url).json()]]
    torn = [s for s in states if s not in sent]
    assert len(reads) == writers * rounds and not torn, f"{len(torn)} reads mix two clients' bodies: {torn[:1]}"


def test_a_recording_without_ground_truth_is_labelled_from_scratch(client):
    url = labels_url(client, "small_bag")
    assert client.get(url).json()["source"] == "none"
    got = client.patch(url, json={"first_grasp_ns": "1700000000700000000"}).json()
    assert got["source"] == "store" and got["first_grasp_s"] == pytest.approx(0.7)
    assert got["missing"] == ["name", "target"]  # the first edit stored the trigger press as the step's trigger
    assert got["trigger_s"] == pytest.approx(0.3)


def test_a_label_written_through_the_api_and_one_through_another_store_are_both_kept(client, db):
    """The web app and the dashboard (here: a second LabelStore on the same file) write the same step at once."""
    url, writes = labels_url(client), 40
    client.patch(url, json={"name": "seed"})  # the first edit copies the ground truth into the store
    fingerprint = client.get(f"/api/recordings/{ids(client)[TEA]}").json()["fingerprint"]
    failures: list[str] = []
    barrier = threading.Barrier(2)

    def through_api() -> None:
        barrier.wait()
        for k in range(writes):
            response = client.patch(url, json={"name": f"api {k}"})
            if response.status_code != 200:
                failures.append(response.text)

    def through_store() -> None:
        with LabelStore(db) as dashboard:
            barrier.wait()
            for k in range(writes):
                dashboard.set_trigger(fingerprint, 0, START + 1_000_000_000 + k, "dashboard")

    threads = [threading.Thread(target=through_api), threading.Thread(target=through_store)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert failures == []
    final = client.get(url).json()
    assert final["name"] == f"api {writes - 1}" and final["trigger_ns"] == str(START + 1_000_000_000 + writes - 1)
    with LabelStore(db) as store:
        history = store.history(fingerprint, 0)
    assert sum(h.actor == "api" and h.field == "name" for h in history) == writes + 1
    assert sum(h.actor == "dashboard" and h.field == "trigger" for h in history) == writes


# -- evaluations and reports ---------------------------------------------------------------------------------------


def test_an_evaluation_reports_progress_then_metrics_figures_and_reports(evaluated):
    client, job = evaluated
    assert job["state"] == "done" and job["errors"] == []
    assert job["progress"] == {"done": 1, "total": 1, "fraction": 1.0, "current": None}
    assert job["estimators"] == ["guider", "dragan"] and set(job["reports"]) == {"csv", "json", "md", "tex", "html"}
    assert any(j["id"] == job["id"] for j in client.get("/api/evaluations").json())
    rid = ids(client)[TEA]
    d = client.get(f"/api/recordings/{rid}").json()
    assert d["evaluation"] == {"job_id": job["id"], "labels_changed": False}
    metrics = d["steps"][0]["metrics"]
    assert [m["estimator"] for m in metrics] == ["guider", "dragan"]
    assert all(m["status"] == "ok" and m["target_within"] is True and 0 <= m["stability"] <= 1 for m in metrics)
    url = d["steps"][0]["belief_svg"]
    assert url == f"/api/recordings/{rid}/steps/0/belief.svg"
    figure = client.get(url)
    assert figure.status_code == 200 and figure.headers["content-type"] == "image/svg+xml"
    assert b"<svg" in figure.content and b"tea bag" in figure.content
    assert b"<!-- guider " in figure.content and b"<!-- dragan " in figure.content  # a panel per estimator
    assert client.get(url).content == figure.content
    one = client.get(url, params={"estimator": "dragan"}).content
    assert b"<!-- dragan " in one and b"<!-- guider " not in one


def test_reports_in_every_format(evaluated):
    client, job = evaluated
    got = {}
    for fmt, url in job["reports"].items():
        response = client.get(url)
        assert response.status_code == 200, response.text
        disposition = "inline" if fmt == "html" else "attachment"  # the HTML report opens in the browser
        assert response.headers["content-disposition"].startswith(disposition)
        got[fmt] = response.content.decode()
    assert got["csv"].splitlines()[0] == ",".join(STEP_COLUMNS) and len(got["csv"].splitlines()) == 1 + 4
    assert "making_tea,1,tea bag,guider" in got["csv"]
    summary = json.loads(got["json"])
    assert summary["format"] == "guider-viz-summary/1" and summary["estimators"] == ["guider", "dragan"]
    assert got["md"].startswith("# guider-viz evaluation") and "| guider | making_tea |" in got["md"]
    assert r"\begin{tabular}" in got["tex"] and "guider & making\\_tea" in got["tex"]
    assert "<h1>guider-viz evaluation report</h1>" in got["html"]
    assert 'src="figures/' not in got["html"] and got["html"].count('src="data:image/svg+xml;base64,') >= 4
    for figure in ("runtime.svg", "distance/guider.svg", "distance/dragan.svg"):
        response = client.get(f"/api/reports/{job['id']}/figures/{figure}")
        assert response.status_code == 200 and b"<svg" in response.content


def test_evaluation_and_report_bad_inputs(evaluated):
    client, job = evaluated
    tea = ids(client)[TEA]
    for body in (
        {"estimators": ["oracle"]},
        {"recordings": ["0123456789abcdef"]},
        {"recordings": []},
        {"recordings": ["../etc"]},
        {"mode": "telepathy"},
        {"estimators": []},
        {"speed": "fast"},
        {"recordings": tea},
    ):
        assert_error(client.post("/api/evaluations", json=body), 422)
    assert_error(client.get("/api/evaluations/0123456789abcdef"), 404)
    assert_error(client.get("/api/reports/0123456789abcdef/csv"), 404)
    assert_error(client.get(f"/api/reports/{job['id']}/docx"), 422)
    assert_error(client.get(f"/api/reports/{job['id']}/figures/distance/vosa.svg"), 404, "did not run vosa")
    belief = f"/api/recordings/{tea}/steps/0/belief.svg"
    assert_error(client.get(belief, params={"estimator": "vosa"}), 404, "no evaluation of vosa")
    assert_error(client.get(belief, params={"estimator": "oracle"}), 422)
    assert_error(client.get(f"/api/recordings/{ids(client)['small_bag']}/steps/0/belief.svg"), 404, "no evaluation")


def test_an_evaluation_lists_the_recordings_it_could_not_evaluate(client):
    names = ids(client)
    started = client.post("/api/evaluations", json={"recordings": [names["broken"], names["small_bag"]]})
    job = wait_for(client, started.json()["id"])
    assert job["state"] == "failed" and job["reports"] == {}
    errors = {e["recording"]: e["error"] for e in job["errors"]}
    assert "not a rosbag2 metadata file" in errors["broken"]
    assert "URDF" in errors["small_bag"]  # the tiny recording's robot description has no links
    assert_error(client.get(f"/api/reports/{job['id']}/csv"), 409, "evaluated no recording")


def test_a_running_evaluation_shows_progress_and_the_queue_is_bounded(client, monkeypatch):
    release, running = threading.Event(), threading.Event()

    def slow(path, config, db_path, cache):
        running.set()
        assert release.wait(30)
        return evaluate_recording(path, config, db_path, cache)

    monkeypatch.setattr(jobs, "evaluate_recording", slow)
    small = ids(client)["small_bag"]
    first = client.post("/api/evaluations", json={"recordings": [small]}).json()
    try:
        assert running.wait(30)
        job = client.get(f"/api/evaluations/{first['id']}").json()
        assert job["state"] == "running" and job["progress"]["current"] == "small_bag" and job["progress"]["done"] == 0
        assert_error(client.get(f"/api/reports/{first['id']}/csv"), 409, "still running")
        for _ in range(jobs.MAX_PENDING - 1):
            assert client.post("/api/evaluations", json={"recordings": [small]}).status_code == 202
        assert_error(client.post("/api/evaluations", json={"recordings": [small]}), 429, "wait")
    finally:
        release.set()
    assert wait_for(client, first["id"])["progress"]["done"] == 1


def test_metrics_are_marked_stale_when_labels_change_after_the_evaluation(evaluated):
    client, job = evaluated
    rid = ids(client)[TEA]
    client.patch(f"/api/recordings/{rid}/steps/1/labels", json={"name": "kettle"})
    assert client.get(f"/api/recordings/{rid}").json()["evaluation"] == {"job_id": job["id"], "labels_changed": True}
    page = client.get(f"/recordings/{rid}").text
    assert "Labels changed since this evaluation" in page


# -- pages ---------------------------------------------------------------------------------------------------------


def test_the_trial_list_page_shows_trials_metrics_colours_and_filters(evaluated):
    client, _ = evaluated
    page = client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    html = page.text
    rid = ids(client)[TEA]
    assert f'href="/recordings/{rid}"' in html and "making_tea" in html and "129.9 s" in html
    assert "not a rosbag2 metadata file" in html  # the broken recording, with its error
    assert 'class="grade-' in html and "1: 100 %" in html
    assert 'value="dragan"' in html  # the estimator choice
    filtered = client.get("/", params={"scenario": "making_tea"}).text
    assert "small_bag" not in filtered and TEA in filtered
    assert "small_bag" in client.get("/", params={"scenario": ""}).text  # the form's "all"


def test_the_trial_page_shows_steps_thumbnails_metrics_figures_and_the_dashboard_link(evaluated):
    client, job = evaluated
    rid = ids(client)[TEA]
    html = client.get(f"/recordings/{rid}").text
    assert f'src="/api/recordings/{rid}/steps/0/thumbnails/trigger"' in html
    assert f'src="/api/recordings/{rid}/steps/1/thumbnails/first_grasp"' in html
    assert f'src="/api/recordings/{rid}/steps/0/belief.svg"' in html and html.count('<table class="metrics">') == 2
    assert f'href="{DASHBOARD}/?recording={TEA}&amp;step=1"' in html
    assert f'data-labels="/api/recordings/{rid}/steps/0/labels"' in html and 'value="10.8"' in html
    assert job["id"] in html


def test_the_report_page_shows_tables_figures_and_downloads(evaluated, client):
    assert "No evaluation has finished yet" in client.get("/report").text
    evaluated_client, job = evaluated
    html = evaluated_client.get("/report").text
    for fmt in ("csv", "json", "md", "tex", "html"):
        assert f'href="/api/reports/{job["id"]}/{fmt}"' in html
    assert f'src="/api/reports/{job["id"]}/figures/runtime.svg"' in html
    assert f'src="/api/reports/{job["id"]}/figures/distance/dragan.svg"' in html
    assert "water container" in html and "TCP ≤ 8 s" in html
    assert "Not found" in evaluated_client.get("/report", params={"job": "0123456789abcdef"}).text


def test_pages_show_friendly_error_pages(client):
    for url, status in (
        ("/recordings/0000000000000000", 404),
        ("/nowhere", 404),
        ("/recordings/..%2F..%2Fetc%2Fpasswd", 404),
    ):
        response = client.get(url)
        assert response.status_code == status and response.headers["content-type"].startswith("text/html")
        assert "Back to the trial list" in response.text and "Traceback" not in response.text


def test_internal_errors_are_reported_without_a_stack_trace(folder, db, cache, monkeypatch):
    def broken(*args):
        raise RuntimeError("a bug with secret internals")

    monkeypatch.setattr(api, "summary_of", broken)
    monkeypatch.setattr(pages, "detail_of", broken)
    with client_for(folder, db, cache, raise_server_exceptions=False) as c:
        body = assert_error(c.get("/api/recordings"), 500, "internal error")
        assert "secret" not in json.dumps(body)
        page = c.get(f"/recordings/{recording_id(folder.resolve(), folder.resolve() / TEA)}")
        assert page.status_code == 500 and "Something went wrong" in page.text
        assert "secret" not in page.text and "Traceback" not in page.text


# -- security ------------------------------------------------------------------------------------------------------


@pytest.fixture
def token_client(folder, db, cache):
    with client_for(
        folder, db, cache, token=TOKEN, base_url="http://lab-pc.local:8000", client=("192.168.1.20", 40000)
    ) as c:
        yield c


def test_with_a_token_every_request_needs_it(token_client):
    c = token_client
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}):
        response = c.get("/api/recordings", headers=headers)
        assert_error(response, 401, "access token")
        assert response.headers["www-authenticate"] == "Bearer"
    assert_error(c.get("/api/recordings", params={"token": "wrong"}), 401, "wrong access token")
    assert c.get("/api/recordings", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    assert c.get("/api/openapi.json").status_code == 401
    page = c.get("/")
    assert (
        page.status_code == 401
        and "guider-viz serve printed" in page.text
        and page.headers["content-type"].startswith("text/html")
    )
    assert c.get("/static/app.js").status_code == 401


def test_the_token_in_the_address_sets_a_cookie_and_is_dropped_from_the_address(token_client):
    c = token_client
    response = c.get("/", params={"token": TOKEN, "scenario": "making_tea"}, follow_redirects=False)
    assert response.status_code == 303 and response.headers["location"] == "/?scenario=making_tea"
    cookie = response.headers["set-cookie"]
    assert f"{COOKIE}={TOKEN}" in cookie and "HttpOnly" in cookie and "SameSite=strict" in cookie
    followed = c.get(response.headers["location"])  # the client keeps the cookie
    assert followed.status_code == 200 and TEA in followed.text
    assert c.get("/api/recordings").status_code == 200
    c.cookies.clear()
    assert c.get("/api/recordings").status_code == 401
    c.cookies.set(COOKIE, "wrong")
    assert c.get("/api/recordings").status_code == 401


def test_the_openapi_schema_declares_the_token_when_there_is_one(token_client, client):
    schema = token_client.get("/api/openapi.json", headers={"Authorization": f"Bearer {TOKEN}"}).json()
    assert schema["components"]["securitySchemes"]["token"] == {"type": "http", "scheme": "bearer"}
    assert schema["security"] == [{"token": []}]
    assert "security" not in client.get("/api/openapi.json").json()


def test_without_a_token_only_loopback_clients_and_host_names_are_served(folder, db, cache):
    with client_for(folder, db, cache) as c:
        assert c.get("/api/recordings", headers={"Host": "localhost:8000"}).status_code == 200
        assert c.get("/api/recordings", headers={"Host": "[::1]:8000"}).status_code == 200
        assert_error(c.get("/api/recordings", headers={"Host": "evil.example:8000"}), 403, "not a loopback name")
    with client_for(folder, db, cache, client=("192.168.1.20", 40000)) as c:
        assert_error(c.get("/api/recordings"), 403, "only answers its own machine")


def test_cross_origin_writes_are_refused(client):
    url = labels_url(client)
    assert_error(client.patch(url, json={"name": "x"}, headers={"Origin": "http://evil.example"}), 403, "cross-origin")
    assert_error(client.post("/api/evaluations", json={}, headers={"Origin": "null"}), 403)
    assert client.patch(url, json={"name": "x"}, headers={"Origin": "http://127.0.0.1"}).status_code == 200


def test_request_bodies_are_limited(client):
    url = labels_url(client)
    big = json.dumps({"name": "x" * MAX_BODY_BYTES})
    assert_error(client.patch(url, content=big, headers={"Content-Type": "application/json"}), 413, "larger than")

    def chunks():  # no Content-Length: the limit holds for streamed bodies too
        for _ in range(MAX_BODY_BYTES // 1024 + 2):
            yield b" " * 1024

    assert_error(client.patch(url, content=chunks(), headers={"Content-Type": "application/json"}), 413)
    just_under = json.dumps({"name": "x" * 300}).ljust(MAX_BODY_BYTES)
    assert_error(client.patch(url, content=just_under, headers={"Content-Type": "application/json"}), 422)


def test_writes_must_send_json(client):
    url = labels_url(client)
    for content_type in ("text/plain", "application/x-www-form-urlencoded"):
        response = client.patch(url, content='{"name": "x"}', headers={"Content-Type": content_type})
        assert_error(response, 415, "application/json")


def test_responses_carry_security_headers(client):
    for url in ("/", "/api/recordings", "/api/recordings/nope", "/static/app.js"):
        headers = client.get(url).headers
        assert "default-src 'self'" in headers["content-security-policy"]
        assert headers["x-content-type-options"] == "nosniff" and headers["referrer-policy"] == "no-referrer"


def test_the_access_token_rules():
    assert access_token("127.0.0.1", None) is None
    assert access_token("localhost", None) is None
    assert access_token("::1", "given") == "given"
    generated = access_token("0.0.0.0", None)
    assert generated and len(generated) >= 32 and generated != access_token("0.0.0.0", None)
    with pytest.raises(ValueError):
        access_token("0.0.0.0", "  ")


# -- openapi and the serve command ---------------------------------------------------------------------------------


def test_every_api_route_is_documented_with_models(client):
    schema = client.get("/api/openapi.json").json()
    operations = {(m.upper(), p) for p, ops in schema["paths"].items() for m in ops}
    routes = {(m, r.path) for r in api.router.routes for m in r.methods}
    assert routes == operations and len(operations) == 16
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            assert op["responses"]["422"]["content"]["application/json"]["schema"]["$ref"].endswith("/ErrorOut")
            ok = next(r for code, r in op["responses"].items() if code.startswith("2"))
            assert ok.get("content"), (method, path)
    assert set(schema["components"]["schemas"]) >= {
        "LabelsIn",
        "LabelsOut",
        "StepIn",
        "StepDeletedOut",
        "RecordingDetail",
        "JobOut",
        "ErrorOut",
    }


def test_serve_starts_the_dashboard_and_the_web_app_and_prints_both_addresses(folder, db, monkeypatch, capsys):
    started = {}

    class FakeDashboard:
        def __init__(self, paths, options):
            started["dashboard"] = (len(paths), options.host, options.port)
            self.url = f"http://{options.host}:{options.port}"
            self.server = type("S", (), {"get_port": lambda _: options.port})()

        def stop(self):
            started["stopped"] = True

    def fake_run(server):
        started["web"] = (server.config.host, server.config.port)
        with TestClient(server.config.app, **LOCAL) as c:  # the app serves the folder and links the dashboard
            if server.config.host == "127.0.0.1":
                started["link"] = c.get(f"/api/recordings/{ids(c)[TEA]}").json()["dashboard_url"]

    monkeypatch.setattr("guider_viz.dashboard.app.Dashboard", FakeDashboard)
    monkeypatch.setattr("uvicorn.Server.run", fake_run)
    parser = argparse.ArgumentParser()
    web_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["serve", str(folder), "--db", str(db), "--viser-port", "8099"])
    assert (args.host, args.port, args.token) == ("127.0.0.1", 8000, None)
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "web app:      http://127.0.0.1:8000/\n" in out and "3D dashboard: http://127.0.0.1:8099/" in out
    assert started["dashboard"] == (3, "127.0.0.1", 8099) and started["stopped"]
    assert started["web"] == ("127.0.0.1", 8000) and started["link"] == f"http://127.0.0.1:8099/?recording={TEA}"

    args = parser.parse_args(["serve", str(folder), "--db", str(db), "--host", "0.0.0.0", "--port", "9000"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert f"http://{socket.gethostname()}:9000/?token=" in out and "stays on 127.0.0.1" in out
    assert started["dashboard"][1] == "127.0.0.1"  # never off loopback


def test_serve_refuses_a_folder_without_recordings(tmp_path):
    from guider_viz.errors import GuiderVizError

    with pytest.raises(GuiderVizError, match="no recordings"):
        web_cli.serve(tmp_path)


def test_the_printed_address_of_a_wildcard_host_is_one_a_browser_opens():
    from guider_viz.web.cli import _url

    assert _url("0.0.0.0", 8000, "t") == f"http://{socket.gethostname()}:8000/?token=t"
    assert _url("::", 8000) == f"http://{socket.gethostname()}:8000/"
    assert _url("127.0.0.1", 8000) == "http://127.0.0.1:8000/"
