"""``guider-viz export``: one recording, its replayed steps and labels, to a file other viewers open."""

from __future__ import annotations

import sys
from pathlib import Path

from guider_viz.cache import ResultCache
from guider_viz.errors import ConfigError
from guider_viz.evaluation import EvaluationConfig
from guider_viz.export.trial import collect_trial

#: Export formats by name, and the file suffix each writes.
FORMATS = {"mcap": ".mcap", "rerun": ".rrd"}


def export_format(out: Path, chosen: str | None) -> str:
    """The format asked for, else the one the suffix of ``out`` names; ConfigError when they disagree."""
    by_suffix = next((name for name, suffix in FORMATS.items() if out.suffix == suffix), None)
    name = chosen or by_suffix
    if name is None:
        raise ConfigError(f"{out}: say --format mcap or rerun, or name the file .mcap or .rrd")
    if by_suffix is not None and by_suffix != name:
        raise ConfigError(f"{out}: a {name} export is a {FORMATS[name]} file, not {out.suffix}")
    return name


def export_recording(
    path: Path, out: Path, chosen: str | None, config: EvaluationConfig, db_path: Path | None, cache: ResultCache
) -> Path:
    """Replay and score ``path`` as ``evaluate`` does and write it to ``out`` (MCAP or RRD); returns ``out``."""
    name = export_format(out, chosen)
    if name == "rerun":
        from guider_viz.export.to_rerun import write_rrd as write
    else:
        from guider_viz.export.to_mcap import write_mcap as write
    with collect_trial(path, config, db_path, cache) as trial:
        if trial.replay_missing:
            print(
                f"guider-viz: warning: {path}: no step replayed ({'; '.join(trial.replay_missing)}); "
                "the recording and its labels are exported",
                file=sys.stderr,
            )
        return write(trial, out, progress=True)
