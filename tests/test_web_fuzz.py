"""Fuzz the REST API from its own OpenAPI schema with schemathesis: no request, valid or not, gets a server error,
and every response matches the schema (status codes, content types, bodies).

The app serves a tiny recording, a broken one and a JPEG decompression bomb (its frames' headers claim
32767x32767 pixels) with an access token (so the token path is fuzzed too);
generated recording and evaluation ids are swapped for real ones half of the time, so the fuzzing reaches
past the 404s. Bounded: a few dozen examples per operation.
"""

from __future__ import annotations

import hypothesis.strategies as st
import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode
from schemathesis.specs.openapi.checks import negative_data_rejection

from guider_viz.cache import ResultCache
from guider_viz.evaluation import EvaluationConfig
from guider_viz.web import api
from guider_viz.web.app import create_app
from guider_viz.web.catalog import recording_id

from bombs import CLAIMED, jpeg_claiming, write_image_bomb
from conftest import write_small_recording

TOKEN = "fuzz-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
EXAMPLES = 30
# Schema-valid labels may still be refused with 422 (a time outside the recording, a grasp before the trigger, an
# unknown recording id), and schema-invalid bodies may be too large (413) before they are found invalid.
CONFIG = schemathesis.Config.from_str("""
[checks]
positive_data_acceptance.expected-statuses = ["2xx", "401", "403", "404", "409", "422", "429"]
negative_data_rejection.expected-statuses = [
  "400", "401", "403", "404", "405", "406", "409", "413", "415", "422", "428", "429",
]
""")
# The list's only input is a free-text filter that every string passes, so "negative" values (nulls) are valid
# once serialised. The same holds for the agreement's optional reviewer (a name): a "negative" array of one name
# serialises to the valid query ``reviewer=name`` (seen with another draw of examples, when the other mutation was
# the Authorization header's, which the fixed token replaces). Their other checks (no 5xx, documented responses)
# still run.
LENIENT = {
    ("GET", "/api/recordings"): [negative_data_rejection],
    ("GET", "/api/recordings/{rid}/agreement"): [negative_data_rejection],
}


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    """The app, running (its lifespan held open by a TestClient) for the whole module."""
    root = tmp_path_factory.mktemp("fuzz")
    folder = root / "recordings"
    write_small_recording(folder / "small_bag")
    (folder / "broken").mkdir()
    (folder / "broken" / "metadata.yaml").write_text("not yaml: [")
    write_image_bomb(folder / "bomb.mcap", jpeg_claiming(CLAIMED, CLAIMED))
    app = create_app(folder, root / "labels.sqlite", token=TOKEN, cache=ResultCache(root / "cache"))
    with TestClient(app):
        yield app


@pytest.fixture(scope="module")
def web_schema(app):
    state = app.state.web
    folder = state.catalog.folder
    real_ids = [recording_id(folder, folder / name) for name in ("small_bag", "broken", "bomb.mcap")]
    job = state.jobs.submit(state.catalog.entries(), EvaluationConfig())

    async def requests_only(scope, receive, send):
        """The app without its lifespan, which the fixture runs (schemathesis would restart it per test)."""
        if scope["type"] == "lifespan":
            raise RuntimeError("the lifespan is run by the app fixture")
        await app(scope, receive, send)

    schema = schemathesis.openapi.from_asgi("/api/openapi.json", requests_only, config=CONFIG, headers=AUTH)

    @schema.hook
    def flatmap_path_parameters(context, path_parameters):
        """Half of the time, generated ids that fit the schema are replaced by real ones (a recording, the
        evaluation, a step within range); ids that do not fit it stay, so negative cases stay negative."""
        if not path_parameters:
            return st.just(path_parameters)
        real = dict(path_parameters)
        rid, job_id, index = (path_parameters.get(k) for k in ("rid", "job_id", "index"))
        if isinstance(rid, str) and len(rid) <= 64:
            real["rid"] = real_ids[len(rid) % len(real_ids)]
        if isinstance(job_id, str) and len(job_id) <= 64:
            real["job_id"] = job.id
        if isinstance(index, int) and not isinstance(index, bool) and 0 <= index <= api.MAX_STEP_INDEX:
            real["index"] = index % 3
        return st.sampled_from([path_parameters, real])

    return schema


# One test per operation, listed from the router (schemathesis' own pytest loader does not run under pytest 9).
OPERATIONS = [(method, route.path) for route in api.router.routes for method in sorted(route.methods)]


@pytest.mark.parametrize("method, path", OPERATIONS, ids=[f"{m} {p}" for m, p in OPERATIONS])
@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
def test_no_request_gets_a_server_error_or_an_undocumented_response(web_schema, method, path, mode):
    operation = web_schema[path][method]

    @given(case=operation.as_strategy(generation_mode=mode))
    @settings(
        max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True, database=None
    )
    def fuzz(case):
        case.call_and_validate(headers=AUTH, excluded_checks=LENIENT.get((method, path), []))

    fuzz()


def test_the_fuzzed_app_still_answers(app):
    """After the fuzzing (and whatever it wrote), the app still lists both recordings."""
    with TestClient(app) as client:
        listed = client.get("/api/recordings", headers=AUTH).json()
    assert sorted(r["name"] for r in listed) == ["bomb.mcap", "broken", "small_bag"]


def test_a_thumbnail_of_a_bomb_is_refused_before_decoding(tmp_path):
    """The thumbnail endpoint reads frames through the recording's image limits (the CameraInfo's 64x48).

    On an app of its own: the fuzzed one may have deleted the bomb's steps (DELETE is among the operations).
    """
    folder = tmp_path / "recordings"
    write_image_bomb(folder / "bomb.mcap", jpeg_claiming(CLAIMED, CLAIMED))
    app = create_app(folder, tmp_path / "labels.sqlite", token=TOKEN, cache=ResultCache(tmp_path / "cache"))
    rid = recording_id(folder, folder / "bomb.mcap")
    with TestClient(app) as client:
        response = client.get(f"/api/recordings/{rid}/steps/0/thumbnails/trigger", headers=AUTH)
    assert response.status_code == 409
    assert "JPEG header claims 32767x32767 pixels, larger than the camera info's 64x48" in response.json()["error"]
