"""The active step's candidates in 3D: coloured regions, a floating label each, the prediction and
the labelled target. Clicking a candidate's handle picks it as the true target."""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
import viser

from guider_viz.types import Candidate

_MAX_POINTS_PER_CANDIDATE = 3000


class CandidateLayer:
    """Scene nodes under ``/step`` for one tab; ``show`` replaces them, ``update`` restyles them."""

    def __init__(self, client: viser.ClientHandle, on_pick: Callable[[Candidate], None]) -> None:
        self.client = client
        self._on_pick = on_pick
        self._nodes: list = []
        self._labels: list[viser.LabelHandle] = []
        self._handles: list[viser.IcosphereHandle] = []
        self._candidates: tuple[Candidate, ...] = ()
        self._prediction: viser.IcosphereHandle | None = None
        self._target: viser.IcosphereHandle | None = None

    def clear(self) -> None:
        for node in self._nodes:
            node.remove()
        self._nodes, self._labels, self._handles, self._candidates = [], [], [], ()
        self._prediction = self._target = None

    def show(self, candidates: Sequence[Candidate], colors: np.ndarray) -> None:
        """Draw ``candidates`` (colour ``colors[k]``) with their labels and pick handles."""
        self.clear()
        scene = self.client.scene
        self._candidates = tuple(candidates)
        for k, c in enumerate(candidates):
            points = c.points_base[:: max(len(c.points_base) // _MAX_POINTS_PER_CANDIDATE, 1)].astype(np.float32)
            if len(points):
                self._nodes.append(
                    scene.add_point_cloud(
                        f"/step/candidate_{c.candidate_id}/points",
                        points,
                        colors[k],
                        point_size=0.004,
                        point_shape="circle",
                    )
                )
            r, g, b = (int(v) for v in colors[k])
            handle = scene.add_icosphere(
                f"/step/candidate_{c.candidate_id}/handle",
                radius=0.012,
                color=(r, g, b),
                position=tuple(c.anchor_base),
                opacity=0.8,
            )
            handle.on_click(self._picker(c))
            label = scene.add_label(
                f"/step/candidate_{c.candidate_id}/label",
                f"#{c.candidate_id}",
                position=tuple(c.anchor_base + np.array([0.0, 0.0, 0.04])),
            )
            self._nodes += [handle, label]
            self._handles.append(handle)
            self._labels.append(label)
        self._prediction = scene.add_icosphere(
            "/step/prediction", radius=0.02, color=(255, 40, 40), opacity=0.35, visible=False
        )
        self._target = scene.add_icosphere(
            "/step/target", radius=0.025, color=(40, 220, 40), opacity=0.3, visible=False
        )
        self._nodes += [self._prediction, self._target]

    def _picker(self, candidate: Candidate) -> Callable[[object], None]:
        """The click callback of ``candidate``'s handle."""
        return lambda _event: self._on_pick(candidate)

    def update(self, probabilities: np.ndarray | None, target_point: np.ndarray | None) -> None:
        """Label texts and handle sizes from ``probabilities``; the prediction and target markers."""
        prediction, target = self._prediction, self._target
        if not self._candidates or prediction is None or target is None:
            return
        for k, (c, label, handle) in enumerate(zip(self._candidates, self._labels, self._handles)):
            p = None if probabilities is None else float(probabilities[k])
            label.text = f"#{c.candidate_id}" + ("" if p is None else f"  p={p:.2f}")
            handle.radius = 0.012 if p is None else 0.007 + 0.02 * p
        if probabilities is not None and len(probabilities):
            best = self._candidates[int(np.argmax(probabilities))]
            prediction.position = tuple(best.anchor_base)
            prediction.visible = True
        if target_point is not None:
            target.position = tuple(target_point)
            target.visible = True
        else:
            target.visible = False
