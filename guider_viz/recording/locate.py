"""Which file holds a recording, in which format, and where recordings are.

A recording is a bare file (``.mcap``, ROS 1 ``.bag``, rosbag2 ``.db3``; the
format is told by its first bytes, the name only words the error), a
rosbag2 folder (``metadata.yaml`` naming one ``.mcap`` or ``.db3`` file), or
an episode ``DATASET/episode_NNNNNN`` of a LeRobot dataset (see :mod:`.lerobot`).
"""

from __future__ import annotations

import os
from pathlib import Path

from ruamel.yaml import YAML, YAMLError

from guider_viz.errors import RecordingError
from guider_viz.recording import lerobot
from guider_viz.recording.mcap_index import MAGIC as MCAP_MAGIC
from guider_viz.recording.mcap_index import McapIndex
from guider_viz.recording.ros1_bag import MAGIC as BAG_MAGIC
from guider_viz.recording.ros1_bag import Ros1BagIndex
from guider_viz.recording.source import MessageSource
from guider_viz.recording.sqlite_index import SQLITE_MAGIC, Sqlite3Index

#: File name endings of bare recordings.
SUFFIXES = (".mcap", ".bag", ".db3")
_STORAGE_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3"}


def resolve_source_path(path: str | Path) -> Path:
    """The data file behind a bare file or a rosbag2 folder; RecordingError explains what is wrong."""
    path = Path(path)
    if lerobot.dataset_root(path) is not None:
        return path  # an episode is its own source
    if not path.exists():
        raise RecordingError(path, "no such file or folder")
    if path.is_file():
        return resolve_source_path(path.parent) if path.name == "metadata.yaml" else path
    metadata = path / "metadata.yaml"
    if metadata.exists():
        try:
            info = YAML(typ="safe").load(metadata.read_text())["rosbag2_bagfile_information"]
            storage = info.get("storage_identifier", "")
            files = list(info.get("relative_file_paths") or [])
            compression = info.get("compression_format")
        except (YAMLError, KeyError, TypeError, AttributeError, UnicodeDecodeError) as exc:
            raise RecordingError(metadata, f"not a rosbag2 metadata file: {exc}") from None
        if storage not in _STORAGE_SUFFIX:
            raise RecordingError(path, f"unknown rosbag2 storage {storage!r} (expected mcap or sqlite3)")
        if compression:
            raise RecordingError(
                path, f"rosbag2 file compression {compression!r} is not supported (MCAP chunk compression is)"
            )
        if len(files) != 1:
            raise RecordingError(path, f"split bags ({len(files)} files) are not supported yet")
        data = path / str(files[0])
        if not data.is_file():
            raise RecordingError(path, f"metadata.yaml lists {files[0]}, which is missing")
        return data
    found = sorted(p for p in path.iterdir() if p.suffix in SUFFIXES and p.is_file())
    if len(found) == 1:
        return found[0]
    raise RecordingError(path, "folder holds no metadata.yaml and not exactly one .mcap, .db3 or .bag file")


def open_source(path: str | Path) -> MessageSource:
    """The message source of a recording file, its format told by its first bytes."""
    path = Path(path)
    if lerobot.dataset_root(path) is not None:
        return lerobot.LeRobotEpisodeSource(path)
    try:
        with open(path, "rb") as f:
            head = f.read(len(SQLITE_MAGIC))
    except OSError as exc:
        raise RecordingError(path, f"cannot open file: {exc.strerror}") from None
    if head.startswith(MCAP_MAGIC):
        return McapIndex(path)
    if head.startswith(BAG_MAGIC[:9]):
        return Ros1BagIndex(path)
    if head.startswith(SQLITE_MAGIC):
        return Sqlite3Index(path)
    if not head:
        raise RecordingError(path, "file is empty")
    expected = {".mcap": "an MCAP file", ".bag": "a ROS 1 bag", ".db3": "an sqlite3 database"}
    what = expected.get(path.suffix, "a recording (MCAP, ROS 1 bag or rosbag2 sqlite3)")
    raise RecordingError(path, f"not {what} (bad magic bytes)")


def find_recordings(folder: str | Path) -> list[Path]:
    """Recordings under ``folder``: rosbag2 folders (with metadata.yaml), bare .mcap/.bag/.db3 files and the
    episodes of LeRobot datasets, sorted."""
    found: list[Path] = []
    seen: set[str] = set()
    for root, dirs, files in os.walk(folder, followlinks=True):  # datasets are often symlinked in
        real = os.path.realpath(root)
        if real in seen:  # a symlink cycle or a second link to the same folder
            dirs[:] = []
            continue
        seen.add(real)
        if "metadata.yaml" in files:
            found.append(Path(root))
            dirs[:] = []
            continue
        if lerobot.is_dataset(root):
            found.extend(lerobot.find_episodes(root))
            dirs[:] = []
            continue
        found.extend(Path(root) / f for f in files if Path(f).suffix in SUFFIXES and (Path(root) / f).is_file())
    return sorted(found)


def is_recording(path: str | Path) -> bool:
    """True when ``path`` itself is one recording (a file, a rosbag2 folder with metadata.yaml, a LeRobot episode)."""
    path = Path(path)
    return path.is_file() or (path / "metadata.yaml").exists() or lerobot.dataset_root(path) is not None
