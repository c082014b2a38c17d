"""Dashboard benchmark: scrub latency and playback rate with a real browser connected.

Scrub: the median time from moving a tab's slider to its scene being updated on the
server (new 640x480 point cloud, robot, candidate labels, plot cursor: every message
queued for the browser). Playback: scene updates per second at 1x and the share of
recorded camera frames shown. Needs the sample data and Debian's chromium.

    python benchmarks/bench_dashboard.py [--scrubs 40] [--play-s 8]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from browser import browser, free_port  # noqa: E402

from guider_viz.dashboard.app import Dashboard, DashboardOptions  # noqa: E402
from guider_viz.sim.sample import generate_sample_data  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scrubs", type=int, default=40)
    parser.add_argument("--play-s", type=float, default=8.0)
    args = parser.parse_args()
    samples = ROOT / "sample_data" / "generated"
    generate_sample_data(ROOT / "sample_data" / "trials.toml", samples)
    with tempfile.TemporaryDirectory() as tmp:
        dashboard = Dashboard([samples / "making_tea_trial1"],
                              DashboardOptions(port=free_port(), db_path=Path(tmp) / "labels.sqlite", cache_dir=Path(tmp) / "cache"))
        try:
            with browser() as b:
                page = b.new_page(viewport={"width": 1280, "height": 800})
                page.goto(dashboard.url)
                page.wait_for_selector("text=Timeline", timeout=60_000)
                while not dashboard.tabs() or dashboard.tabs()[0]._panel is None:
                    time.sleep(0.1)
                tab = dashboard.tabs()[0]
                while "candidates" not in tab._panel.metrics.content:
                    time.sleep(0.2)
                rec = tab._scene.session.recording
                rng = np.random.default_rng(0)
                frames = rng.integers(0, len(rec.color), size=args.scrubs)
                latencies = []
                for i in frames:
                    t = int(rec.color.times_ns[i])
                    start = time.perf_counter()
                    tab._timeline.seek(t)  # the slider's update handler redraws the scene synchronously
                    latencies.append(time.perf_counter() - start)
                print(f"scrub to a new 640x480 frame: median {statistics.median(latencies) * 1e3:.1f} ms, "
                      f"p90 {np.percentile(latencies, 90) * 1e3:.1f} ms over {len(latencies)} moves (target <= 100 ms)")

                updates: list[tuple[float, int]] = []
                original = tab._scene.update

                def counting(t_ns: int) -> None:
                    original(t_ns)
                    updates.append((time.perf_counter(), tab._scene._frame_index or 0))

                tab._scene.update = counting
                tab._timeline.seek(rec.start_ns + 60 * 10**9)
                updates.clear()
                t0_ns = tab._timeline.t_ns
                tab._timeline.toggle()
                time.sleep(args.play_s)
                tab._timeline.toggle()
                played_s = (tab._timeline.t_ns - t0_ns) / 1e9
                wall = updates[-1][0] - updates[0][0] if len(updates) > 1 else float("nan")
                frames_shown = len({f for _, f in updates})
                recorded = int(np.sum((rec.color.times_ns >= t0_ns) & (rec.color.times_ns < tab._timeline.t_ns)))
                print(f"playback at 1x: {len(updates) / wall:.1f} scene updates/s; {played_s:.2f} s of recording in "
                      f"{wall:.2f} s wall (ratio {played_s / wall:.3f}); camera frames shown {frames_shown}/{recorded} recorded")
        finally:
            dashboard.stop()


if __name__ == "__main__":
    main()
