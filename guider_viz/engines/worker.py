"""Recordings kept open in a worker process between the tasks of one recording.

A task per recording-step (the Ray engine) would otherwise open its recording again and read its
joint states, TF and Joy again for each step (and the task that lists its steps once more): most of
a task's time on short steps. A worker keeps the last :data:`MAX_OPEN` sessions it used (the least
recently used one is closed), and a session is reused only while the recording's files are
unchanged (size and modification time) and it is read with the same recording config.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path

from guider_viz.cache import config_hash
from guider_viz.config import RecordingConfig
from guider_viz.session import Session

#: Sessions one worker process keeps open (each holds its series and at most its frame cache of decoded frames).
MAX_OPEN = 4

_open: OrderedDict[tuple, Session] = OrderedDict()


def _stamp(path: Path) -> tuple:
    """Size and modification time of ``path`` and, for a folder, of each file in it."""
    st = path.stat()
    files: tuple[tuple[str, int, int], ...] = ()
    if path.is_dir():
        files = tuple(sorted((e.name, e.stat().st_size, e.stat().st_mtime_ns) for e in os.scandir(path) if e.is_file()))
    return st.st_size, st.st_mtime_ns, files


def worker_session(path: Path, config: RecordingConfig) -> Session:
    """An open session of ``path`` read with ``config``: the one this process opened before, while still current."""
    resolved = Path(path).resolve()
    key = (str(resolved), config_hash(config), _stamp(resolved))
    session = _open.pop(key, None)
    if session is None:
        stale = [k for k in _open if k[:2] == key[:2]]  # the same recording, changed on disk since
        for k in stale:
            _open.pop(k).close()
        session = Session(path, config)
    _open[key] = session
    while len(_open) > MAX_OPEN:
        _open.popitem(last=False)[1].close()
    return session


def close_worker_sessions() -> None:
    """Close every session this process keeps open."""
    while _open:
        _open.popitem()[1].close()
