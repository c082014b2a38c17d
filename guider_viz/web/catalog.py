"""The recordings of one folder under opaque ids, opened once and shared by every request.

A recording's id is a short hash of its path relative to the folder, so
clients never send paths and an id can only name a recording found here. A
recording that cannot be opened is listed with its error. Each open recording
is used under its own lock (a recording's file reader is not thread-safe).
"""

from __future__ import annotations

import hashlib
import logging
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2

from guider_viz.annotations import RecordingLabels
from guider_viz.annotations.io import ground_truth_labels
from guider_viz.config import RecordingConfig
from guider_viz.errors import GuiderVizError
from guider_viz.recording import TopicInfo, find_recordings
from guider_viz.session import Session
from guider_viz.web.errors import NotFound

log = logging.getLogger(__name__)
#: Width of thumbnails (px) and how many are kept in memory.
THUMBNAIL_WIDTH = 320
THUMBNAIL_CACHE = 256


def recording_id(folder: Path, path: Path) -> str:
    """The opaque id of a recording: 16 hex digits of the hash of its path relative to the folder."""
    return hashlib.sha256(path.relative_to(folder).as_posix().encode()).hexdigest()[:16]


@dataclass(frozen=True)
class RecordingInfo:
    """What the web app needs of an open recording, read once."""

    fingerprint: str
    start_ns: int
    end_ns: int
    topics: tuple[TopicInfo, ...]
    trigger_times_ns: tuple[int, ...]
    truth: RecordingLabels | None  # the simulator's ground truth as labels, when the recording has one

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9


@dataclass(frozen=True)
class CatalogEntry:
    """One recording of the folder: its id, name and path, and what opening it gave (info or an error)."""

    id: str
    name: str
    path: Path
    info: RecordingInfo | None
    error: str | None


def _open(path: Path, recording: RecordingConfig) -> tuple[Session, RecordingInfo]:
    session = Session(path, recording)
    try:
        rec = session.recording
        truth = session.ground_truth
        info = RecordingInfo(
            rec.fingerprint,
            rec.start_ns,
            rec.end_ns,
            tuple(rec.topics()),
            tuple(int(t) for t in rec.trigger_times_ns()),
            ground_truth_labels(path, truth) if truth is not None else None,
        )
        return session, info
    except BaseException:
        session.close()
        raise


class Catalog:
    """The recordings under ``folder``, rescanned on :meth:`entries`; ``close`` closes the open ones."""

    def __init__(self, folder: Path, recording: RecordingConfig = RecordingConfig()) -> None:
        self.folder = Path(folder).resolve()
        self.recording = recording  # how recordings are read ([topics], [recording] of the workspace's settings)
        self._entries: dict[str, CatalogEntry] = {}
        self._sessions: dict[str, Session] = {}
        self._locks: dict[str, threading.Lock] = {}
        self._lock = threading.Lock()
        self._thumbnails: OrderedDict[tuple[str, int], bytes] = OrderedDict()
        self._thumbnails_lock = threading.Lock()

    def entries(self) -> list[CatalogEntry]:
        """Every recording in the folder now (new ones are opened, vanished ones closed), sorted by path."""
        paths = {recording_id(self.folder, p): p for p in find_recordings(self.folder)}
        with self._lock:
            for rid in set(self._entries) - set(paths):
                del self._entries[rid]
                session = self._sessions.pop(rid, None)
                if session is not None:
                    session.close()
            for rid, path in paths.items():
                if rid not in self._entries:
                    self._entries[rid] = self._add(rid, path)
            return sorted(self._entries.values(), key=lambda e: e.path)

    def _add(self, rid: str, path: Path) -> CatalogEntry:
        try:
            session, info = _open(path, self.recording)
        except GuiderVizError as exc:  # named relative to the folder: clients need not learn where it is
            return CatalogEntry(rid, path.name, path, None, str(exc).replace(f"{self.folder}/", ""))
        except Exception:  # a bug in a reader must not take the listing down; it is logged in full
            log.exception("opening %s failed", path)
            return CatalogEntry(
                rid, path.name, path, None, f"{path.name}: cannot be opened (internal error, see the server log)"
            )
        self._sessions[rid] = session
        self._locks[rid] = threading.Lock()
        return CatalogEntry(rid, path.name, path, info, None)

    def get(self, rid: str) -> CatalogEntry:
        """The recording with id ``rid`` (the folder is rescanned once when it is unknown); NotFound if none."""
        with self._lock:
            entry = self._entries.get(rid)
        if entry is None:
            entry = next((e for e in self.entries() if e.id == rid), None)
        if entry is None:
            raise NotFound(f"no recording with id {rid!r}")
        return entry

    def thumbnail(self, entry: CatalogEntry, t_ns: int) -> bytes:
        """A JPEG of the colour frame nearest ``t_ns``, :data:`THUMBNAIL_WIDTH` pixels wide."""
        with self._lock:
            session, lock = self._sessions[entry.id], self._locks[entry.id]
        with lock:
            stream = session.recording.color
            index = stream.nearest(t_ns)
            key = (entry.id, index)
            with self._thumbnails_lock:
                cached = self._thumbnails.get(key)
                if cached is not None:
                    self._thumbnails.move_to_end(key)
                    return cached
            rgb = stream.color_frame(index).rgb
        height = max(1, round(rgb.shape[0] * THUMBNAIL_WIDTH / rgb.shape[1]))
        small = cv2.resize(rgb, (THUMBNAIL_WIDTH, height), interpolation=cv2.INTER_AREA)
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:
            raise GuiderVizError(f"{entry.name}: cannot encode the frame at {t_ns} ns as JPEG")
        with self._thumbnails_lock:
            self._thumbnails[key] = jpeg.tobytes()
            while len(self._thumbnails) > THUMBNAIL_CACHE:
                self._thumbnails.popitem(last=False)
        return jpeg.tobytes()

    def close(self) -> None:
        with self._lock:
            for session in self._sessions.values():
                session.close()
            self._sessions.clear()
            self._entries.clear()
