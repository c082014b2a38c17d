"""A folder of recordings with everything every entry point works on: settings, label store, replay cache.

:class:`Settings` is the config file read once (``--config``, else the ``guider-viz.toml`` beside the
recordings): how to read recordings (``[topics]``, ``[recording]``), perception with its per-scenario
overrides, the estimators and their parameters (``[intent]``), and the evaluation options of the command.
A :class:`Workspace` holds those settings, the label store's path and the replay cache; ``evaluate``,
``view``, ``serve`` (both servers get the same one), ``perceive``, the dashboard and the web app take one.

Label policy (:meth:`Workspace.labels`): a recording's labels are the store's once it holds steps for it,
else its simulator ground truth; viewing writes nothing, and the ground truth (or the trigger presses) is
stored with the first edit only (the ``shown`` steps the dashboard, the web app and the ``labels`` commands hand to
the store); :mod:`guider_viz.annotations.policy` decides both for every one of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from guider_viz import __version__
from guider_viz.annotations import LabelStore, RecordingLabels
from guider_viz.annotations.io import ground_truth_labels
from guider_viz.annotations.location import default_db_path
from guider_viz.annotations.policy import first_edit, shown_labels
from guider_viz.annotations.store import DEFAULT_ANNOTATOR
from guider_viz.cache import ResultCache, default_cache_dir, plain_value
from guider_viz.config import RecordingConfig, find_config, parse_recording_config, read_toml
from guider_viz.errors import ConfigError
from guider_viz.evaluation_config import EvaluationConfig, ReplayConfig
from guider_viz.intent import IntentConfig, intent_config_from_dict
from guider_viz.perception.config import PerceptionConfig, parse_perception_config
from guider_viz.perception.products import PerceptionMode

if TYPE_CHECKING:  # the replay machinery and the recording readers: imported by the methods that use them
    from guider_viz.perception.pipeline import Pipeline
    from guider_viz.session import Session


@dataclass(frozen=True)
class Settings:
    """Every setting of a run: the config file's sections and the command's evaluation options."""

    source: Path | None  # the TOML file read (None: every default)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)

    @classmethod
    def load(
        cls,
        path: Path | None,
        estimators: Sequence[str] | None = None,
        mode: PerceptionMode = PerceptionMode.GRASP,
        replay: ReplayConfig = ReplayConfig(),
    ) -> Settings:
        """The settings of the TOML file ``path`` (one read; defaults when None) and the command's options.

        ``estimators`` None runs the file's ``[intent] estimators`` (default: guider).
        """
        data = read_toml(path) if path is not None else {}
        where = str(path) if path is not None else "defaults"
        try:
            perception = data.get("perception", {})
            if not isinstance(perception, dict):
                raise ConfigError(f"{where}: [perception] must be a table")
            intent = intent_config_from_dict(data.get("intent", {}), f"{where}: [intent]")
            evaluation = EvaluationConfig(
                estimators=tuple(estimators) if estimators else intent.estimators,
                mode=mode,
                perception=parse_perception_config(perception, where, path.parent if path is not None else Path(".")),
                intent=intent,
                replay=replay,
                recording=parse_recording_config(data, where),
            )
        except ConfigError as exc:  # every message names the file (a record's own check does not know it)
            raise (exc if str(exc).startswith(where) else ConfigError(f"{where}: {exc}")) from None
        return cls(Path(path) if path is not None else None, evaluation)

    @property
    def recording(self) -> RecordingConfig:
        return self.evaluation.recording

    @property
    def perception(self) -> PerceptionConfig:
        """The perception settings before any scenario's overrides (see :meth:`Workspace.pipeline_for`)."""
        return self.evaluation.perception

    @property
    def intent(self) -> IntentConfig:
        return self.evaluation.intent

    def document(self) -> dict[str, Any]:
        """The settings as plain JSON values, with the guider-viz version: what a report records."""
        return {
            "guider_viz_version": __version__,
            "config_file": str(self.source) if self.source else None,
            **plain_value(self.evaluation),
        }


