"""One side's candidates in the comparison's 3D view: a sphere and a label each, in the side's colour.

At the shared playhead each sphere's size and its label follow the candidate's probability p_k(t) under the side's
estimator (the belief's row at or before the side's time), so the two beliefs can be watched in the scene. The
nodes live under the side's root (its robot base frame), like the rest of its scene.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import viser

from guider_viz.types import BeliefTrace, Candidate

#: A's and B's colours (blue, orange), distinct from the TCP trail and the candidates' region colours.
SIDE_COLORS = ((40, 110, 230), (240, 140, 20))
_RADIUS_M = (0.008, 0.03)  # p = 0 and p = 1


def probabilities_at(trace: BeliefTrace | None, t_ns: int) -> np.ndarray | None:
    """The belief's row at or before ``t_ns`` (None before its first row or without a belief)."""
    if trace is None or not trace.probabilities.shape[1]:
        return None
    row = int(np.searchsorted(trace.times_ns, t_ns, side="right")) - 1
    return trace.probabilities[row] if row >= 0 else None


class SideCandidates:
    """The candidates of one side under ``root``; :meth:`show` replaces them, :meth:`update` resizes them."""

    def __init__(self, client: viser.ClientHandle, root: str, name: str, color: tuple[int, int, int]) -> None:
        self.client = client
        self.root = root
        self.name = name
        self.color = color
        self.candidates: tuple[Candidate, ...] = ()
        self._source: object = None  # the sequence shown (a replay's own tuple: compared by identity)
        self.spheres: list[viser.IcosphereHandle] = []
        self.labels: list[viser.LabelHandle] = []

    def show(self, candidates: Sequence[Candidate]) -> None:
        """Draw ``candidates`` (nothing is sent again when they are the ones shown)."""
        if candidates is self._source:
            return
        self._source = candidates
        for node in (*self.spheres, *self.labels):
            node.remove()
        scene = self.client.scene
        self.candidates = tuple(candidates)
        self.spheres, self.labels = [], []
        for c in self.candidates:
            path = f"{self.root}/candidates/{c.candidate_id}"
            self.spheres.append(
                scene.add_icosphere(
                    f"{path}/sphere", radius=_RADIUS_M[0], color=self.color, position=tuple(c.anchor_base), opacity=0.7
                )
            )
            self.labels.append(
                scene.add_label(
                    f"{path}/label",
                    f"{self.name} #{c.candidate_id}",
                    position=tuple(c.anchor_base + np.array([0.0, 0.0, 0.05])),
                )
            )

    def update(self, probabilities: np.ndarray | None) -> None:
        """Sizes and labels from ``probabilities`` (one per candidate shown; None: no belief yet)."""
        if probabilities is not None and len(probabilities) != len(self.candidates):
            probabilities = None
        for k, (c, sphere, label) in enumerate(zip(self.candidates, self.spheres, self.labels)):
            p = None if probabilities is None else float(probabilities[k])
            sphere.radius = _RADIUS_M[0] if p is None else _RADIUS_M[0] + (_RADIUS_M[1] - _RADIUS_M[0]) * p
            label.text = f"{self.name} #{c.candidate_id}" + ("" if p is None else f"  p={p:.2f}")
