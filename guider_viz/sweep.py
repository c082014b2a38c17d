"""Parameter sweeps: evaluate a grid or a random sample of settings over recordings and rank them.

A setting is a dotted name into the frozen configs, the same path as in a TOML file:
``intent.guider.beta``, ``intent.guider.motion.smoothing_s``, ``perception.geometry.clearance_m``.
Each value is parsed as the type of the setting's default and checked by the config's own
validation, before anything runs. Every point of the sweep is one EvaluationConfig; all of them
go to the engine as one batch of tasks. The outputs::

    sweep.csv     one row per point and estimator: the settings, then the overall aggregates
    sweep.md      the same as a Markdown table, best first, with notes
    sweep.png/svg the objective (and TCP, stability) against each swept setting
    best.toml     the best point as a TOML fragment for guider-viz.toml

A scenario's own perception overrides (``[perception.scenarios.<name>]``) still win over a
swept value on that scenario's recordings; the notes say where that happens.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import random
from dataclasses import dataclass, fields, is_dataclass, replace
from enum import Enum
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from guider_viz.cache import ResultCache
from guider_viz.engines import Engine
from guider_viz.errors import ConfigError
from guider_viz.evaluation import EvaluationConfig, StepEvaluation, evaluate_configs
from guider_viz.metrics import aggregate_by_scenario
from guider_viz.report.tables import aggregate_dict

#: Where a swept name may point: the sections a guider-viz.toml holds.
SECTIONS = ("intent", "perception")
SEARCHES = ("grid", "random")


@dataclass(frozen=True)
class Objective:
    """A column of the summary to rank the points by."""

    column: str
    higher_is_better: bool
    description: str


#: ``--objective`` choices; ties go to the lower mean TCP, then to the earlier point.
OBJECTIVES = {
    "tcp_within_8s": Objective("tcp_within_8s", True, "steps with TCP <= 8 s"),
    "tcp_mean": Objective("tcp_mean_s", False, "mean TCP (s) over the steps that reach one"),
    "tcp_median": Objective("tcp_median_s", False, "median TCP (s)"),
    "rtcp_mean": Objective("rtcp_mean_s", True, "mean RTCP (s): time left before the grasp"),
    "stability_mean": Objective("stability_mean", True, "mean prediction stability"),
    "full_stability": Objective("full_stability", True, "steps with 100 % stability"),
    "target_within": Objective("target_within", True, "steps whose candidates hold the target"),
}
COLUMNS = (
    "estimator",
    "steps",
    "scored",
    "target_within",
    "tcp_within_8s",
    "full_stability",
    "never_confident",
    "tcp_mean_s",
    "tcp_median_s",
    "rtcp_mean_s",
    "stability_mean",
    "stability_median",
)


@dataclass(frozen=True)
class Axis:
    """One swept setting and the values it takes."""

    name: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class PointResult:
    """One point of the sweep: its settings and the overall aggregate of each estimator (columns of COLUMNS)."""

    settings: Mapping[str, Any]
    rows: tuple[Mapping[str, Any], ...]


def _children(node: Any) -> dict[str, Any]:
    return {f.name: getattr(node, f.name) for f in fields(node)} if is_dataclass(node) else {}


def setting_value(config: EvaluationConfig, name: str) -> Any:
    """The current value of dotted setting ``name``; ConfigError naming the valid choices when there is none."""
    parts = name.split(".")
    if parts[0] not in SECTIONS:
        raise ConfigError(
            f"cannot sweep {name!r}: a setting starts with one of {', '.join(SECTIONS)} (e.g. intent.guider.beta)"
        )
    node: Any = config
    for depth, part in enumerate(parts):
        children = _children(node)
        if part not in children:
            where = ".".join(parts[:depth]) or "the config"
            raise ConfigError(f"unknown setting {name!r}: {where} has {', '.join(sorted(children)) or 'no settings'}")
        node = children[part]
    if is_dataclass(node):
        raise ConfigError(f"{name!r} is a section; name one of its settings: {', '.join(sorted(_children(node)))}")
    if not isinstance(node, (bool, int, float, str, Enum)):
        raise ConfigError(
            f"cannot sweep {name!r}: its value is a {type(node).__name__}, not a number, flag, name or choice"
        )
    return node


def parse_value(name: str, text: str, current: Any) -> Any:
    """``text`` as the type of ``current`` (the setting's present value)."""
    text = text.strip()
    try:
        if isinstance(current, bool):
            if text.lower() not in ("true", "false"):
                raise ValueError
            return text.lower() == "true"
        if isinstance(current, Enum):
            return type(current)(text)
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            value = float(text)
            if not math.isfinite(value):
                raise ValueError
            return value
        return text
    except ValueError:
        kind = (
            "true or false"
            if isinstance(current, bool)
            else f"one of {', '.join(e.value for e in type(current))}"
            if isinstance(current, Enum)
            else "an integer"
            if isinstance(current, int)
            else "a number"
        )
        raise ConfigError(f"{name}={text!r}: expected {kind}") from None


def with_setting(config: EvaluationConfig, name: str, value: Any) -> EvaluationConfig:
    """``config`` with dotted setting ``name`` set to ``value``, checked by the config's own validation."""
    setting_value(config, name)

    def set_in(node: Any, parts: list[str]) -> Any:
        head = parts[0]
        child = value if len(parts) == 1 else set_in(getattr(node, head), parts[1:])
        return replace(node, **{head: child})

    try:
        return set_in(config, name.split("."))
    except ConfigError as exc:
        raise ConfigError(f"{name}={value!r}: {exc}") from None


def parse_axis(text: str, base: EvaluationConfig) -> Axis:
    """``name=v1,v2,...`` as an Axis, every value parsed and validated against ``base``."""
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or not values.strip():
        raise ConfigError(f"{text!r}: a swept setting is NAME=VALUE[,VALUE...], e.g. intent.guider.beta=1,2,4,8")
    current = setting_value(base, name)
    parsed = tuple(dict.fromkeys(parse_value(name, v, current) for v in values.split(",") if v.strip()))
    for v in parsed:
        with_setting(base, name, v)
    return Axis(name, parsed)


def is_setting(text: str) -> bool:
    """Whether a command-line word is a swept setting (``intent.x=...``, ``perception.x=...``) rather than a path."""
    name, sep, _ = text.partition("=")
    return bool(sep) and name.split(".")[0] in SECTIONS and not Path(text).exists()


def points(
    axes: Sequence[Axis], search: str = "grid", samples: int | None = None, seed: int = 0
) -> list[dict[str, Any]]:
    """The settings of every point: the full grid, or ``samples`` distinct grid points drawn at random (seeded)."""
    if search not in SEARCHES:
        raise ConfigError(f"unknown search {search!r}; choose from {', '.join(SEARCHES)}")
    if not axes:
        raise ConfigError("nothing to sweep: give at least one NAME=VALUE[,VALUE...]")
    names = [a.name for a in axes]
    if len(set(names)) != len(names):
        raise ConfigError(f"a setting is swept twice: {', '.join(n for n in names if names.count(n) > 1)}")
    grid = [dict(zip(names, combo)) for combo in itertools.product(*(a.values for a in axes))]
    if search == "grid":
        return grid
    if samples is None or samples < 1:
        raise ConfigError("--search random needs --samples N (N >= 1)")
    chosen = sorted(random.Random(seed).sample(range(len(grid)), min(samples, len(grid))))
    return [grid[i] for i in chosen]


def point_config(base: EvaluationConfig, settings: Mapping[str, Any]) -> EvaluationConfig:
    config = base
    for name, value in settings.items():
        config = with_setting(config, name, value)
    return config


def _summary_row(a: dict[str, Any]) -> dict[str, Any]:
    return {
        "estimator": a["estimator"],
        "steps": a["steps"],
        "scored": a["scored"],
        "target_within": a["target_within"],
        "tcp_within_8s": a["tcp_within_8s"],
        "full_stability": a["full_stability"],
        "never_confident": a["never_confident"],
        "tcp_mean_s": a["tcp_s"]["mean"],
        "tcp_median_s": a["tcp_s"]["median"],
        "rtcp_mean_s": a["rtcp_s"]["mean"],
        "stability_mean": a["stability"]["mean"],
        "stability_median": a["stability"]["median"],
    }


def summarise(settings: Mapping[str, Any], evaluations: Sequence[StepEvaluation]) -> PointResult:
    """The overall aggregate (all scenarios) of each estimator at one point."""
    overall = [aggregate_dict(a) for a in aggregate_by_scenario(e.metrics for e in evaluations) if a.scenario is None]
    return PointResult(dict(settings), tuple(_summary_row(a) for a in overall))


def run_sweep(
    paths: Sequence[Path],
    base: EvaluationConfig,
    settings: Sequence[Mapping[str, Any]],
    db_path: Path | None,
    cache: ResultCache,
    engine: Engine,
    progress: Callable[[int, Path], object] | None = None,
) -> list[PointResult]:
    """Evaluate every point over every recording on ``engine`` (one batch), one PointResult per point."""
    configs = [point_config(base, s) for s in settings]
    return [
        summarise(s, e) for s, e in zip(settings, evaluate_configs(paths, configs, db_path, cache, engine, progress))
    ]


def check_ranking(objective: str, estimator: str, base: EvaluationConfig) -> None:
    """ConfigError unless ``objective`` is known and ``estimator`` is evaluated (checked before a sweep runs)."""
    if objective not in OBJECTIVES:
        raise ConfigError(f"unknown objective {objective!r}; choose from {', '.join(OBJECTIVES)}")
    if estimator not in base.estimators:
        raise ConfigError(
            f"the points are ranked for {estimator!r}, which is not among the evaluated estimators "
            f"({', '.join(base.estimators)})"
        )


def ranked(
    results: Sequence[PointResult], objective: str, estimator: str
) -> list[tuple[PointResult, Mapping[str, Any]]]:
    """The points with ``estimator``'s row, best first by ``objective`` (missing values last; ties: lower mean TCP)."""
    goal = OBJECTIVES[objective]
    rows = [
        (r, next(row for row in r.rows if row["estimator"] == estimator))
        for r in results
        if any(row["estimator"] == estimator for row in r.rows)
    ]

    def key(item: tuple[PointResult, Mapping[str, Any]]) -> tuple:
        value, tcp = item[1][goal.column], item[1]["tcp_mean_s"]
        primary = math.inf if value is None else (-value if goal.higher_is_better else value)
        return primary, math.inf if tcp is None else tcp

    return sorted(rows, key=key)  # stable: equal points keep their sweep order


def overridden(base: EvaluationConfig, names: Sequence[str]) -> list[str]:
    """Notes on swept perception settings that a scenario's own overrides replace on its recordings."""
    notes = []
    for name in names:
        parts = name.split(".")
        if parts[0] != "perception" or len(parts) != 3:
            continue
        for scenario, sections in base.perception.scenarios.items():
            if parts[2] in sections.get(parts[1], {}):
                notes.append(
                    f"{name} is set to {sections[parts[1]][parts[2]]!r} for scenario {scenario!r} by the config: "
                    f"its recordings keep that value"
                )
    return notes


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, Enum):
        return str(value.value)
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def sweep_csv(results: Sequence[PointResult]) -> str:
    names = list(results[0].settings) if results else []
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["point", *names, *COLUMNS])
    for i, r in enumerate(results):
        for row in r.rows:
            writer.writerow([i, *(_cell(r.settings[n]) for n in names), *(_cell(row[c]) for c in COLUMNS)])
    return out.getvalue()


