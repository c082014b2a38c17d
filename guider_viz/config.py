"""Configuration as frozen dataclasses with defaults, loaded from TOML.

A config file may hold any of the sections below; missing fields keep their
defaults. Example::

    [topics]                  # role = topic; roles not given are auto-detected
    color = "/wrist/color/image_raw"
    depth = "/wrist/depth/image_rect_raw"

    [recording]
    trigger_button = 0
    pair_tolerance_s = 0.02
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from guider_viz.errors import ConfigError

#: A config file with this name beside the recordings is used when no --config is given.
CONFIG_FILE_NAME = "guider-viz.toml"

#: The roles a topic can play in a GUIDER recording.
ROLES = ("color", "depth", "camera_info", "joint_states", "tf", "tf_static", "joy", "robot_description", "end_effector")


#: Default pixel limit of one image frame: 4K UHD (3840x2160).
MAX_IMAGE_PIXELS = 3840 * 2160


@dataclass(frozen=True)
class RecordingConfig:
    """How to read a recording: explicit topics per role and the meaning of Joy buttons."""

    topics: dict[str, str] = field(default_factory=dict)  # role -> topic; overrides detection
    trigger_button: int = 0  # Joy button index whose press is the GUIDER trigger
    gripper_button: int = 1  # Joy button index whose press closes the gripper (first grasp attempt)
    pair_tolerance_s: float = 0.02  # max |t_color - t_depth| for an RGB-D pair
    frame_cache_size: int = 32  # decoded frames kept per image stream
    max_image_pixels: int = MAX_IMAGE_PIXELS  # a frame whose header claims more is refused before decoding
    time_source: str = "header"  # "header" (header stamps, log time when absent) or "log"

    def __post_init__(self) -> None:
        unknown = set(self.topics) - set(ROLES)
        if unknown:
            raise ConfigError(f"unknown topic roles {sorted(unknown)}; roles are {', '.join(ROLES)}")
        if self.time_source not in ("header", "log"):
            raise ConfigError(f"time_source must be 'header' or 'log', not {self.time_source!r}")
        if self.pair_tolerance_s < 0 or self.frame_cache_size < 1 or self.max_image_pixels < 1:
            raise ConfigError("pair_tolerance_s must be >= 0, frame_cache_size and max_image_pixels >= 1")

    @property
    def pair_tolerance_ns(self) -> int:
        return int(round(self.pair_tolerance_s * 1e9))


def _build(cls: type, values: dict[str, Any], where: str) -> Any:
    names = {f.name for f in fields(cls)}
    unknown = set(values) - names
    if unknown:
        raise ConfigError(f"{where}: unknown settings {sorted(unknown)}")
    try:
        return cls(**values)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """The parsed TOML file; ConfigError naming the file when it cannot be read or parsed."""
    try:
        return tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read file: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None


def parse_recording_config(data: dict[str, Any], where: str = "config") -> RecordingConfig:
    """A RecordingConfig from a parsed TOML document (its ``[topics]`` and ``[recording]`` tables)."""
    recording = data.get("recording", {})
    if not isinstance(recording, dict):
        raise ConfigError(f"{where}: [recording] must be a table")
    values = dict(recording)
    topics = data.get("topics", {})
    if not isinstance(topics, dict) or not all(isinstance(v, str) for v in topics.values()):
        raise ConfigError(f"{where}: [topics] must map roles to topic names")
    values["topics"] = dict(topics)
    return _build(RecordingConfig, values, where)


def load_recording_config(path: str | Path | None) -> RecordingConfig:
    """Read the ``[topics]`` and ``[recording]`` sections of a TOML file (defaults when None)."""
    if path is None:
        return RecordingConfig()
    return parse_recording_config(read_toml(path), str(path))


def find_config(recordings: list[Path]) -> Path | None:
    """The ``guider-viz.toml`` beside the recordings (in the folder holding the first one that has one), if any."""
    for recording in recordings:
        recording = Path(recording)
        for folder in (recording, recording.parent):
            candidate = folder / CONFIG_FILE_NAME
            if candidate.is_file():
                return candidate
    return None
