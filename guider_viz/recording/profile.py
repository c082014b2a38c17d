"""Topic profiles: which topic plays which role, and why.

Order of precedence for each role: the config's explicit topic; a default
name (realsense-ros and franka conventions) carrying a fitting type; the only
topic of a fitting type. When several topics fit and none is named, the role
stays unassigned and the reason lists the candidates.
"""

from __future__ import annotations

from dataclasses import dataclass

from guider_viz.config import ROLES, RecordingConfig
from guider_viz.recording import messages

_IMAGE_TYPES = (messages.IMAGE, messages.COMPRESSED_IMAGE)
ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "color": _IMAGE_TYPES,
    "depth": _IMAGE_TYPES,
    "camera_info": (messages.CAMERA_INFO,),
    "joint_states": (messages.JOINT_STATE,),
    "tf": (messages.TF_MESSAGE,),
    "tf_static": (messages.TF_MESSAGE,),
    "joy": (messages.JOY,),
    "robot_description": (messages.STRING,),
}
DEFAULT_TOPICS: dict[str, tuple[str, ...]] = {
    "color": (
        "/camera/camera/color/image_raw",
        "/camera/color/image_raw",
        "/camera/camera/color/image_raw/compressed",
        "/camera/color/image_raw/compressed",
    ),
    "depth": (
        "/camera/camera/aligned_depth_to_color/image_raw",
        "/camera/aligned_depth_to_color/image_raw",
        "/camera/camera/aligned_depth_to_color/image_raw/compressedDepth",
        "/camera/aligned_depth_to_color/image_raw/compressedDepth",
    ),
    "camera_info": ("/camera/camera/color/camera_info", "/camera/color/camera_info"),
    "joint_states": ("/joint_states", "/franka/joint_states", "/franka_state_controller/joint_states"),
    "tf": ("/tf",),
    "tf_static": ("/tf_static",),
    "joy": ("/joy",),
    "robot_description": ("/robot_description",),
}
#: Roles a GUIDER replay cannot do without, with the sentence that says so.
REQUIRED_ROLES = {
    "color": "no colour image topic",
    "depth": "no aligned depth topic",
    "camera_info": "no camera info topic (intrinsics)",
    "joint_states": "no joint state topic (end-effector motion)",
}


@dataclass(frozen=True)
class RoleAssignment:
    """The topic chosen for one role (or None) and the reason for the choice."""

    role: str
    topic: str | None
    reason: str


@dataclass(frozen=True)
class TopicProfile:
    """Role assignments of one recording."""

    assignments: tuple[RoleAssignment, ...]

    def topic(self, role: str) -> str | None:
        return next((a.topic for a in self.assignments if a.role == role), None)

    def missing_for_replay(self) -> list[str]:
        """What the GUIDER replay needs and this recording lacks, as sentences."""
        return [text for role, text in REQUIRED_ROLES.items() if self.topic(role) is None]


def _fits(role: str, topic: str, type_name: str) -> bool:
    if type_name not in ROLE_TYPES[role]:
        return False
    lowered = topic.lower()
    if role == "color":
        return "depth" not in lowered and "infra" not in lowered
    if role == "depth":
        return "depth" in lowered
    if role == "robot_description":
        return "description" in lowered
    if role in ("tf", "tf_static"):
        return lowered.endswith("static") == (role == "tf_static")
    return True


def detect_profile(topic_types: dict[str, str], config: RecordingConfig) -> TopicProfile:
    """Assign roles to the topics of a recording (``topic -> full type name``)."""
    assignments = []
    for role in ROLES:
        explicit = config.topics.get(role)
        if explicit is not None:
            if explicit in topic_types:
                assignments.append(RoleAssignment(role, explicit, "set in config"))
            else:
                assignments.append(RoleAssignment(role, None, f"config names {explicit}, which is not in the recording"))
            continue
        named = next((t for t in DEFAULT_TOPICS[role] if t in topic_types and topic_types[t] in ROLE_TYPES[role]), None)
        if named is not None:
            assignments.append(RoleAssignment(role, named, "default topic name"))
            continue
        fitting = sorted(t for t, ty in topic_types.items() if _fits(role, t, ty))
        if role == "depth" and len(fitting) > 1:
            aligned = [t for t in fitting if "aligned" in t]
            fitting = aligned if len(aligned) == 1 else fitting
        if len(fitting) == 1:
            assignments.append(RoleAssignment(role, fitting[0], f"only {'/'.join(ROLE_TYPES[role])} topic that fits"))
        elif fitting:
            assignments.append(RoleAssignment(role, None, f"ambiguous: {', '.join(fitting)}; name one under [topics] {role} = ..."))
        else:
            assignments.append(RoleAssignment(role, None, "no topic of a fitting type"))
    return TopicProfile(tuple(assignments))
