"""``guider-viz compare``: two steps in lock-step, real viser behind the guard, Chromium driving it with keys."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from guider_viz.dashboard.app import DashboardOptions
from guider_viz.dashboard.compare import Compare, Side, parse_sides
from guider_viz.dashboard.compare_candidates import probabilities_at
from guider_viz.errors import ConfigError

from browser import browser, free_port
from conftest import wait_for


def test_sides_are_parsed_with_their_steps_and_estimators(sample_dir: Path):
    a, b = sample_dir / "making_tea_trial1", sample_dir / "fetching_medicine_trial1"
    assert parse_sides([f"{a}:2", str(b)], "guider,dragan") == (Side(a, 2, "guider"), Side(b, 1, "dragan"))
    assert parse_sides([str(a), str(a)], None) == (Side(a, 1, "guider"), Side(a, 1, "guider"))
    with pytest.raises(ConfigError, match="no such recording"):
        parse_sides([str(a), str(sample_dir / "nope")], None)
    with pytest.raises(ConfigError, match="--estimator"):
        parse_sides([str(a), str(b)], "guider,nobody")
    with pytest.raises(ConfigError, match="two steps"):
        parse_sides([str(a)], None)
    with pytest.raises(ConfigError, match="steps are numbered from 1"):
        parse_sides([f"{a}:0", str(b)], None)


def test_a_step_the_recording_lacks_is_refused_before_serving(sample_dir: Path, tmp_path: Path):
    a = sample_dir / "making_tea_trial1"
    with pytest.raises(ConfigError, match="no step 99"):
        Compare(
            (Side(a, 99, "guider"), Side(a, 1, "guider")),
            DashboardOptions(port=free_port(), db_path=tmp_path / "l.sqlite"),
        )


def test_two_trials_under_two_estimators_move_in_lock_step(sample_dir: Path, tmp_path: Path):
    sides = (
        Side(sample_dir / "fetching_medicine_trial1", 1, "guider"),
        Side(sample_dir / "making_tea_trial1", 1, "dragan"),
    )
    compare = Compare(sides, DashboardOptions(port=free_port(), db_path=tmp_path / "labels.sqlite"))
    try:
        with browser() as b:
            page = b.new_page(viewport={"width": 1280, "height": 800})
            page.goto(compare.url)
            tab = wait_for(lambda: next(iter(compare.tabs()), None), what="the tab")
            page.wait_for_selector(f"[data-guider-tab='{tab.tab_id}']", state="attached", timeout=180_000)
            wait_for(lambda: all(p.time_at(0.5) is not None for p in tab.plots), what="both beliefs")
            table = tab.differences.content
            assert "B − A" in table and "computing" not in table
            evaluations = [
                next(e for e in t.step(0).evaluations if e.estimator == s.estimator) for s, t in zip(sides, tab.trials)
            ]
            a, b = (e.metrics.tcp_ns for e in evaluations)
            if a is not None and b is not None:
                assert f"{(b - a) / 1e9:+.2f} s" in table
            for name in ("p_k(t) · A", "p_k(t) · B"):
                page.locator(".u-title", has_text=name).wait_for(timeout=180_000)
            for _ in range(3):
                page.keyboard.press("Shift+ArrowRight")
            wait_for(lambda: tab.timeline.t_ns == 3 * 10**9, what="the shared playhead three seconds after t0")
            for scene, trial, window in zip(tab.scenes, tab.trials, tab.windows):  # both scenes at their t0 + 3 s
                expected = trial.session.tcp.at(window.trigger_ns + 3 * 10**9)
                wait_for(
                    lambda scene=scene, expected=expected: np.allclose(scene._tcp.position, expected, atol=1e-6),
                    what="a scene at its trigger + 3 s",
                )
            for side, trial, window, evaluation in zip(tab.candidates, tab.trials, tab.windows, evaluations):
                # each side's candidates in 3D, in its colour, sized and labelled by p_k at the playhead
                t = int(evaluation.trace.times_ns[-1])
                tab.timeline.seek(t - window.trigger_ns)
                p = probabilities_at(evaluation.trace, t)
                assert len(side.spheres) == len(trial.step(0).replay.candidates) > 0 and p is not None
                assert {tuple(int(v) for v in s.color) for s in side.spheres} == {side.color}
                best = int(np.argmax(p))
                wait_for(lambda side=side, best=best, p=p: f"p={p[best]:.2f}" in side.labels[best].text, what="p")
                assert side.spheres[best].radius == max(s.radius for s in side.spheres)
            assert tab.candidates[0].color != tab.candidates[1].color
            area = page.locator(".uplot", has=page.locator(".u-title", has_text="p_k(t) · B")).locator(".u-over")
            area.scroll_into_view_if_needed()
            box = area.bounding_box()
            area.click(position={"x": 0.5 * box["width"], "y": box["height"] / 2})
            expected = tab.plots[1].time_at(0.5) - tab.windows[1].trigger_ns
            wait_for(
                lambda: abs(tab.timeline.t_ns - expected) < 5_000_000, what="the playhead at the click in B's plot"
            )
            page.keyboard.press("t")  # labels are the dashboard's: refused here, with the reason
            page.get_by_text("labels and links are the dashboard's").wait_for(timeout=60_000)
    finally:
        compare.stop()
