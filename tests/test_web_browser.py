"""The web app in a real browser: a uvicorn server on a free port and headless Chromium (Debian's) via playwright.

Open the trial list with the access token in the address (it becomes a cookie), sort and filter it, follow a
trial, see a label changed through the API after a reload, save one through the page's form, run an
evaluation from the page and download its report.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import threading
import time

import httpx
import pytest
import uvicorn

from guider_viz.cache import ResultCache
from guider_viz.web.app import create_app

from browser import browser, free_port
from conftest import write_small_recording

pytest.importorskip("playwright.sync_api")
if shutil.which("chromium") is None:
    pytest.skip("Debian's chromium is not installed", allow_module_level=True)

TEA = "making_tea_trial1"
TOKEN = "browser-token"
START_NS = 1772445600000000000


@pytest.fixture(scope="module")
def base_url(tmp_path_factory, sample_dir):
    """A running server over a sample trial and a tiny recording, with an access token."""
    root = tmp_path_factory.mktemp("browser")
    folder = root / "recordings"
    (folder / TEA).mkdir(parents=True)
    for f in (sample_dir / TEA).iterdir():
        (folder / TEA / f.name).symlink_to(f.resolve())
    write_small_recording(folder / "small_bag")
    app = create_app(
        folder,
        root / "labels.sqlite",
        token=TOKEN,
        cache=ResultCache(root / "cache"),
        dashboard_url="http://127.0.0.1:8080",
    )
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=free_port(), log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    for _ in range(200):
        if server.started:
            break
        time.sleep(0.05)
    assert server.started, "uvicorn did not start"
    yield f"http://127.0.0.1:{server.config.port}"
    server.should_exit = True
    thread.join(timeout=30)


@pytest.fixture(scope="module")
def api(base_url):
    with httpx.Client(base_url=base_url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60) as client:
        yield client


@pytest.fixture(scope="module")
def chromium():
    with browser() as b:
        yield b


@pytest.fixture
def page(chromium, base_url):
    """A fresh browser context that has opened the address with the token once (so it holds the cookie)."""
    context = chromium.new_context(accept_downloads=True, viewport={"width": 1400, "height": 900})
    page = context.new_page()
    page.errors = []
    page.on("pageerror", lambda error: page.errors.append(str(error)))
    page.on("console", lambda message: page.errors.append(message.text) if message.type == "error" else None)
    page.goto(f"{base_url}/?token={TOKEN}")
    yield page
    context.close()


def ids(api) -> dict[str, str]:
    return {r["name"]: r["id"] for r in api.get("/api/recordings").json()}


def visible_rows(page) -> list[str]:
    return page.locator("#trials tbody tr:visible td:nth-child(3) a").all_inner_texts()


def test_the_token_in_the_address_becomes_a_cookie_and_leaves_the_address(page, base_url, chromium):
    assert page.url == f"{base_url}/"
    cookies = {c["name"]: c for c in page.context.cookies()}
    assert cookies["guider_viz_token"]["httpOnly"] and cookies["guider_viz_token"]["sameSite"] == "Strict"
    stranger = chromium.new_page()
    try:
        stranger.goto(base_url + "/")
        assert "Access token needed" in stranger.content()
    finally:
        stranger.close()


def test_the_trial_list_sorts_filters_and_leads_to_a_trial(page, base_url, api):
    assert sorted(visible_rows(page)) == [TEA, "small_bag"]
    page.get_by_role("columnheader", name="Duration").click()
    assert visible_rows(page) == ["small_bag", TEA]
    page.get_by_role("columnheader", name="Duration").click()
    assert visible_rows(page) == [TEA, "small_bag"]
    page.get_by_label("Filter").fill("small")
    assert visible_rows(page) == ["small_bag"]
    page.get_by_label("Filter").fill("")
    page.get_by_label("Scenario").select_option("making_tea")
    page.wait_for_url("**/?scenario=making_tea")
    assert visible_rows(page) == [TEA]

    page.get_by_role("link", name=TEA).click()
    rid = ids(api)[TEA]
    page.wait_for_url(f"{base_url}/recordings/{rid}")
    assert page.locator("h1").inner_text() == TEA
    assert page.locator("section.step h2").all_inner_texts() == ["Step 1 · tea bag", "Step 2 · water container"]
    thumbnails = page.locator(".thumbs img")
    assert thumbnails.count() == 4
    for i in range(4):
        thumbnails.nth(i).scroll_into_view_if_needed()
        page.wait_for_function("img => img.complete && img.naturalWidth > 0", arg=thumbnails.nth(i).element_handle())
        assert thumbnails.nth(i).evaluate("img => img.naturalWidth") == 320
    link = page.get_by_role("link", name="Open step in 3D").nth(1)  # step 2's
    assert link.get_attribute("href") == f"http://127.0.0.1:8080/?recording={TEA}&step=2"
    assert page.errors == []


def test_a_label_changed_through_the_api_shows_after_a_reload(page, base_url, api):
    rid = ids(api)[TEA]
    page.goto(f"{base_url}/recordings/{rid}")
    assert page.locator("#step-1 .step-name").inner_text() == "water container"
    changed = api.patch(f"/api/recordings/{rid}/steps/1/labels", json={"name": "kettle"})
    assert changed.status_code == 200, changed.text
    page.reload()
    assert page.locator("#step-1 .step-name").inner_text() == "kettle"
    assert page.errors == []


def test_the_label_form_saves_exact_times_through_the_api(page, base_url, api):
    rid = ids(api)[TEA]
    page.goto(f"{base_url}/recordings/{rid}")
    form = page.locator("#step-0 form.label-form")
    form.get_by_label("Name").fill("green tea bag")
    form.get_by_label("Trigger (s)").fill("10.123456789")
    with page.expect_navigation():
        form.get_by_role("button", name="Save").click()
    assert page.locator("#step-0 .step-name").inner_text() == "green tea bag"
    labels = api.get(f"/api/recordings/{rid}/steps/0/labels").json()
    assert labels["trigger_ns"] == str(START_NS + 10_123_456_789)  # exact: no float on the way
    assert labels["first_grasp_ns"] == "1772445650940000000"  # untouched fields stay
    form = page.locator("#step-0 form.label-form")
    form.get_by_label("First grasp (s)").fill("1.0")  # before the trigger: refused, with the reason
    form.get_by_role("button", name="Save").click()
    status = form.locator(".status")
    status.filter(has_text="before the trigger").wait_for()
    assert api.get(f"/api/recordings/{rid}/steps/0/labels").json()["first_grasp_ns"] == "1772445650940000000"
    assert [e for e in page.errors if "422" not in e] == []  # the refused request is the only console error


def test_an_evaluation_started_on_the_page_shows_metrics_and_its_report_downloads(page, base_url, api, tmp_path):
    rid = ids(api)[TEA]
    page.goto(f"{base_url}/recordings/{rid}")
    assert "Not evaluated yet" in page.content()
    page.locator("form.evaluate").get_by_role("button", name="Evaluate").click()
    page.get_by_text("Metrics from evaluation").wait_for(timeout=120_000)  # the page reloads when it is done
    assert page.locator("#step-0 table.metrics tbody tr").count() == 1
    assert page.locator("#step-0 table.metrics td.grade-good").count() >= 1
    page.locator("#step-0 figure.belief img").scroll_into_view_if_needed()
    page.wait_for_function(
        "img => img.complete && img.naturalWidth > 0", arg=page.locator("#step-0 figure.belief img").element_handle()
    )

    page.get_by_role("link", name="Report").click()
    page.wait_for_url(f"{base_url}/report")
    assert page.locator("table.report").first.locator("tbody tr").count() == 2  # making_tea and overall
    downloads = {}
    for name in ("CSV", "JSON"):
        with page.expect_download() as info:
            page.get_by_role("link", name=name, exact=True).click()
        target = tmp_path / info.value.suggested_filename
        info.value.save_as(target)
        downloads[name] = target.read_text()
    names = [api.get(f"/api/recordings/{rid}/steps/{i}/labels").json()["name"] for i in (0, 1)]
    rows = list(csv.DictReader(io.StringIO(downloads["CSV"])))
    assert [(r["scenario"], r["step"], r["estimator"]) for r in rows] == [("making_tea", n, "guider") for n in names]
    assert all(r["status"] == "ok" and float(r["tcp_s"]) > 0 for r in rows)
    assert json.loads(downloads["JSON"])["estimators"] == ["guider"]
    assert page.errors == []


def test_evaluate_the_trials_listed_sends_only_the_rows_the_filter_shows(page, api):
    page.get_by_label("Filter").fill("small")
    assert visible_rows(page) == ["small_bag"]
    with page.expect_request(lambda r: r.url.endswith("/api/evaluations") and r.method == "POST") as request:
        page.locator("form.evaluate").get_by_role("button", name="Evaluate").click()
    assert json.loads(request.value.post_data)["recordings"] == [ids(api)["small_bag"]]
