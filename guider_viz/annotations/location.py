"""Where a folder of recordings keeps its labels: ``labels.sqlite`` beside the recordings."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from guider_viz.errors import LabelError

DB_NAME = "labels.sqlite"


def recordings_folder(path: Path) -> Path:
    """The folder holding a recording (a rosbag2 folder, its .mcap, a bare .mcap), or a folder of recordings itself.

    Symbolic links are not followed: a recording opened through a linked folder (or a linked .mcap) has its
    labels beside the path given, where its user looks for them.
    """
    from guider_viz.recording import is_recording  # the readers only when a path is looked at

    path = Path(os.path.abspath(path))
    if not is_recording(path):
        return path
    if path.is_file():
        return path.parent.parent if (path.parent / "metadata.yaml").exists() else path.parent
    return path.parent


def default_db_path(paths: Sequence[Path]) -> Path:
    """``<folder of the recordings>/labels.sqlite``; LabelError when there are none or they live in different
    folders."""
    folders = sorted({recordings_folder(p) for p in paths})
    if not folders:
        raise LabelError("no recordings named to find the label database by; pass --db")
    if len(folders) > 1:
        raise LabelError(f"recordings are in different folders ({', '.join(map(str, folders))}); pass --db")
    return folders[0] / DB_NAME
