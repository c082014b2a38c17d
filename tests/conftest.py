"""Shared fixtures: paths to the real data beside the project, small recordings written per test."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from guider_viz.geometry import make_transform, rotation_about_axis
from guider_viz.recording import RecordingWriter
from guider_viz.types import CameraIntrinsics, StampedTransform

PROJECT_ROOT = Path(__file__).resolve().parents[1]
REAL_DATA = PROJECT_ROOT.parent / "shared" / "data" / "real"

# CI (.ci/run sets CI) draws the same property-test examples on every run, so what lands is what was tested; a local
# run draws new ones each time, and a failure prints the seed that reproduces it.
settings.register_profile("ci", derandomize=True, database=None)
if os.environ.get("CI"):
    settings.load_profile("ci")


def real_data(*parts: str) -> Path:
    """A path under ../shared/data/real, or skip the test (with the reason) when it is absent."""
    path = REAL_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real data not available: {path}")
    return path


def wait_for(condition, timeout_s: float = 180.0, what: str = "condition"):
    """Poll until ``condition()`` is truthy (a busy machine: generous, but it waits for state, not time)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


SMALL = CameraIntrinsics(64, 48, 50.0, 50.0, 31.5, 23.5)
T0 = 1_700_000_000_000_000_000


def write_small_recording(
    path: Path,
    n: int = 10,
    period_ns: int = 100_000_000,
    *,
    color_encoding: str = "rgb8",
    depth_encoding: str = "16UC1",
    compression: str = "zstd",
    color_topic: str = "/camera/camera/color/image_raw",
    depth_topic: str = "/camera/camera/aligned_depth_to_color/image_raw",
    chunk_size: int = 1 << 20,
) -> dict:
    """A recording with every role: images, camera info, joint states, Joy, TF; returns what was written."""
    rng = np.random.default_rng(0)
    written = {"rgb": [], "depth": [], "times": []}
    with RecordingWriter(path, compression=compression, chunk_size=chunk_size) as w:
        for i in range(n):
            t = T0 + i * period_ns
            rgb = rng.integers(0, 255, (SMALL.height, SMALL.width, 3), dtype=np.uint8)
            depth = (0.3 + 0.01 * i + rng.random((SMALL.height, SMALL.width)) * 0.5).astype(np.float32)
            w.write_color(color_topic, t, "camera_color_optical_frame", rgb, color_encoding)
            w.write_depth(depth_topic, t, "camera_color_optical_frame", depth, depth_encoding)
            w.write_camera_info("/camera/camera/color/camera_info", t, "camera_color_optical_frame", SMALL)
            w.write_joint_state("/joint_states", t, ["j1", "j2"], [0.1 * i, -0.2 * i])
            w.write_joy("/joy", t, [0.0, 0.0], [1 if i in (3, 4) else 0, 1 if i == 7 else 0])
            T = make_transform(rotation_about_axis([0, 0, 1], 0.1 * i), [0.05 * i, 0, 0.5])
            w.write_transforms("/tf", t, [StampedTransform(t, "base", "hand", T)])
            written["rgb"].append(rgb)
            written["depth"].append(depth)
            written["times"].append(t)
        w.write_transforms(
            "/tf_static", T0, [StampedTransform(T0, "hand", "camera", make_transform(np.eye(3), [0, 0, 0.1]))]
        )
        w.write_string("/robot_description", T0, "<robot name='r'/>")
    return written


@pytest.fixture
def small_recording(tmp_path: Path) -> tuple[Path, dict]:
    path = tmp_path / "small_bag"
    return path, write_small_recording(path)


def _drives_chromium_or_ray(module) -> bool:
    """Whether a test module starts Chromium or a Ray cluster (tens of seconds per test, much of it waiting)."""
    from browser import browser, chromium_path

    names = vars(module)
    return names.get("browser") is browser or names.get("chromium_path") is chromium_path or "ray_engine" in names


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Order the test files for make test's xdist workers (``--dist loadfile --no-loadscope-reorder``, a file at a
    time in this order): the files that do not need the sample first, so both workers have work while it is
    generated; then the longest ones (Chromium, Ray) first, so no worker finishes long before the other; then more
    tests first. A stable sort: each file's tests keep their order."""
    needs_sample: set[Path] = set()
    long_running: set[Path] = set()
    count: dict[Path, int] = {}
    for item in items:
        count[item.path] = count.get(item.path, 0) + 1
        if "sample_dir" in getattr(item, "fixturenames", ()):
            needs_sample.add(item.path)
        if isinstance(item, pytest.Function) and _drives_chromium_or_ray(item.module):
            long_running.add(item.path)
    items.sort(key=lambda item: (item.path in needs_sample, item.path not in long_running, -count[item.path]))


@pytest.fixture(scope="session")
def sample_dir() -> Path:
    """The bundled sample recordings (sample_data/generated), generated on first use in about two minutes."""
    from guider_viz.sim.sample import generate_sample_data

    out = PROJECT_ROOT / "sample_data" / "generated"
    generate_sample_data(PROJECT_ROOT / "sample_data" / "trials.toml", out)
    return out
