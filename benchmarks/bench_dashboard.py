"""Dashboard benchmark with a real browser connected: labelling latencies, tab and recording switch, scrub, playback.

Labelling (issue 17's targets, for an idle machine): first tab until its step panel shows (<= 5 s); a label
button clicked in Chromium until its confirmation shows in the page (<= 200 ms); a label changed by another
writer (the web app, the CLI) until the page shows it (<= 1 s); "trigger here" until the page shows the
recomputing state with the old metrics greyed; switching recording until its scene is drawn (<= 2 s). The
baseline measured in the same run is one label write to the SQLite store (what any entry point pays).
Scrub: moving a tab's slider until its scene is updated on the server (<= 100 ms). Playback: scene updates per
second at 1x and the share of recorded camera frames shown. Needs the sample data and Debian's chromium.

    python benchmarks/bench_dashboard.py [--clicks 10] [--scrubs 40] [--play-s 8]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from playwright.sync_api import TimeoutError as PlaywrightTimeout

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from browser import browser, free_port  # noqa: E402

from guider_viz.annotations import LabelStore  # noqa: E402
from guider_viz.dashboard.app import Dashboard, DashboardOptions  # noqa: E402
from guider_viz.sim.sample import generate_sample_data  # noqa: E402

S = 10**9


def wait(condition, timeout_s: float = 600.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError("the dashboard did not get there")
        time.sleep(0.005)


def progress(what: str) -> None:
    print(f"  … {what}", file=sys.stderr, flush=True)


# In the page: when a watched text first appears in the DOM, the next animation frame (the one that paints it) is
# stamped, against the capture-phase stamp of the last click event, both on the page's clock.
WATCH = """() => {
  window.__clickAt = null; window.__want = null; window.__seen = {};
  document.addEventListener('click', () => { window.__clickAt = performance.now(); }, true);
  new MutationObserver(() => {
    const want = window.__want;
    if (want && !(want in window.__seen) && document.body.textContent.includes(want)) {
      window.__seen[want] = null;
      requestAnimationFrame(() => { window.__seen[want] = performance.now(); });
    }
  }).observe(document.body, {subtree: true, childList: true, characterData: true});
}"""


def watch(page, text: str) -> None:
    page.evaluate("(text) => { window.__want = text; delete window.__seen[text]; }", text)


def seen(page, text: str) -> float:
    """Seconds from the last click event until the frame that paints ``text`` (waits for that frame)."""
    page.wait_for_function("(text) => window.__seen[text] != null", arg=text, timeout=600_000)
    return page.evaluate("(text) => window.__seen[text] - window.__clickAt", text) / 1e3


def row(what: str, values: list[float], target_s: float | None, baseline_s: float | None = None) -> str:
    median = statistics.median(values)
    ratio = "" if baseline_s is None else f" · {median / baseline_s:.0f}x the store write"
    goal = (
        ""
        if target_s is None
        else f" (target <= {target_s * 1e3:.0f} ms: {'met' if median <= target_s else 'NOT met'})"
    )
    return f"| {what} | {median * 1e3:.0f} ms | {max(values) * 1e3:.0f} ms | {len(values)} |{goal}{ratio}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clicks", type=int, default=10)
    parser.add_argument("--scrubs", type=int, default=40)
    parser.add_argument("--play-s", type=float, default=8.0)
    parser.add_argument("--recomputes", type=int, default=3, help="moved triggers timed (0: none)")
    args = parser.parse_args()
    samples = ROOT / "sample_data" / "generated"
    generate_sample_data(ROOT / "sample_data" / "trials.toml", samples)
    print(
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs "
        f"({'busy' if os.getloadavg()[0] > 0.5 * (os.cpu_count() or 1) else 'idle'} machine)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "labels.sqlite"
        paths = [samples / "making_tea_trial1", samples / "fetching_medicine_trial1"]
        dashboard = Dashboard(paths, DashboardOptions(port=free_port(), db_path=db, cache_dir=Path(tmp) / "cache"))
        table = ["| measure | median | max | n |", "|---|---|---|---|"]
        try:
            with browser() as b:
                page = b.new_page(viewport={"width": 1280, "height": 800})
                received: list[tuple[float, int]] = []  # (arrival, bytes) of each WebSocket message the page receives
                page.on(
                    "websocket",
                    lambda ws: ws.on(
                        "framereceived", lambda payload: received.append((time.perf_counter(), len(payload)))
                    ),
                )
                start = time.perf_counter()
                page.goto(dashboard.url)
                progress("first tab")
                page.get_by_role("button", name="first grasp here").wait_for(timeout=600_000)
                first_tab = time.perf_counter() - start
                page.get_by_text("candidates").first.wait_for(timeout=600_000)
                first_metrics = time.perf_counter() - start
                tab = dashboard.tabs()[0]
                panel = tab._panel
                rec = tab._scene.session.recording
                table.append(row("first tab: page open to step panel", [first_tab], 5.0))
                table.append(row("first tab: page open to its metrics", [first_metrics], None))
                first_bytes = sum(n for _, n in received)

                with LabelStore(db) as other:  # another writer: the web app or the CLI
                    fingerprint = panel.trial.fingerprint
                    progress("label buttons")
                    clicks, in_page, sent = [], [], []
                    page.evaluate(WATCH)
                    for k in range(args.clicks):
                        t = panel.trial.windows()[0].trigger_ns + (20 + k) * S
                        tab._timeline.seek(t)
                        wait(lambda: panel._index == 0)
                        time.sleep(0.5)  # the seek's scene update reaches the page first
                        text = f"first grasp saved at {(t - rec.start_ns) / S:.2f} s"
                        watch(page, text)
                        n0 = len(received)
                        t0 = time.perf_counter()
                        page.get_by_role("button", name="first grasp here").click()
                        page.get_by_text(text).wait_for(timeout=600_000)
                        clicks.append(time.perf_counter() - t0)
                        in_page.append(seen(page, text))
                        sent.append(received[n0:])
                    handled = []  # the same action on the server: store write, confirmation queued, panel redrawn
                    for k in range(args.clicks):
                        tab._timeline.seek(panel.trial.windows()[0].trigger_ns + (40 + k) * S)
                        t0 = time.perf_counter()
                        panel.label("first grasp here")
                        handled.append(time.perf_counter() - t0)
                    write = []  # the first click stored the trial's steps: step 1 exists now
                    for k in range(args.clicks):
                        t0 = time.perf_counter()
                        other.set_step_name(fingerprint, 0, f"tea bag {k}", "bench")
                        write.append(time.perf_counter() - t0)
                    baseline = statistics.median(write)
                    table.append(row("one label write to SQLite (baseline)", write, None))
                    table.append(
                        row(
                            "label button: its click event until the page paints the confirmation",
                            in_page,
                            0.2,
                            baseline,
                        )
                    )
                    table.append(
                        row(
                            "label button: Playwright's click() (actionability waits) until the text shows",
                            clicks,
                            None,
                            baseline,
                        )
                    )
                    table.append(
                        row("label action on the server (write, confirmation sent, redraw)", handled, 0.2, baseline)
                    )

                    progress("labels written elsewhere")
                    external = []
                    for k in range(args.clicks):
                        t = panel.trial.windows()[0].trigger_ns + int((31.37 + 0.11 * k) * S)
                        t0 = time.perf_counter()
                        other.set_first_grasp(fingerprint, 0, t, "bench")
                        page.get_by_text(f"{(t - rec.start_ns) / S:.2f} s", exact=True).first.wait_for(timeout=600_000)
                        external.append(time.perf_counter() - t0)
                    table.append(row("label written elsewhere until the page shows it", external, 1.0, baseline))

                progress("moved triggers")
                recompute, recomputed = [], []
                for k in range(args.recomputes):
                    t = panel.trial.windows()[0].trigger_ns - 10**8
                    tab._timeline.seek(t)
                    wait(lambda: panel._index == 0 and panel._view is not None and panel._view.replay is not None)
                    time.sleep(0.5)
                    watch(page, "recomputing perception and belief")
                    t0 = time.perf_counter()
                    page.get_by_role("button", name="trigger here").click()
                    try:
                        page.get_by_text("recomputing perception and belief").first.wait_for(timeout=120_000)
                    except PlaywrightTimeout:
                        progress(
                            f"moved trigger {k + 1}: the page showed no recomputing state within 120 s; "
                            f"the panel's status line says {panel.message.content!r}"
                        )
                        break
                    recompute.append(seen(page, "recomputing perception and belief"))
                    wait(
                        lambda: (
                            panel._view is not None
                            and panel._view.replay is not None
                            and "recomputing" not in panel.metrics.content
                        )
                    )
                    recomputed.append(time.perf_counter() - t0)
                    progress(f"moved trigger {k + 1}: recomputed in {recomputed[-1]:.1f} s")
                if recompute:
                    table.append(row("trigger moved: click event until the page paints it recomputing", recompute, 0.2))
                    table.append(row("trigger moved until the new metrics (perception + belief)", recomputed, None))

                progress("switching recordings")
                switches = []
                for path in paths[1:] + paths[:1]:
                    t0 = time.perf_counter()
                    tab.show(path)  # what choosing a recording in the picker runs
                    wait(
                        lambda: (
                            tab._panel is not None
                            and tab._panel._view is not None
                            and tab._panel._view.replay is not None
                        )
                    )
                    switches.append(time.perf_counter() - t0)
                table.append(row("switch recording until its scene and step are drawn", switches, 2.0))
                panel = tab._panel

                frames = np.random.default_rng(0).integers(0, len(rec.color), size=args.scrubs)
                latencies = []
                for i in frames:
                    t0 = time.perf_counter()
                    tab._timeline.seek(int(rec.color.times_ns[i]))  # the slider's handler redraws synchronously
                    latencies.append(time.perf_counter() - t0)
                table.append(row("scrub to a new 640x480 frame (server side)", latencies, 0.1))
                print("\n".join(table))
                per_click = [sum(n for _, n in f) for f in sent]
                print(
                    f"WebSocket: {first_bytes / 1e6:.2f} MB until the first tab's metrics; per label click "
                    f"{statistics.median([len(f) for f in sent]):.0f} messages, "
                    f"{statistics.median(per_click) / 1e3:.1f} kB (median)"
                )

                updates: list[tuple[float, int]] = []
                original = tab._scene.update

                def counting(t_ns: int) -> None:
                    original(t_ns)
                    updates.append((time.perf_counter(), tab._scene._frame_index or 0))

                tab._scene.update = counting
                tab._timeline.seek(rec.start_ns + 60 * S)
                updates.clear()
                t0_ns = tab._timeline.t_ns
                tab._timeline.toggle()
                time.sleep(args.play_s)
                tab._timeline.toggle()
                played_s = (tab._timeline.t_ns - t0_ns) / 1e9
                wall = updates[-1][0] - updates[0][0] if len(updates) > 1 else float("nan")
                frames_shown = len({f for _, f in updates})
                recorded = int(np.sum((rec.color.times_ns >= t0_ns) & (rec.color.times_ns < tab._timeline.t_ns)))
                print(
                    f"playback at 1x: {len(updates) / wall:.1f} scene updates/s; {played_s:.2f} s of recording in "
                    f"{wall:.2f} s wall (ratio {played_s / wall:.3f}); "
                    f"camera frames shown {frames_shown}/{recorded} recorded"
                )
        finally:
            dashboard.stop()


if __name__ == "__main__":
    main()
