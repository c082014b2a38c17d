"""Seconds to label the sample's steps with the keyboard only: a key script replayed in Chromium, timed until SQLite
has it.

The label store starts with each step's trigger only (the first grasps and targets the ground truth holds
are cleared, so every one of them must come from a key). Each recording is opened by the trial browser's
deep link (``?recording=NAME&step=1``, a page load, timed); then, per step, the keys a labeller types:
``t`` (trigger at the playhead, which the link or ``]`` put on the step's trigger), the digit of the true
target's rank in the candidate list, ``]`` over the events before the first grasp (evolving start, TCP, suggestions),
shift+→ for whole seconds and → for frames up to it, ``g``, then ``]`` until the next step's trigger. The
script is computed from the ground truth the dashboard shows (the labeller's judgement); keys of one run
are typed without waiting, and the script waits for the dashboard's answer after each run (playhead there)
and each label (in SQLite). No human think time is counted. Replays (perception, belief) are computed
before the clock starts, as the dashboard does in the background while a labeller opens the first page
(``--cold``: not). Needs the sample data and Debian's chromium.

    python benchmarks/bench_keyboard.py [--recordings N] [--cache DIR] [--cold]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from browser import browser, free_port  # noqa: E402

from guider_viz.annotations import LabelStore  # noqa: E402
from guider_viz.dashboard.app import Dashboard, DashboardOptions  # noqa: E402
from guider_viz.evaluation import resolve_target  # noqa: E402
from guider_viz.sim.sample import generate_sample_data  # noqa: E402

S = 10**9
MS = 1_000_000


def wait(condition, timeout_s: float = 600.0, what: str = "the dashboard"):
    deadline = time.monotonic() + timeout_s
    while not (value := condition()):
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(0.005)
    return value


def progress(what: str) -> None:
    print(f"  … {what}", file=sys.stderr, flush=True)


def computed(trial) -> bool:
    views = [trial.step(w.index) for w in trial.windows()]
    return all(v is not None and (v.replay is not None or v.failure is not None) for v in views)


def rank_of(view, truth, radius_m: float) -> int | None:
    """The 1-based place of the true target in the step's candidate list (None: not among the first nine)."""
    candidates = view.replay.candidates if view.replay is not None else ()
    if truth is None or not candidates:
        return None
    by_id = [k for k, c in enumerate(candidates) if c.candidate_id == truth.candidate_id]
    obj = resolve_target(candidates, truth, radius_m)
    ranks = by_id or [k for k, c in enumerate(candidates) if c.object_id == obj]
    return ranks[0] + 1 if ranks and ranks[0] < 9 else None


