"""The built wheel carries the web app's templates and assets: `pip install .` then `serve` works
without the source checkout (the templates are found inside the installed package)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import PROJECT_ROOT, write_small_recording

#: Runs inside the installed copy only (the checkout is not on sys.path): a page and an asset.
_SERVE_FROM_INSTALL = """
import json, sys
sys.path.insert(0, sys.argv[2])
from pathlib import Path
from fastapi.testclient import TestClient
import guider_viz
from guider_viz.web.app import create_app
from guider_viz.web.templating import STATIC_DIR, WEB_DIR
folder = Path(sys.argv[1])
with TestClient(create_app(folder, folder / "labels.sqlite"), base_url="http://127.0.0.1",
                client=("127.0.0.1", 50000)) as client:
    page, asset = client.get("/"), client.get("/static/style.css")
print(json.dumps({"package": guider_viz.__file__, "web": str(WEB_DIR), "static": str(STATIC_DIR),
                  "page": page.status_code, "page_text": page.text[:2000], "asset": asset.status_code}))
"""


#: What a wheel is built from: the checkout without its environments, caches and generated data.
_NOT_SOURCES = shutil.ignore_patterns(
    ".git",
    ".venv",
    "build",
    "*.egg-info",
    "__pycache__",
    "generated",
    ".guider_cache",
    ".hypothesis",
    "tests",
    "benchmarks",
)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    source = tmp_path_factory.mktemp("source") / "guider-viz"
    shutil.copytree(PROJECT_ROOT, source, ignore=_NOT_SOURCES)  # setuptools writes build/ into the tree it builds
    out = tmp_path_factory.mktemp("wheel")
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(out), str(source)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, build.stderr
    (path,) = out.glob("guider_viz-*.whl")
    return path


def test_the_wheel_holds_templates_assets_and_scenarios(wheel: Path):
    names = set(zipfile.ZipFile(wheel).namelist())
    for template in (PROJECT_ROOT / "web").glob("*.html"):
        assert f"guider_viz/site_web/{template.name}" in names
    for asset in (PROJECT_ROOT / "static").iterdir():
        assert f"guider_viz/site_static/{asset.name}" in names
    assert {"guider_viz/py.typed", "guider_viz/sim/scenarios/making_tea.toml"} <= names


def test_serve_from_the_installed_wheel_finds_its_pages(wheel: Path, tmp_path: Path):
    target = tmp_path / "site"
    install = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert install.returncode == 0, install.stderr
    folder = tmp_path / "recordings"
    write_small_recording(folder / "small_bag")
    run = subprocess.run(
        [sys.executable, "-I", "-c", _SERVE_FROM_INSTALL, str(folder), str(target)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    seen = json.loads(run.stdout.strip().splitlines()[-1])
    assert seen["package"].startswith(str(target))
    assert seen["web"].startswith(str(target)) and seen["static"].startswith(str(target))
    assert seen["page"] == 200 and "small_bag" in seen["page_text"]
    assert seen["asset"] == 200
