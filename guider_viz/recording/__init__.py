"""Reading and writing robot recordings: MCAP, rosbag2 (mcap, sqlite3) and ROS 1 bags."""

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
