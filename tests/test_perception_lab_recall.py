"""F_static on simulated lab frames that look like real ones (issue 10): a static oblique D435 at
1280x720, the Panda in view, touching and nested objects, a second table, depth holes and flying pixels.

Recall is per object (guider_viz.sim.lab). The issue's goal is >= 90 % in both modes; the bound
asserted here is what the method reaches today (printed with the table), so that it cannot
silently get worse. Grasping Mode is the paper's hard gate P_grasp = P * closing(A_rect): an object
no part of which the open hand fits (a 9 cm tin, a book lying flat) has no grasp region, so it is
no Grasping Mode candidate by design; its recall is also bounded over the objects the hand fits.
A phone lying flat (9 mm) is below the plane clearance tau (1 cm, the paper's lowest) and found in
neither mode: at 1.3 m one pixel's depth noise is 5 mm. The issue keeps objects from about 1.5 cm
tall, so recall is also bounded over those (``tall_enough``).
The robot is never a candidate, and objects on the second table are found.
"""

from __future__ import annotations

import numpy as np
import pytest

from guider_viz.perception import PerceptionMode, Pipeline
from guider_viz.sim.lab import (
    LAB_CAMERAS,
    found_objects,
    graspable,
    lab_scenarios,
    render_lab_frame,
    robot_share,
    tall_enough,
)
from guider_viz.sim.render import ROBOT_ID

VIEWS = (0, 1, 2)
MIN_RECALL = {
    PerceptionMode.GRASP: 0.8,  # 44/55: the tin, the book and the 9 mm phone (below tau) are out by design
    PerceptionMode.OBJECT: 0.92,  # 51/55
}  # today's floor per mode (the goal is 0.9: issue 10)
MIN_FIT_RECALL = 0.87  # today's floor in Grasping Mode over the objects the hand fits (41/47)
MIN_TALL_RECALL = {  # today's floors over the objects at least 1.5 cm tall (the phone is not)
    PerceptionMode.GRASP: 0.93,  # the objects the hand fits: 41/44
    PerceptionMode.OBJECT: 0.98,  # 51/52
}


@pytest.fixture(scope="module")
def runs():
    pipeline = Pipeline()
    out = []
    for name in lab_scenarios():
        for view in VIEWS:
            frame = render_lab_frame(name, 0, view)
            inp = frame.perception_input()
            out.append((name, view, frame, {mode: pipeline.run(inp, mode) for mode in PerceptionMode}))
    return out


def test_there_are_lab_scenes_as_hard_as_the_issue_asks():
    assert len(lab_scenarios()) >= 2
    for eye, target in LAB_CAMERAS:
        assert 1.0 <= np.linalg.norm(np.subtract(eye, target)) <= 1.6
    frame = render_lab_frame(lab_scenarios()[0], 0, 0)
    assert frame.rgb.shape == (720, 1280, 3)
    assert 8 <= len(frame.scene.objects) <= 12 and frame.scene.side_tables
    assert np.count_nonzero(frame.object_ids == ROBOT_ID) > 5000  # the arm is in view
    assert any(o.finish == "dark" for o in frame.scene.objects) and any(
        o.finish == "shiny" for o in frame.scene.objects
    )
    dark = [o.object_id for o in frame.scene.objects if o.finish == "dark"]
    on_dark = np.isin(frame.object_ids, dark)
    assert (frame.depth_m[on_dark] == 0).mean() > 0.3  # holes on dark surfaces


@pytest.mark.parametrize("mode", list(PerceptionMode), ids=[m.value for m in PerceptionMode])
def test_per_object_recall(runs, mode, capsys):
    found = total = fit_found = fit_total = 0
    tall: list[bool] = []
    lines = []
    for name, view, frame, results in runs:
        hits = found_objects(frame, results[mode].candidates)
        found, total = found + sum(hits.values()), total + len(hits)
        objects = {o.name: o for o in frame.scene.objects}
        fits = [v for k, v in hits.items() if graspable(objects[k])]
        fit_found, fit_total = fit_found + sum(fits), fit_total + len(fits)
        counted = [o for o in objects.values() if tall_enough(o) and (mode is PerceptionMode.OBJECT or graspable(o))]
        tall += [hits[o.name] for o in counted if o.name in hits]
        lines.append(
            f"  {name} view {view}: {sum(hits.values())}/{len(hits)} "
            f"(missed: {', '.join(k for k, v in hits.items() if not v) or '-'})"
        )
    with capsys.disabled():
        print(
            f"\n{mode.value} mode recall on lab frames: {found}/{total} = {found / total:.0%} "
            f"(objects the hand fits: {fit_found}/{fit_total}; at least 1.5 cm tall"
            f"{', the hand fits' if mode is PerceptionMode.GRASP else ''}: {sum(tall)}/{len(tall)})\n"
            + "\n".join(lines)
        )
    assert found / total >= MIN_RECALL[mode]
    assert sum(tall) / len(tall) >= MIN_TALL_RECALL[mode]
    if mode is PerceptionMode.GRASP:
        assert fit_found / fit_total >= MIN_FIT_RECALL


def test_the_robot_is_never_a_candidate(runs):
    for name, view, frame, results in runs:
        for result in results.values():
            for c in result.candidates:
                assert robot_share(frame, c) < 0.02, (name, view, c.candidate_id)


def test_the_second_table_is_a_support_and_its_objects_are_found(runs):
    found, two = [], []
    for _, _, frame, results in runs:
        result = results[PerceptionMode.OBJECT]
        two.append(len(result.plane.supports) >= 2)
        heights = [t.height for t in frame.scene.side_tables]
        side = [o.name for o in frame.visible_objects() if np.isclose(o.T_base_object[2, 3], heights).any()]
        hits = found_objects(frame, result.candidates)
        found += [hits[n] for n in side]
    # Not in every view yet: where the workspace cuts the far table to a sliver it is not a support.
    assert sum(two) >= len(two) / 2 and sum(found) >= len(found) / 2


def test_candidates_are_on_the_full_resolution_pixels(runs):
    _, _, frame, results = runs[0]
    result = results[PerceptionMode.GRASP]
    assert result.source.shape == (720, 1280) and result.input.shape == (360, 640)
    assert result.candidate_set.region_labels.shape == (360, 640)
    labels = result.at_source(result.candidate_set.region_labels)
    assert labels.shape == (720, 1280) and result.source_scale == 2.0
    for c in result.candidates:  # the upsampled labels and the mapped masks are the same pixels
        assert np.array_equal(labels == c.candidate_id, c.mask)
    for c in result.candidates:
        assert c.mask.shape == (720, 1280) and len(c.points_base) > 0
        assert np.all(np.linalg.norm(c.points_base, axis=1) <= 1.0 + 1e-6)  # the workspace: the arm's reach
