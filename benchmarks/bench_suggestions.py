"""How often the suggested labels (guider_viz/suggestions.py) fall within 0.5 s of the ground truth.

    python benchmarks/bench_suggestions.py [FOLDER] [--within 0.5]

For every recording with a ground_truth.json under FOLDER (default: sample_data/generated), each ground-truth
step is matched to the step window of the trigger press nearest its trigger; the trigger suggestion and the
first-grasp suggestion (the first source that finds one), and each first-grasp source on its own, are compared
with the ground truth's trigger and grasp times. Prints one row per suggestion: steps, found, within the
tolerance (count and share of the steps), median and max absolute error of those found. No perception runs:
"at rest" is tried without candidates.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from guider_viz.annotations.ground_truth import load_ground_truth
from guider_viz.recording import find_recordings
from guider_viz.replay import step_windows
from guider_viz.session import Session
from guider_viz.suggestions import comes_to_rest, fingers_closing, gripper_press, suggest_first_grasp, suggest_trigger


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", nargs="?", type=Path, default=Path("sample_data") / "generated")
    parser.add_argument("--within", type=float, default=0.5, help="tolerance (s)")
    args = parser.parse_args(argv)
    errors: dict[str, list[float | None]] = {
        k: [] for k in ("trigger", "first grasp", "  fingers", "  gripper button", "  at rest")
    }
    recordings = 0
    for path in find_recordings(args.folder):
        truth = load_ground_truth(path)
        if truth is None:
            continue
        recordings += 1
        session = Session(path)
        try:
            rec = session.recording
            windows = step_windows(rec.trigger_times_ns(), rec.end_ns)
            for step in truth.steps:
                if not windows:
                    for key in errors:
                        errors[key].append(None)
                    continue
                w = min(windows, key=lambda w: abs(w.trigger_ns - step.trigger_ns))
                trigger = suggest_trigger(rec, w.trigger_ns, rec.start_ns, rec.end_ns)
                grasp = suggest_first_grasp(rec, session.tcp, w.trigger_ns, w.end_ns)
                found = {
                    "trigger": None if trigger is None else trigger.t_ns,
                    "first grasp": None if grasp is None else grasp.t_ns,
                    "  fingers": fingers_closing(rec, w.trigger_ns, w.end_ns),
                    "  gripper button": gripper_press(rec, w.trigger_ns, w.end_ns),
                    "  at rest": comes_to_rest(session.tcp, w.trigger_ns, w.end_ns),
                }
                for key, t_ns in found.items():
                    want = step.trigger_ns if key == "trigger" else step.grasp_ns
                    errors[key].append(None if t_ns is None or want is None else abs(t_ns - want) / 1e9)
        finally:
            session.close()
        print(f"{path.name}: {len(truth.steps)} steps", file=sys.stderr)
    if not recordings:
        print(f"{args.folder}: no recordings with ground truth", file=sys.stderr)
        return 1
    print(f"{recordings} recordings, {len(errors['trigger'])} steps; within {args.within} s of the ground truth")
    print(f"{'suggestion':<18} {'steps':>5} {'found':>5} {'within':>6} {'share':>6} {'median s':>9} {'max s':>8}")
    for key, values in errors.items():
        known = np.array([v for v in values if v is not None])
        within = int(np.sum(known <= args.within))
        median = f"{np.median(known):.3f}" if len(known) else "-"
        worst = f"{np.max(known):.3f}" if len(known) else "-"
        print(
            f"{key:<18} {len(values):>5} {len(known):>5} {within:>6} {within / len(values):>6.0%} "
            f"{median:>9} {worst:>8}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
