"""Goal sets: a step's candidates from a file of known goal positions instead of F_static.

Many datasets give an end-effector (or hand) trajectory and a few known goal positions,
no RGB-D. A goal file (JSON or TOML) lists them in the robot base frame::

    {"units": "m",
     "goals": [{"id": 1, "name": "cup", "position": [0.52, -0.10, 0.04],
                "approach": [0, 0, -1], "prior": 0.3}, ...],
     "trajectories": {"reach_07": [{"id": 1, ...}, ...]}}

``goals`` apply to every trajectory; ``trajectories`` (optional) gives some trajectories
goals of their own. ``approach`` (a unit vector, default straight down) and ``prior``
(default: uniform; the priors of a step's goals are normalised) are optional; ``units``
is one of m, cm, mm. Each goal becomes an Object-Mode candidate whose object is itself.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from guider_viz.errors import ConfigError
from guider_viz.types import Candidate, CandidateKind

#: Length units a goal file or a trajectory may use, in metres.
LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: A goal file larger than this is not a goal file.
MAX_GOAL_FILE_BYTES = 16 * 1024 * 1024
#: Width given to a goal's candidate (the Panda's opening; goals carry no shape).
GOAL_WIDTH_M = 0.04
_DOWN = (0.0, 0.0, -1.0)


@dataclass(frozen=True)
class Goal:
    """One known goal: an integer id, a name, its position (m, base frame), approach axis and prior (None: uniform)."""

    goal_id: int
    name: str
    position: tuple[float, float, float]
    approach: tuple[float, float, float] = _DOWN
    prior: float | None = None


@dataclass(frozen=True)
class GoalSet:
    """The goals of a dataset: the shared ones and per-trajectory overrides."""

    path: str
    goals: tuple[Goal, ...]
    by_trajectory: dict[str, tuple[Goal, ...]]

    def for_trajectory(self, name: str) -> tuple[Goal, ...]:
        """The goals of trajectory ``name`` (its own, else the shared ones)."""
        goals = self.by_trajectory.get(name, self.goals)
        if not goals:
            raise ConfigError(f"{self.path}: no goals for trajectory {name!r} (and no shared 'goals')")
        return goals


def _vector(value: Any, where: str, scale: float = 1.0) -> tuple[float, float, float]:
    if not (
        isinstance(value, (list, tuple))
        and len(value) == 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    ):
        raise ConfigError(f"{where} must be 3 finite numbers")
    return (float(value[0]) * scale, float(value[1]) * scale, float(value[2]) * scale)


def _goal(entry: Any, where: str, scale: float) -> Goal:
    if not isinstance(entry, dict):
        raise ConfigError(f"{where} must be a table with id, name and position")
    unknown = sorted(set(entry) - {"id", "name", "position", "approach", "prior"})
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}; valid: id, name, position, approach, prior")
    goal_id = entry.get("id")
    if not isinstance(goal_id, int) or isinstance(goal_id, bool):
        raise ConfigError(f"{where}: 'id' must be an integer")
    name = entry.get("name", f"goal {goal_id}")
    if not isinstance(name, str):
        raise ConfigError(f"{where}: 'name' must be a string")
    if "position" not in entry:
        raise ConfigError(f"{where}: 'position' is missing")
    position = _vector(entry["position"], f"{where}.position", scale)
    approach = _DOWN
    if "approach" in entry:
        approach = _vector(entry["approach"], f"{where}.approach")
        norm = math.sqrt(sum(a * a for a in approach))
        if norm < 1e-9:
            raise ConfigError(f"{where}.approach must not be zero")
        approach = (approach[0] / norm, approach[1] / norm, approach[2] / norm)
    prior = entry.get("prior")
    if prior is not None and (
        isinstance(prior, bool) or not isinstance(prior, (int, float)) or not math.isfinite(prior) or prior < 0
    ):
        raise ConfigError(f"{where}.prior must be a number >= 0")
    return Goal(goal_id, name, position, approach, None if prior is None else float(prior))


def _goal_list(entries: Any, where: str, scale: float) -> tuple[Goal, ...]:
    if not isinstance(entries, list):
        raise ConfigError(f"{where} must be a list of goals")
    goals = tuple(_goal(e, f"{where}[{i}]", scale) for i, e in enumerate(entries))
    ids = [g.goal_id for g in goals]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{where}: goal ids must be unique, got {ids}")
    return goals


def goal_set_from_dict(data: Any, path: str) -> GoalSet:
    """A :class:`GoalSet` from a parsed goal file (``path`` names it in errors)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a goal file must be a table with 'goals' and/or 'trajectories'")
    unknown = sorted(set(data) - {"units", "goals", "trajectories"})
    if unknown:
        raise ConfigError(f"{path}: unknown keys {unknown}; valid: units, goals, trajectories")
    units = data.get("units", "m")
    if units not in LENGTH_UNITS:
        raise ConfigError(f"{path}: units {units!r} is not one of {', '.join(LENGTH_UNITS)}")
    scale = LENGTH_UNITS[units]
    goals = _goal_list(data.get("goals", []), f"{path}: goals", scale)
    trajectories = data.get("trajectories", {})
    if not isinstance(trajectories, dict):
        raise ConfigError(f"{path}: 'trajectories' must map trajectory names to goal lists")
    by_trajectory = {str(k): _goal_list(v, f"{path}: trajectories.{k}", scale) for k, v in trajectories.items()}
    if not goals and not by_trajectory:
        raise ConfigError(f"{path}: no goals")
    return GoalSet(path, goals, by_trajectory)


def load_goal_set(path: str | Path) -> GoalSet:
    """Read a goal file (``.json`` or ``.toml``)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_GOAL_FILE_BYTES:
            raise ConfigError(f"{path}: {size} bytes is too large for a goal file (at most {MAX_GOAL_FILE_BYTES})")
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read goal file: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: a goal file must be UTF-8 text") from None
    try:
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: invalid {'TOML' if path.suffix.lower() == '.toml' else 'JSON'}: {exc}") from None
    return goal_set_from_dict(data, str(path))


def goal_candidates(goals: Sequence[Goal]) -> tuple[tuple[Candidate, ...], np.ndarray | None]:
    """Object-Mode candidates for ``goals`` (candidate id = object id = goal id) and their prior (None: uniform)."""
    priors = [g.prior for g in goals]
    prior = None
    if any(p is not None for p in priors):
        if any(p is None for p in priors):
            raise ConfigError(f"goals {[g.goal_id for g in goals if g.prior is None]} have no prior while others do")
        prior = np.array(priors, dtype=float)
        if prior.sum() <= 0:
            raise ConfigError("the priors of a step's goals must not all be zero")
        prior = prior / prior.sum()
    share = 1.0 / len(goals)
    candidates = tuple(
        Candidate(
            g.goal_id,
            CandidateKind.OBJECT,
            g.goal_id,
            np.zeros((1, 1), dtype=bool),
            np.array([g.position]),
            np.array(g.position),
            np.array(g.approach),
            GOAL_WIDTH_M,
            share if prior is None else float(prior[k]),
        )
        for k, g in enumerate(goals)
    )
    return candidates, prior
