"""Reading and writing ROS 2 recordings (MCAP, rosbag2 folders)."""

from guider_viz.recording.profile import RoleAssignment, TopicProfile, detect_profile
from guider_viz.recording.recording import Recording, TopicInfo, find_recordings, is_recording, open_recording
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
    "detect_profile",
    "find_recordings",
    "is_recording",
    "open_recording",
]