def sweep_markdown(results: Sequence[PointResult], objective: str, estimator: str, notes: Sequence[str]) -> str:
    order = ranked(results, objective, estimator)
    names = list(results[0].settings) if results else []
    goal = OBJECTIVES[objective]
    lines = [
        "# guider-viz sweep",
        "",
        f"{len(results)} points, ranked for {estimator} by {objective} ({goal.description}, "
        f"{'higher' if goal.higher_is_better else 'lower'} is better; ties: lower mean TCP). "
        "Aggregates over all recordings.",
        "",
    ]
    head = ["rank", *names, *COLUMNS[1:]]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for rank, (r, row) in enumerate(order, 1):
        lines.append(
            "| "
            + " | ".join([str(rank), *(_cell(r.settings[n]) for n in names), *(_cell(row[c]) for c in COLUMNS[1:])])
            + " |"
        )
    if notes:
        lines += ["", "Notes:", ""] + [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, Enum):
        value = value.value
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    return json.dumps(value)  # a TOML basic string


def best_toml(best: PointResult, objective: str, estimator: str) -> str:
    """The best point's settings as a TOML fragment: one table per section path."""
    tables: dict[str, list[str]] = {}
    for name, value in best.settings.items():
        section, _, key = name.rpartition(".")
        tables.setdefault(section, []).append(f"{key} = {_toml_value(value)}")
    lines = [f"# Best point of a guider-viz sweep for {estimator} by {objective}; paste into guider-viz.toml."]
    for section, entries in tables.items():
        lines += ["", f"[{section}]", *entries]
    return "\n".join(lines) + "\n"