class KeyScript:
    """Types one recording's key script in ``page`` (its tab ``tab``) and checks what lands in ``reader``."""

    def __init__(self, page, tab, reader: LabelStore) -> None:
        self.page, self.tab, self.reader = page, tab, reader
        self.timeline, self.panel = tab._timeline, tab._panel
        self.trial = self.panel.trial
        self.keys = 0
        self.phases: list[tuple[str, float]] = []  # (what, seconds) of the last step
        self._last = time.perf_counter()

    def press(self, key: str, times: int = 1) -> None:
        for _ in range(times):
            self.page.keyboard.press(key)
        self.keys += times

    def stored(self, index: int):
        labels = self.reader.recording(self.trial.fingerprint)
        return next((s for s in labels.steps if s.index == index), None) if labels else None

    def phase(self, what: str) -> None:
        now = time.perf_counter()
        self.phases.append((what, now - self._last))
        self._last = now

    def at(self, t_ns: int) -> None:
        wait(lambda: self.timeline.t_ns == t_ns, what=f"the playhead at {t_ns}")

    def label_step(self, window, truth) -> int | None:
        """Label one step from its trigger on; the rank typed for its target (None: none typed)."""
        i, frames = window.index, self.timeline._frames
        self.phases, self._last = [], time.perf_counter()
        while self.timeline.t_ns < window.trigger_ns:  # `]` until the step's trigger
            before = self.timeline.t_ns
            self.press("]")
            wait(lambda before=before: self.timeline.t_ns != before, what="] to move the playhead")
        self.phase("] to the trigger")
        self.press("t")
        wait(lambda: (s := self.stored(i)) is not None and s.trigger_ns == window.trigger_ns, what="t in SQLite")
        self.phase("t")
        panel = self.panel
        view = wait(
            lambda: (
                panel._index == i
                and panel._view is not None
                and (panel._view.replay is not None or panel._view.failure)
                and panel._view
            ),
            what="the step's replay",
        )
        self.phase("replay shown")
        rank = rank_of(view, truth.target if truth else None, self.trial.config.target_radius_m)
        if rank is not None:
            wanted = view.replay.candidates[rank - 1].candidate_id
            self.press(str(rank))
            wait(
                lambda: (s := self.stored(i)) is not None and s.target is not None and s.target.candidate_id == wanted,
                what="the target in SQLite",
            )
            self.phase("target digit")
        if truth is not None and truth.first_grasp_ns is not None:
            # `]` over the events on the way (evolving start, TCP), then whole seconds, then frames
            t = self.timeline.t_ns
            on_the_way = sorted({e for e, _ in self.timeline._events() if t + MS < e <= truth.first_grasp_ns})
            if on_the_way:
                self.press("]", len(on_the_way))
                self.at(on_the_way[-1])
                self.phase(f"] x{len(on_the_way)}")
            seconds = max(int((truth.first_grasp_ns - self.timeline.t_ns) // S), 0)
            expected = self.timeline.t_ns + seconds * S
            self.press("Shift+ArrowRight", seconds)
            self.at(expected)
            self.phase(f"shift+right x{seconds}")
            on = frames[(frames > expected + MS) & (frames <= truth.first_grasp_ns)]
            if len(on):
                self.press("ArrowRight", len(on))
                expected = int(on[-1])
                self.at(expected)
                self.phase(f"right x{len(on)}")
            self.press("g")
            wait(lambda: (s := self.stored(i)) is not None and s.first_grasp_ns == expected, what="g in SQLite")
            self.phase("g")
        return rank


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recordings", type=int, default=0, help="label the first N recordings only (0: all)")
    parser.add_argument(
        "--cache", type=Path, default=None, help="replay cache to keep between runs (default: a temporary one)"
    )
    parser.add_argument("--cold", action="store_true", help="start the clock before the replays are computed")
    args = parser.parse_args()
    samples = ROOT / "sample_data" / "generated"
    generate_sample_data(ROOT / "sample_data" / "trials.toml", samples)
    paths = sorted(p for p in samples.iterdir() if p.is_dir() and p.name != "reports")
    paths = paths[: args.recordings] if args.recordings else paths
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "labels.sqlite"
        options = DashboardOptions(port=free_port(), db_path=db, cache_dir=args.cache or Path(tmp) / "cache")
        dashboard = Dashboard(paths, options)
        reader = LabelStore(db)
        try:
            trials = {}
            for path in paths:
                trial = dashboard.pool.get(path)
                if isinstance(trial, str):
                    raise SystemExit(f"{path.name}: {trial}")
                trials[path] = trial
                for window in trial.windows():
                    trial.request(window)
            if not args.cold:
                for k, (path, trial) in enumerate(trials.items(), 1):
                    progress(f"computing the replays of {path.name} ({k}/{len(trials)})")
                    wait(lambda trial=trial: computed(trial), timeout_s=3600)
            failed = [
                f"{p.name} step {w.index + 1}: {t.failure(w)}"
                for p, t in trials.items()
                for w in t.windows()
                if t.failure(w) is not None
            ]
            if failed:
                progress("replays that failed (their targets cannot be typed): " + "; ".join(failed))
            truth = {
                path: {s.index: s for s in (trial.labels().steps if trial.labels() else ())}
                for path, trial in trials.items()
            }
            for trial in trials.values():  # the store starts with the steps' triggers only: nothing else to find there
                for window in trial.windows():
                    trial.set_step(window.index, {"first_grasp": None, "target": None}, "bench")
            print(
                f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs "
                f"({'busy' if os.getloadavg()[0] > 0.5 * (os.cpu_count() or 1) else 'idle'} machine)"
            )
            keys, page_loads, per_step, correct = 0, [], [], {"trigger": 0, "target": 0, "first grasp": 0}
            skipped_targets = 0
            with browser() as b:
                page = b.new_page(viewport={"width": 1280, "height": 800})
                start = time.perf_counter()
                for path, trial in trials.items():
                    windows = trial.windows()
                    t0 = time.perf_counter()
                    known = {id(t) for t in dashboard.tabs()}
                    page.goto(f"{dashboard.url}/?recording={path.name}&step=1")
                    tab = wait(
                        lambda known=known: next((t for t in dashboard.tabs() if id(t) not in known), None),
                        what=f"a tab for {path.name}",
                    )
                    wait(
                        lambda tab=tab, path=path, windows=windows: (
                            tab._panel is not None
                            and tab._panel.trial.session.path == path
                            and tab._timeline.t_ns == windows[0].trigger_ns
                        ),
                        what=f"{path.name} step 1 opened by its link",
                    )
                    page_loads.append(time.perf_counter() - t0)
                    progress(f"{path.name} opened by its deep link in {page_loads[-1]:.1f} s")
                    script = KeyScript(page, tab, reader)
                    frames = tab._timeline._frames
                    frame_ns = int((frames[1:] - frames[:-1]).max()) if len(frames) > 1 else 0
                    for window in windows:
                        s0 = time.perf_counter()
                        gt = truth[path].get(window.index)
                        rank = script.label_step(window, gt)
                        per_step.append(time.perf_counter() - s0)
                        skipped_targets += rank is None
                        s = script.stored(window.index)
                        correct["trigger"] += bool(gt and s.trigger_ns == gt.trigger_ns)
                        correct["target"] += bool(gt and gt.target and s.target and rank is not None)
                        correct["first grasp"] += bool(
                            gt
                            and gt.first_grasp_ns is not None
                            and s.first_grasp_ns is not None
                            and abs(s.first_grasp_ns - gt.first_grasp_ns) <= frame_ns
                        )
                        progress(
                            f"{path.name} step {window.index + 1}: {per_step[-1]:.1f} s ("
                            + ", ".join(f"{w} {s:.1f} s" for w, s in script.phases)
                            + ")"
                        )
                    keys += script.keys
                total = time.perf_counter() - start
            steps = len(per_step)
            print(
                f"| measure | value |\n|---|---|\n"
                f"| steps labelled with the keyboard only | {steps} ({len(trials)} recordings) |\n"
                f"| keys pressed | {keys} |\n"
                f"| total, deep links and keys (s) | {total:.1f} |\n"
                f"| of which page loads by deep link (s) | {sum(page_loads):.1f} "
                f"(median {statistics.median(page_loads):.1f} per page) |\n"
                f"| keys only, per step (s) | median {statistics.median(per_step):.2f}, max {max(per_step):.2f}, "
                f"sum {sum(per_step):.1f} |\n"
                f"| labels as the ground truth | trigger {correct['trigger']}/{steps}, "
                f"target {correct['target']}/{steps}"
                f" ({skipped_targets} not among the first 9 candidates), first grasp within a frame "
                f"{correct['first grasp']}/{steps} |"
            )
        finally:
            reader.close()
            dashboard.stop()


if __name__ == "__main__":
    main()
