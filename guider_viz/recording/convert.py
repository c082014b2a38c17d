"""Import any readable recording into a canonical guider-viz MCAP, with its topic profile.

Every message of every decodable topic is decoded from its own format (CDR or
ROS 1) and re-encoded as little-endian CDR with the standard ``ros2msg``
schema of its type (types that are not built in keep the definition the
recording brought), at its original log time; header stamps travel inside
the messages. 16-bit depth becomes 16UC1 millimetres, or 32FC1 metres when the
recording's depth unit is not a millimetre, so the RealSense SDK's 4 stray
bytes and its depth unit need no special reader afterwards.
Beside the recording goes a topic profile (TOML) with the chosen roles, usable
as ``--config``. The output appears only when complete.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from guider_viz.config import ROLES, RecordingConfig
from guider_viz.errors import GuiderVizError, RecordingError
from guider_viz.recording import images, messages
from guider_viz.recording.profile import TopicProfile
from guider_viz.recording.recording import DEFAULT_DEPTH_UNIT_M, Recording, open_recording
from guider_viz.recording.source import ChannelInfo
from guider_viz.recording.streams import decode_message
from guider_viz.recording.writer import RecordingWriter

PROFILE_NAME = "topic_profile.toml"
_MILLIMETRE_ENCODINGS = ("16UC1", "MONO16")


@dataclass(frozen=True)
class ImportResult:
    """What an import wrote and what it had to leave out."""

    source: Path
    output: Path
    profile_path: Path
    format_name: str
    messages_written: int
    skipped: dict[str, int]  # topic -> messages left out
    profile: TopicProfile
    warnings: tuple[str, ...]


@dataclass(frozen=True)
class _Topic:
    channel: ChannelInfo
    type_name: str
    schema: str


def profile_path_for(output: Path) -> Path:
    """Where the topic profile of an imported recording lives (inside a folder, beside a bare .mcap)."""
    return output.with_name(output.stem + "." + PROFILE_NAME) if output.suffix == ".mcap" else output / PROFILE_NAME


def import_recording(
    source: str | Path,
    output: str | Path,
    config: RecordingConfig | None = None,
    *,
    compression: str = "zstd",
    overwrite: bool = False,
    progress: bool = True,
) -> ImportResult:
    """Convert the recording at ``source`` into ``output`` (a folder, or a path ending in .mcap)."""
    source, output = Path(source), Path(output)
    if output.exists() and not overwrite:
        raise GuiderVizError(f"{output}: already exists (choose another name, or replace it with --force)")
    replaceable = output.is_file() if output.suffix == ".mcap" else (output / "metadata.yaml").is_file()
    if output.exists() and not replaceable:
        raise GuiderVizError(f"{output}: exists and is not a recording of that kind; not replacing it")
    with open_recording(source, config) as rec:
        if output.resolve() in (rec.path.resolve(), rec.source_path.resolve()):
            raise GuiderVizError(f"{output}: the import would overwrite its own source")
        staging: Path | None = None
        try:
            output.parent.mkdir(parents=True, exist_ok=True)
            staging = Path(tempfile.mkdtemp(prefix=f".{output.name}.", dir=output.parent))
            written, skipped = _convert(rec, staging / output.name, compression, progress)
            _write_profile(profile_path_for(staging / output.name), rec, output, written, skipped)
            _replace(staging, output)
        except OSError as exc:
            raise RecordingError(output, f"cannot write: {exc.strerror or exc}") from None
        finally:
            if staging is not None:
                shutil.rmtree(staging, ignore_errors=True)
        return ImportResult(
            source,
            output,
            profile_path_for(output),
            rec.format_name,
            written,
            skipped,
            rec.profile,
            tuple(rec.warnings),
        )


def _replace(staging: Path, output: Path) -> None:
    """Move the finished recording (and a bare file's profile) from the staging folder into place."""
    for item in sorted(staging.iterdir()):
        target = output.parent / item.name
        if target.is_dir():
            shutil.rmtree(target)
        item.replace(target)


def _topics(rec: Recording) -> tuple[list[_Topic], dict[str, int]]:
    """The channels that can be imported, and (topic -> message count) of those that cannot."""
    usable: list[_Topic] = []
    type_of: dict[str, str] = {}
    left_out: Counter[str] = Counter()
    for ch in rec.index.channels.values():
        type_name = messages.normalize_type_name(ch.schema_name)
        count = len(rec.index.channel_index(ch.channel_id))
        if type_of.setdefault(ch.topic, type_name) != type_name:
            rec.index.warn(f"{ch.topic} carries both {type_of[ch.topic]} and {type_name}: only the first is imported")
            left_out[ch.topic] += count
            continue
        try:
            rec.index.types.ensure(type_name, ch.message_encoding, ch.schema_encoding, ch.schema_data)
        except RecordingError as exc:
            rec.index.warn(f"{ch.topic} is not imported: {exc.problem}")
            left_out[ch.topic] += count
            continue
        usable.append(_Topic(ch, type_name, rec.index.types.schema_text(type_name)))
    return usable, dict(left_out)


def _convert(rec: Recording, target: Path, compression: str, progress: bool) -> tuple[int, dict[str, int]]:
    """Write every decodable message of ``rec`` to ``target`` in log-time order."""
    with RecordingWriter(target, compression=compression) as writer:
        return copy_messages(rec, writer, progress)


def copy_messages(rec: Recording, writer: RecordingWriter, progress: bool = False) -> tuple[int, dict[str, int]]:
    """Write every decodable message of ``rec`` through ``writer`` in log-time order, as CDR with its schema;
    returns the messages written and (topic -> count) of those left out."""
    topics, left_out = _topics(rec)
    skipped: Counter[str] = Counter(left_out)
    rows = []
    for k, topic in enumerate(topics):
        ix = rec.index.channel_index(topic.channel.channel_id)
        rows.append(np.column_stack([ix.log_time_ns, np.full(len(ix), k), np.arange(len(ix))]))
    order = np.concatenate(rows) if rows else np.zeros((0, 3), dtype=np.int64)
    order = order[np.lexsort((order[:, 2], order[:, 1], order[:, 0]))]
    depth_topic = rec.profile.topic("depth")
    depth_unit = rec.depth_unit_m if depth_topic else DEFAULT_DEPTH_UNIT_M
    written = 0
    with tqdm(
        total=len(order), unit="msg", desc=f"copy {rec.source_path.name}", disable=not progress, leave=False
    ) as bar:
        for topic in topics:
            writer.declare_topic(topic.channel.topic, topic.type_name, topic.schema)
        for log_time, k, position in order:
            topic = topics[int(k)]
            ch = topic.channel
            try:
                msg = decode_message(
                    rec.index, ch, topic.type_name, rec.index.read_message(ch.channel_id, int(position))
                )
                if ch.topic == depth_topic and topic.type_name == messages.IMAGE:
                    msg = _canonical_depth(msg, depth_unit)
                data = rec.index.types.serialize(msg, topic.type_name)
            except (RecordingError, images.ImageDecodeError):
                skipped[ch.topic] += 1
            else:
                writer.write_serialized(ch.topic, topic.type_name, data, int(log_time), schema=topic.schema)
                written += 1
            bar.update()
    for name, count in sorted(skipped.items()):
        rec.index.warn(f"{count} messages of {name} were left out of the import")
    return written, dict(skipped)


def _canonical_depth(msg: Any, depth_unit_m: float) -> Any:
    """16-bit depth as 16UC1 millimetres when it is in millimetres, else as 32FC1 metres."""
    if msg.encoding.upper() not in _MILLIMETRE_ENCODINGS:
        return msg
    if depth_unit_m == DEFAULT_DEPTH_UNIT_M:
        return dataclasses.replace(msg, encoding="16UC1")
    depth = images.decode_depth(msg, depth_unit_m)
    return images.encode_depth(messages.stamp_to_ns(msg.header.stamp), msg.header.frame_id, depth, "32FC1")


def _toml_string(text: str) -> str:
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _write_profile(path: Path, rec: Recording, output: Path, written: int, skipped: dict[str, int]) -> None:
    """The topic profile TOML: [topics] for --config, [import] with the reasons and what is missing."""
    profile = rec.profile
    lines = [
        f"# Topic profile of {output.name}, written by `guider-viz import` from {rec.source_path.name}.",
        "# Pass it as --config: [topics] fixes each role; [import] records how the roles were chosen.",
        "",
        "[topics]",
    ]
    lines += [f"{a.role} = {_toml_string(a.topic)}" for a in profile.assignments if a.topic and a.role in ROLES]
    lines += [
        "",
        "[import]",
        f"source = {_toml_string(str(rec.source_path))}",
        f"format = {_toml_string(rec.format_name)}",
        f"layout = {_toml_string(profile.layout)}",
        f"depth_unit_m = {rec.depth_unit_m if profile.topic('depth') else DEFAULT_DEPTH_UNIT_M!r}",
        f"messages = {written}",
        f"skipped = {sum(skipped.values())}",
        "missing_for_replay = [" + ", ".join(_toml_string(m) for m in profile.missing_for_replay()) + "]",
        "warnings = [" + ", ".join(_toml_string(w) for w in rec.warnings) + "]",
    ]
    for a in profile.assignments:
        lines += ["", f"[import.roles.{a.role}]"]
        if a.topic:
            lines.append(f"topic = {_toml_string(a.topic)}")
        lines.append(f"reason = {_toml_string(a.reason)}")
    path.write_text("\n".join(lines) + "\n")
