"""Random access to the messages of one rosbag2 sqlite3 database (``.db3``).

The database is opened read-only and immutable (nothing is written beside it,
so read-only folders work). Topics come from the ``topics`` table and their
schemas, where the bag has them (Iron and later), from ``message_definitions``.
A channel's index is one query; a message is one row read by its id.
"""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

from guider_viz.recording.source import ChannelIndex, ChannelInfo, MessageSource

SQLITE_MAGIC = b"SQLite format 3\x00"


class Sqlite3Index(MessageSource):
    """The index of one rosbag2 sqlite3 file: channels, message positions (row ids), raw reads."""

    format_name = "rosbag2 sqlite3"

    def __init__(self, path: str | Path) -> None:
        super().__init__(path)
        self._lock = threading.Lock()
        self._indexes: dict[int, ChannelIndex] = {}
        try:
            self._db = sqlite3.connect(
                f"{self.path.resolve().as_uri()}?mode=ro&immutable=1", uri=True, check_same_thread=False
            )
        except sqlite3.Error as exc:
            raise self.error(f"cannot open sqlite3 database: {exc}") from None
        self._db.text_factory = lambda raw: raw.decode("utf-8", errors="replace")
        try:
            self._load()
        except (sqlite3.Error, ValueError, TypeError) as exc:
            self._db.close()
            raise self.error(f"not a readable rosbag2 sqlite3 database: {exc}") from None
        except BaseException:
            self._db.close()
            raise

    def _load(self) -> None:
        tables = {row[0] for row in self._db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if not {"topics", "messages"} <= tables:
            raise self.error("sqlite3 database has no rosbag2 topics/messages tables")
        definitions: dict[str, tuple[str, str]] = {}
        if "message_definitions" in tables:
            for type_name, encoding, text in self._db.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            ):
                definitions[type_name] = (encoding, text)
        for topic_id, name, type_name, fmt in self._db.execute(
            "SELECT id, name, type, serialization_format FROM topics"
        ):
            encoding, text = definitions.get(type_name, ("", ""))
            self.channels[int(topic_id)] = ChannelInfo(
                int(topic_id), str(name), str(type_name), encoding, str(text).encode(), str(fmt), {}
            )
        if not self.channels:
            raise self.error("rosbag2 database lists no topics")
        first, last = self._db.execute("SELECT min(timestamp), max(timestamp) FROM messages").fetchone()
        self.start_time_ns, self.end_time_ns = int(first or 0), int(last or 0)

    def channel_index(self, channel_id: int) -> ChannelIndex:
        with self._lock:
            cached = self._indexes.get(channel_id)
            if cached is not None:
                return cached
            try:
                rows = self._db.execute(
                    "SELECT timestamp, id FROM messages WHERE topic_id = ? ORDER BY id", (channel_id,)
                ).fetchall()
                rows = [(int(t), 0, int(i)) for t, i in rows]
            except (sqlite3.Error, ValueError, TypeError) as exc:
                raise self.error(f"cannot index {self.channels[channel_id].topic}: {exc}") from None
            index = self._indexes[channel_id] = self._make_index(channel_id, rows)
            return index

    def read_message(self, channel_id: int, position: int, limit: int | None = None) -> bytes:
        row_id = int(self.channel_index(channel_id).offset[position])
        query = (
            "SELECT data FROM messages WHERE id = ?"
            if limit is None
            else "SELECT substr(data, 1, ?) FROM messages WHERE id = ?"
        )
        args = (row_id,) if limit is None else (int(limit), row_id)
        with self._lock:
            try:
                row = self._db.execute(query, args).fetchone()
            except sqlite3.Error as exc:
                raise self.error(
                    f"cannot read message {position} of {self.channels[channel_id].topic}: {exc}"
                ) from None
        if row is None or not isinstance(row[0], bytes):
            raise self.error(f"message {position} of {self.channels[channel_id].topic} is missing or not binary")
        return row[0]

    def close(self) -> None:
        self._db.close()
