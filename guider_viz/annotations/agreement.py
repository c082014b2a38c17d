"""Several annotators' labels of the same steps: their agreement, and the adjudicated labels the metrics use.

Steps are matched by index. The target is compared as an object: two targets
are the same object when both name one and the names are equal, else when both
were picked on the same candidate, else when their points lie within
:data:`SAME_POINT_M`. Agreement on targets over steps is Cohen's kappa for two
annotators and Fleiss' kappa for more (over the steps every annotator gave a
target; objects are the categories); times are compared by their absolute
difference in seconds (the largest one among the annotators of a step), mean
and max over steps.

The adjudicated label of a step is, by rule: the named reviewer's when the
reviewer labelled the step; else the annotators' common label when they agree
(same object, same name, every time set by all or by none and within
:data:`AGREE_S` of each other; the times then are their mean); a step only one
annotator labelled is theirs; else the step is flagged and has no adjudicated
label (the metrics count it as unlabelled).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from guider_viz.annotations.store import LabelStore, RecordingLabels, StepLabels, Target

#: Targets without a common name or candidate are the same object when their points are this close (m).
SAME_POINT_M = 0.05
#: Times of a step agree when they are this close (s).
AGREE_S = 0.5
REVIEWED, AGREED, SINGLE, FLAGGED = "reviewed", "agreed", "single", "flagged"


@dataclass(frozen=True)
class StepAgreement:
    """One step as its annotators labelled it, how far they agree, and the adjudicated label (None: flagged).

    ``same_target`` is None when fewer than two annotators gave a target; the ``*_diff_s`` are the largest
    absolute difference among the annotators who set that time (None when fewer than two did).
    """

    index: int
    labels: Mapping[str, StepLabels]
    same_target: bool | None
    trigger_diff_s: float | None
    first_grasp_diff_s: float | None
    status: str
    adjudicated: StepLabels | None


@dataclass(frozen=True)
class TimeAgreement:
    """Absolute differences of one time over the steps two or more annotators set it in (s)."""

    steps: int
    mean_s: float | None
    max_s: float | None


@dataclass(frozen=True)
class Agreement:
    """Agreement of the annotators of some recordings, step by step and over all their steps."""

    annotators: tuple[str, ...]
    reviewer: str | None
    steps: tuple[tuple[str, StepAgreement], ...]  # (recording fingerprint, step)
    target_steps: int  # steps every annotator gave a target
    target_agreement: float | None  # share of those steps with the same object
    kappa: float | None  # Cohen's (two annotators) or Fleiss' (more); None when undefined
    kappa_kind: str
    trigger: TimeAgreement
    first_grasp: TimeAgreement

    @property
    def flagged(self) -> int:
        return sum(1 for _, s in self.steps if s.status == FLAGGED)


def same_object(a: Target, b: Target) -> bool:
    """Whether two targets stand for the same object (see the module's rule)."""
    if a.object_name is not None and b.object_name is not None:
        return a.object_name == b.object_name
    if a.candidate_id is not None and b.candidate_id is not None:
        return a.candidate_id == b.candidate_id
    return math.dist(a.point_base, b.point_base) <= SAME_POINT_M


def _categories(targets: Mapping[str, Target], step: int) -> dict[str, str]:
    """Each annotator's target as an object category: its name, else one shared by the same objects of this step."""
    out: dict[str, str] = {}
    for who, target in targets.items():
        match = next((out[o] for o in out if same_object(targets[o], target)), None)
        out[who] = match or target.object_name or f"step {step + 1} object {len(set(out.values())) + 1}"
    return out


def _spread_s(times: Sequence[int]) -> float | None:
    return (max(times) - min(times)) / 1e9 if len(times) >= 2 else None


def _mean_ns(times: Sequence[int]) -> int:
    return round(sum(times) / len(times))


def step_agreement(index: int, labels: Mapping[str, StepLabels], reviewer: str | None = None) -> StepAgreement:
    """How the annotators' ``labels`` of one step agree, and its adjudicated label."""
    targets = {who: s.target for who, s in labels.items() if s.target is not None}
    categories = _categories(targets, index)
    same = None if len(targets) < 2 else len(set(categories.values())) == 1
    triggers = [s.trigger_ns for s in labels.values() if s.trigger_ns is not None]
    grasps = [s.first_grasp_ns for s in labels.values() if s.first_grasp_ns is not None]
    trigger_diff, grasp_diff = _spread_s(triggers), _spread_s(grasps)
    adjudicated: StepLabels | None
    if reviewer is not None and reviewer in labels:
        status, adjudicated = REVIEWED, labels[reviewer]
    elif len(labels) == 1:
        status, adjudicated = SINGLE, next(iter(labels.values()))
    else:
        everyone = len(labels)
        agree = (
            len({s.name for s in labels.values()}) == 1
            and len(targets) in (0, everyone)
            and same is not False
            and len(triggers) in (0, everyone)
            and (trigger_diff or 0.0) <= AGREE_S
            and len(grasps) in (0, everyone)
            and (grasp_diff or 0.0) <= AGREE_S
        )
        first = labels[min(labels)]
        status = AGREED if agree else FLAGGED
        adjudicated = (
            StepLabels(
                index,
                first.name,
                _mean_ns(triggers) if triggers else None,
                _mean_ns(grasps) if grasps else None,
                first.target,
            )
            if agree
            else None
        )
    return StepAgreement(index, dict(labels), same, trigger_diff, grasp_diff, status, adjudicated)


def cohen_kappa(pairs: Sequence[tuple[str, str]]) -> float | None:
    """Cohen's kappa of two raters' categories per item; None without items or when chance agreement is 1."""
    if not pairs:
        return None
    n = len(pairs)
    observed = sum(a == b for a, b in pairs) / n
    first, second = Counter(a for a, _ in pairs), Counter(b for _, b in pairs)
    chance = sum(first[k] * second[k] for k in first) / (n * n)
    return None if chance >= 1.0 else (observed - chance) / (1.0 - chance)


def fleiss_kappa(items: Sequence[Sequence[str]]) -> float | None:
    """Fleiss' kappa of items each rated by the same number (>= 2) of raters; None when undefined."""
    if not items:
        return None
    m = len(items[0])
    if m < 2 or any(len(i) != m for i in items):
        raise ValueError("Fleiss' kappa needs the same number (>= 2) of ratings for every item")
    counts = [Counter(i) for i in items]
    p_bar = sum((sum(c * c for c in k.values()) - m) / (m * (m - 1)) for k in counts) / len(items)
    totals: Counter[str] = Counter()
    for k in counts:
        totals.update(k)
    chance = sum((t / (len(items) * m)) ** 2 for t in totals.values())
    return None if chance >= 1.0 else (p_bar - chance) / (1.0 - chance)


def _times(diffs: Sequence[float | None]) -> TimeAgreement:
    known = [d for d in diffs if d is not None]
    return TimeAgreement(len(known), sum(known) / len(known) if known else None, max(known) if known else None)


def agreement(annotations: Mapping[str, Mapping[str, RecordingLabels]], reviewer: str | None = None) -> Agreement:
    """The agreement over recordings: ``annotations`` maps a fingerprint to each annotator's labels of it
    (as :meth:`LabelStore.annotations` gives them)."""
    names = sorted({who for by in annotations.values() for who in by})
    steps: list[tuple[str, StepAgreement]] = []
    rated: list[list[str]] = []  # per step every annotator gave a target: their categories, in ``names`` order
    for fingerprint in sorted(annotations):
        by = annotations[fingerprint]
        indexes = sorted({s.index for rec in by.values() for s in rec.steps})
        for i in indexes:
            labels = {who: s for who, rec in by.items() for s in rec.steps if s.index == i}
            step = step_agreement(i, labels, reviewer)
            steps.append((fingerprint, step))
            targets = {who: s.target for who, s in labels.items() if s.target is not None}
            if len(names) >= 2 and set(targets) == set(names):
                categories = _categories(targets, i)
                rated.append([categories[who] for who in names])
    if len(names) == 2:
        kappa, kind = cohen_kappa([(a, b) for a, b in rated]), "Cohen"
    elif len(names) > 2:
        kappa, kind = fleiss_kappa(rated), "Fleiss"
    else:
        kappa, kind = None, "none (one annotator)"
    share = sum(len(set(r)) == 1 for r in rated) / len(rated) if rated else None
    return Agreement(
        tuple(names),
        reviewer,
        tuple(steps),
        len(rated),
        share,
        kappa,
        kind,
        _times([s.trigger_diff_s for _, s in steps]),
        _times([s.first_grasp_diff_s for _, s in steps]),
    )


def adjudicated_labels(store: LabelStore, fingerprint: str, reviewer: str | None = None) -> RecordingLabels | None:
    """A recording's labels as the metrics use them: each step's adjudicated label (flagged steps left out).

    The step count is the reviewer's when they hold one, else the annotators' when they all hold the same one.
    None when the store does not know the recording.
    """
    by = store.annotations(fingerprint)
    if not by:
        return store.recording(fingerprint)
    result = agreement({fingerprint: by}, reviewer)
    steps = tuple(s.adjudicated for _, s in result.steps if s.adjudicated is not None)
    counts = {rec.step_count for rec in by.values()}
    count = by[reviewer].step_count if reviewer in by else (counts.pop() if len(counts) == 1 else None)
    first = next(iter(by.values()))
    return RecordingLabels(
        first.fingerprint,
        first.path,
        first.scenario,
        first.trial,
        steps,
        first.start_ns,
        first.end_ns,
        count,
        reviewer or "adjudicated",
    )