def sweep_figure(results: Sequence[PointResult], objective: str, estimator: str):  # -> matplotlib Figure
    """One column per swept setting: the objective, mean TCP and mean stability against its values, a line
    per combination of the other settings (the points of a random search stay unconnected)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results[0].settings)
    metrics = list(dict.fromkeys([OBJECTIVES[objective].column, "tcp_mean_s", "stability_mean"]))
    figure, axes = plt.subplots(len(metrics), len(names), figsize=(3.6 * len(names), 2.3 * len(metrics)), squeeze=False)
    rows = {id(r): row for r, row in ranked(results, objective, estimator)}
    for col, name in enumerate(names):
        groups: dict[tuple, list[PointResult]] = {}
        for r in results:
            groups.setdefault(tuple((n, _cell(v)) for n, v in r.settings.items() if n != name), []).append(r)
        numeric = all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in (r.settings[name] for r in results)
        )
        labels = sorted({_cell(r.settings[name]) for r in results})
        for other, members in list(groups.items())[:10]:
            members = sorted(members, key=lambda r: r.settings[name] if numeric else _cell(r.settings[name]))
            x = [r.settings[name] if numeric else labels.index(_cell(r.settings[name])) for r in members]
            for row_index, metric in enumerate(metrics):
                y = [rows[id(r)][metric] if id(r) in rows else None for r in members]
                y = [math.nan if v is None else v for v in y]
                axes[row_index, col].plot(
                    x, y, "o-", ms=4, lw=1, label=", ".join(f"{n.rsplit('.', 1)[1]}={v}" for n, v in other) or None
                )
        for row_index, metric in enumerate(metrics):
            ax = axes[row_index, col]
            ax.set_ylabel(metric, fontsize=8)
            if not numeric:
                ax.set_xticks(range(len(labels)), labels)
        axes[-1, col].set_xlabel(name, fontsize=8)
        if len(groups) > 1:
            axes[0, col].legend(fontsize=6)
    figure.suptitle(f"sweep · {estimator} · {len(results)} points", fontsize=9)
    figure.tight_layout()
    return figure


def write_sweep(
    results: Sequence[PointResult], out: Path, objective: str, estimator: str, notes: Sequence[str]
) -> PointResult:
    """Write sweep.csv, sweep.md, sweep.png/.svg and best.toml into ``out``; returns the best point."""
    from guider_viz.report.figures import save

    order = ranked(results, objective, estimator)
    if not order:
        raise ConfigError(f"estimator {estimator!r} was not evaluated in this sweep")
    out.mkdir(parents=True, exist_ok=True)
    best = order[0][0]
    for name, text in (
        ("sweep.csv", sweep_csv(results)),
        ("sweep.md", sweep_markdown(results, objective, estimator, notes)),
        ("best.toml", best_toml(best, objective, estimator)),
    ):
        tmp = out / f".{name}.tmp"
        tmp.write_text(text)
        tmp.replace(out / name)
    save(sweep_figure(results, objective, estimator), out / "sweep")
    return best
