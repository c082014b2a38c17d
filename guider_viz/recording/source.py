"""The message-source interface every recording format implements.

A source is one file holding timestamped, serialized messages on channels:
an MCAP file, a ROS 1 bag or a rosbag2 sqlite3 database. It offers the
channels (topic, type, schema, serialization format), each channel's messages
sorted by log time, and the raw bytes of message ``i``; decoding is the job of
its :class:`~guider_viz.recording.messages.TypeRegistry`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from guider_viz.errors import RecordingError
from guider_viz.recording.messages import TypeRegistry

#: Upper bound on a single record we agree to read; also capped by the file size.
MAX_RECORD_BYTES = 1 << 31
_MAX_TIME_NS = (1 << 63) - 1


@dataclass(frozen=True)
class ChannelInfo:
    """A channel (topic) with its type, schema and serialization format (``cdr`` or ``ros1``)."""

    channel_id: int
    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class ChannelIndex:
    """Where each message of one channel lives, sorted by log time.

    ``chunk[i]`` groups messages that are cheap to read together (a chunk
    number, -1 when unchunked); ``offset[i]`` is the format's own position of
    the message (offset in the chunk, file offset, or row id).
    """

    log_time_ns: np.ndarray
    chunk: np.ndarray
    offset: np.ndarray

    def __len__(self) -> int:
        return len(self.log_time_ns)


class MessageSource(ABC):
    """Random access to the messages of one recording file. Thread-safe for reads.

    ``warnings`` lists, with the file's name, what could not be read and was skipped.
    """

    #: The format's name in messages, e.g. "MCAP".
    format_name = ""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.warnings: list[str] = []
        self.types = TypeRegistry(self.path)
        self.channels: dict[int, ChannelInfo] = {}
        self.start_time_ns = 0
        self.end_time_ns = 0
        try:
            self.file_size = self.path.stat().st_size
        except OSError as exc:
            raise RecordingError(self.path, f"cannot open file: {exc.strerror}") from None
        self.record_limit = min(MAX_RECORD_BYTES, self.file_size)

    def warn(self, problem: str) -> None:
        """Record a problem once, naming the file."""
        text = f"{self.path}: {problem}"
        if text not in self.warnings:
            self.warnings.append(text)

    def error(self, problem: str) -> RecordingError:
        return RecordingError(self.path, problem)

    def _make_index(self, channel_id: int, rows: list[tuple[int, int, int]]) -> ChannelIndex:
        """The index of a channel's ``(log time, chunk, offset)`` rows in file order, sorted by time;
        rows with impossible times are dropped and time going backwards is reported."""
        topic = self.channels[channel_id].topic
        good = [r for r in rows if 0 <= r[0] <= _MAX_TIME_NS]
        if len(good) < len(rows):
            self.warn(f"{len(rows) - len(good)} messages of {topic} have impossible log times and were skipped")
        arr = np.array(good, dtype=np.int64).reshape(-1, 3)
        backwards = int(np.count_nonzero(np.diff(arr[:, 0]) < 0))
        if backwards:
            self.warn(
                f"log time of {topic} goes backwards {backwards} times in file order; its messages are sorted by time"
            )
        arr = arr[np.argsort(arr[:, 0], kind="stable")]
        return ChannelIndex(arr[:, 0].copy(), arr[:, 1].copy(), arr[:, 2].copy())

    def _span_from_indexes(self) -> None:
        """Start and end from the channel indexes (when the file has no trustworthy statistics)."""
        times = [ix.log_time_ns for ix in (self.channel_index(c) for c in self.channels) if len(ix)]
        self.start_time_ns = int(min(t[0] for t in times)) if times else 0
        self.end_time_ns = int(max(t[-1] for t in times)) if times else 0

    @abstractmethod
    def channel_index(self, channel_id: int) -> ChannelIndex:
        """Log time and position of every message of a channel."""

    @abstractmethod
    def read_message(self, channel_id: int, position: int, limit: int | None = None) -> bytes:
        """The serialized payload of the ``position``-th message (log-time order) of a channel,
        cut to its first ``limit`` bytes when given; RecordingError when it cannot be read."""

    @abstractmethod
    def close(self) -> None:
        """Release the file."""

    def __enter__(self) -> "MessageSource":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FileSource(MessageSource):
    """A source read through one open binary file (MCAP, ROS 1 bag); the subclass indexes it in ``_index``."""

    def _open_and_index(self) -> None:
        """Open the file and build its index; the file is closed again when that fails."""
        try:
            self._file = open(self.path, "rb")
        except OSError as exc:
            raise self.error(f"cannot open file: {exc.strerror}") from None
        try:
            self._index()
        except BaseException:
            self._file.close()
            raise

    @abstractmethod
    def _index(self) -> None:
        """Read the open file's channels and message positions (RecordingError when it cannot)."""

    def close(self) -> None:
        self._file.close()
