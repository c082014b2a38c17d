"""A TF buffer: static and dynamic transforms, looked up at any time.

Dynamic edges interpolate (linear translation, slerp rotation) between the
samples around the query time and hold the first/last sample outside them.
Lookups walk the frame tree in either direction, like tf2's ``lookupTransform``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from guider_viz.geometry import (
    invert_transform,
    make_transform,
    matrix_to_quaternion,
    quaternion_to_matrix,
    slerp,
)
from guider_viz.types import StampedTransform


class TfLookupError(LookupError):
    """No chain of transforms connects the two frames."""


@dataclass(frozen=True)
class _Edge:
    """Samples of ``T_parent_child`` over time (a single sample when static)."""

    times_ns: np.ndarray
    translations: np.ndarray
    quaternions: np.ndarray

    def at(self, t_ns: int) -> np.ndarray:
        times = self.times_ns
        if len(times) == 1 or t_ns <= times[0] or t_ns >= times[-1]:
            i = 0 if len(times) == 1 or t_ns <= times[0] else len(times) - 1
            return make_transform(quaternion_to_matrix(self.quaternions[i]), self.translations[i])
        j = int(np.searchsorted(times, t_ns, side="right"))
        i = j - 1
        alpha = (t_ns - times[i]) / max(times[j] - times[i], 1)
        q = slerp(self.quaternions[i], self.quaternions[j], float(alpha))
        t = (1 - alpha) * self.translations[i] + alpha * self.translations[j]
        return make_transform(quaternion_to_matrix(q), t)


class TfBuffer:
    """Transforms between named frames; ``lookup(target, source, t)`` gives ``T_target_source``."""

    def __init__(self, dynamic: list[StampedTransform], static: list[StampedTransform]) -> None:
        self._edges: dict[tuple[str, str], _Edge] = {}
        self._neighbours: dict[str, set[str]] = {}
        for group in (dynamic, static):  # a static edge replaces a dynamic one of the same name
            by_edge: dict[tuple[str, str], list[StampedTransform]] = {}
            for tf in group:
                by_edge.setdefault((tf.parent, tf.child), []).append(tf)
            for key, samples in by_edge.items():
                if group is static:
                    samples = samples[-1:]
                samples.sort(key=lambda s: s.stamp_ns)
                self._edges[key] = _Edge(
                    np.array([s.stamp_ns for s in samples], dtype=np.int64),
                    np.array([s.T_parent_child[:3, 3] for s in samples]),
                    np.array([matrix_to_quaternion(s.T_parent_child[:3, :3]) for s in samples]),
                )
                self._neighbours.setdefault(key[0], set()).add(key[1])
                self._neighbours.setdefault(key[1], set()).add(key[0])

    @property
    def frames(self) -> tuple[str, ...]:
        return tuple(sorted(self._neighbours))

    def can_transform(self, target: str, source: str) -> bool:
        return self._path(target, source) is not None

    def _path(self, target: str, source: str) -> list[str] | None:
        if target == source:
            return [target]
        if target not in self._neighbours or source not in self._neighbours:
            return None
        previous = {target: target}
        queue = deque([target])
        while queue:
            frame = queue.popleft()
            for nxt in self._neighbours[frame]:
                if nxt not in previous:
                    previous[nxt] = frame
                    if nxt == source:
                        path = [source]
                        while path[-1] != target:
                            path.append(previous[path[-1]])
                        return path[::-1]
                    queue.append(nxt)
        return None

    def lookup(self, target: str, source: str, t_ns: int) -> np.ndarray:
        """``T_target_source`` at ``t_ns``; raises :class:`TfLookupError` when not connected."""
        path = self._path(target, source)
        if path is None:
            raise TfLookupError(f"no transform chain from {source!r} to {target!r} (frames: {', '.join(self.frames)})")
        T = np.eye(4)
        for a, b in zip(path[:-1], path[1:]):
            if (a, b) in self._edges:
                T = T @ self._edges[(a, b)].at(t_ns)
            else:
                T = T @ invert_transform(self._edges[(b, a)].at(t_ns))
        return T