@dataclass(frozen=True)
class ResolvedPipeline:
    """F_static as it runs for one scenario, and the cache key of the steps it replays."""

    scenario: str | None
    pipeline: Pipeline
    cache_key: str

    @property
    def perception(self) -> PerceptionConfig:
        """The resolved perception config (the scenario's overrides applied)."""
        return self.pipeline.config


@dataclass(frozen=True)
class Workspace:
    """Recordings with their settings, label store (``db_path``) and replay cache."""

    paths: tuple[Path, ...]
    settings: Settings
    db_path: Path
    cache: ResultCache

    @classmethod
    def open(
        cls,
        paths: Sequence[Path],
        config: Path | None = None,
        db: Path | None = None,
        cache_dir: Path | None = None,
        use_cache: bool = True,
        estimators: Sequence[str] | None = None,
        mode: PerceptionMode = PerceptionMode.GRASP,
        replay: ReplayConfig = ReplayConfig(),
    ) -> Workspace:
        """The workspace of ``paths`` (recordings, or the folder holding them).

        ``config`` defaults to the guider-viz.toml beside the recordings, ``db`` to the labels.sqlite beside them
        (LabelError when they are in different folders), ``cache_dir`` to :func:`default_cache_dir`;
        ``use_cache=False`` makes every cache lookup a miss.
        """
        paths = tuple(Path(p) for p in paths)
        settings = Settings.load(config if config is not None else find_config(list(paths)), estimators, mode, replay)
        cache = ResultCache(cache_dir if cache_dir is not None else default_cache_dir(), enabled=use_cache)
        return cls(paths, settings, Path(db) if db is not None else default_db_path(list(paths)), cache)

    @property
    def config(self) -> EvaluationConfig:
        """The evaluation config every replay and score of this workspace uses."""
        return self.settings.evaluation

    def with_evaluation(self, **changes: Any) -> Workspace:
        """This workspace with some fields of the evaluation config changed (e.g. ``estimators``, ``mode``)."""
        return replace(self, settings=replace(self.settings, evaluation=replace(self.config, **changes)))

    def pipeline_for(self, scenario: str | None) -> ResolvedPipeline:
        """The pipeline of ``scenario`` (its overrides applied, when the config has any) and its cache key."""
        from guider_viz.evaluation import replay_key, scenario_pipeline
        from guider_viz.perception.pipeline import Pipeline

        pipeline = (
            scenario_pipeline(self.config, scenario) if scenario is not None else Pipeline(self.config.perception)
        )
        return ResolvedPipeline(scenario, pipeline, replay_key(self.config, pipeline))

    def labels(self, session: Session, store: LabelStore | None = None) -> RecordingLabels | None:
        """The labels that count for ``session``: the store's (``store``, else the workspace's store when it
        exists; the config's annotator, else each step's adjudicated label) once it has steps for the recording,
        else its ground truth, else None. Writes nothing."""
        from guider_viz.evaluation import labels_from, recording_labels

        who = self.config.annotator, self.config.reviewer
        return recording_labels(session, store, *who) if store is not None else labels_from(session, self.db_path, *who)

    def shown(self, session: Session, store: LabelStore, annotator: str = DEFAULT_ANNOTATOR) -> dict[str, Any]:
        """The keyword arguments of ``annotator``'s next write of the recording (the label policy's
        :func:`~guider_viz.annotations.policy.first_edit`): with the first edit, the steps shown (ground truth or
        trigger presses, audited as the ground truth's where they are); once the store holds the recording's steps
        the annotator only, so later edits change only what they name."""
        rec = session.recording
        truth = session.ground_truth
        shown = shown_labels(
            store.recording(rec.fingerprint, annotator=annotator),
            None if truth is None else ground_truth_labels(session.path, truth),
        )
        pressed = [int(t) for t in rec.trigger_times_ns()]
        return first_edit(shown, rec.fingerprint, session.path, rec.start_ns, rec.end_ns, pressed, annotator)

    def open_store(self) -> LabelStore:
        """The label store (created when missing); the caller closes it."""
        return LabelStore(self.db_path)
