"""Reading and writing robot recordings: MCAP, rosbag2 (mcap, sqlite3) and ROS 1 bags.

The names below are imported on first use (PEP 562), so that importing a submodule such as
``guider_viz.recording.images`` or a command-line module does not load every reader.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from guider_viz.recording.profile import RoleAssignment, TopicProfile, detect_profile
    from guider_viz.recording.recording import (
        Recording,
        TopicInfo,
        content_fingerprint,
        find_recordings,
        is_recording,
        open_recording,
        resolve_mcap_path,
        resolve_source_path,
    )
    from guider_viz.recording.tf import TfBuffer, TfLookupError
    from guider_viz.recording.writer import RecordingWriter

_MODULE_OF = {
    "RoleAssignment": "profile",
    "TopicProfile": "profile",
    "detect_profile": "profile",
    "Recording": "recording",
    "TopicInfo": "recording",
    "content_fingerprint": "recording",
    "find_recordings": "recording",
    "is_recording": "recording",
    "open_recording": "recording",
    "resolve_mcap_path": "recording",
    "resolve_source_path": "recording",
    "TfBuffer": "tf",
    "TfLookupError": "tf",
    "RecordingWriter": "writer",
}

__all__ = [
    "Recording",
    "RecordingWriter",
    "RoleAssignment",
    "TfBuffer",
    "TfLookupError",
    "TopicInfo",
    "TopicProfile",
    "content_fingerprint",
    "detect_profile",
    "find_recordings",
    "is_recording",
    "open_recording",
    "resolve_mcap_path",
    "resolve_source_path",
]


def __getattr__(name: str) -> Any:
    if name not in _MODULE_OF:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_MODULE_OF[name]}"), name)
    globals()[name] = value
    return value
