"""Refresh docs/dashboard.png: the sample dashboard in headless Chromium with a step open (its replay drawn).

    python scripts/dashboard_screenshot.py [--out docs/dashboard.png] [--seconds-after-trigger 6]

Uses the sample (sample_data/generated), a throw-away label store (the ground truth is shown) and the default
replay cache; Chromium as the browser tests use it (tests/browser.py).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from browser import browser, free_port  # noqa: E402
from conftest import wait_for  # noqa: E402

from guider_viz.cache import default_cache_dir  # noqa: E402
from guider_viz.dashboard.app import Dashboard, dashboard_options  # noqa: E402

TRIAL = ROOT / "sample_data" / "generated" / "making_tea_trial1"
WAIT_S = 600.0  # a busy machine: the replay and the first software-WebGL frames take minutes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "dashboard.png")
    parser.add_argument("--seconds-after-trigger", type=float, default=6.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        options = dashboard_options(
            [TRIAL], "127.0.0.1", free_port(), None, Path(scratch) / "labels.sqlite", default_cache_dir()
        )
        dashboard = Dashboard([TRIAL], options)
        try:
            with browser() as b:
                page = b.new_page(viewport={"width": 1600, "height": 1000})
                page.goto(dashboard.url)
                page.wait_for_selector("text=Timeline", timeout=300_000)
                tab = wait_for(lambda: next(iter(dashboard.tabs()), None), WAIT_S, "the tab")
                panel = wait_for(lambda: tab._panel, WAIT_S, "the step panel")
                window = panel.trial.windows()[0]
                tab._timeline.seek(window.trigger_ns + int(args.seconds_after_trigger * 1e9))
                wait_for(lambda: panel._view is not None and panel._view.replay is not None, WAIT_S, "step 1's replay")
                wait_for(lambda: panel.plot.time_at(0.5) is not None, WAIT_S, "the belief plot")
                page.wait_for_timeout(8000)  # the 3D view's meshes and point cloud reach a software-WebGL frame
                for close in page.locator(".mantine-Notification-closeButton").all():  # "software WebGL" toast
                    close.click()
                page.wait_for_timeout(1000)
                args.out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(args.out))
        finally:
            dashboard.stop()
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
