"""Topic profiles: which topic plays which role, and why.

Order of precedence for each role: the config's explicit topic; a default
name (realsense-ros and franka conventions) carrying a fitting type; the
stream of a recognised layout (RealSense SDK bags); the only topic of a
fitting type (for joint states and end-effector poses, of the most fitting
type). When several topics fit and none is named, the role stays unassigned
and the reason lists the candidates. ``notes`` say what the replay should
know about the chosen topics (depth not aligned to colour, units assumed).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from guider_viz.config import ROLES, RecordingConfig
from guider_viz.recording import messages, realsense

_IMAGE_TYPES = (messages.IMAGE, messages.COMPRESSED_IMAGE)
_TF_TYPES = (messages.TF_MESSAGE, messages.TF1_MESSAGE)
#: Every role a topic can play; ``end_effector`` (poses of the hand in the base frame) is optional.
ALL_ROLES = tuple(dict.fromkeys((*ROLES, "end_effector")))
ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "color": _IMAGE_TYPES,
    "depth": _IMAGE_TYPES,
    "camera_info": (messages.CAMERA_INFO,),
    "joint_states": (messages.JOINT_STATE, messages.FRANKA_STATE),
    "tf": _TF_TYPES,
    "tf_static": _TF_TYPES,
    "joy": (messages.JOY,),
    "robot_description": (messages.STRING,),
    "end_effector": (messages.FRANKA_STATE, messages.POSE_STAMPED),
}
#: Roles whose types are listed best first: a topic of a later type is chosen only when none of an earlier one fits.
_RANKED_ROLES = ("joint_states", "end_effector")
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
    "end_effector": ("/franka_state_controller/franka_states", "/franka_states"),
}
#: Roles a GUIDER replay cannot do without, with the sentence that says so.
REQUIRED_ROLES = {
    "color": "no colour image topic",
    "depth": "no aligned depth topic",
    "camera_info": "no camera info topic (intrinsics)",
    "joint_states": "no joint state topic (end-effector motion)",
}
_LAYOUT_HINTS = {
    "realsense": {"joint_states": "a RealSense SDK bag holds only the camera; the robot must be recorded too"},
    "lerobot": {
        "depth": "a LeRobot dataset holds no depth, so perception (F_static) is unavailable; its episodes "
        "can still be viewed and labelled",
        "camera_info": "a LeRobot dataset holds no camera calibration",
    },
}
_EE_WORDS = frozenset({"ee", "eef", "tcp", "effector"})
#: Topics of a LeRobot episode (guider_viz.recording.lerobot.TOPIC_PREFIX).
LEROBOT_PREFIX = "/lerobot/"


@dataclass(frozen=True)
class RoleAssignment:
    """The topic chosen for one role (or None) and the reason for the choice."""

    role: str
    topic: str | None
    reason: str


@dataclass(frozen=True)
class TopicProfile:
    """Role assignments of one recording, the layout they were read from, and notes for the replay.

    ``depth_unit_topic`` is a std_msgs/Float32 topic giving metres per 16-bit depth step, when the layout records one.
    """

    assignments: tuple[RoleAssignment, ...]
    layout: str = "ros"
    depth_unit_topic: str | None = None
    notes: tuple[str, ...] = ()

    def topic(self, role: str) -> str | None:
        return next((a.topic for a in self.assignments if a.role == role), None)

    def missing_for_replay(self) -> list[str]:
        """What the GUIDER replay needs and this recording lacks, as sentences."""
        hints = _LAYOUT_HINTS.get(self.layout, {})
        return [
            text if role not in hints else f"{text}; {hints[role]}"
            for role, text in REQUIRED_ROLES.items()
            if self.topic(role) is None
        ]


def _fits(role: str, topic: str, type_name: str) -> bool:
    if type_name not in ROLE_TYPES[role]:
        return False
    lowered = topic.lower()
    if role == "color":
        return "depth" not in lowered and "infra" not in lowered
    if role == "depth":
        return "depth" in lowered
    if role == "robot_description":
        return "robot_description" in lowered
    if role in ("tf", "tf_static"):
        return lowered.endswith("static") == (role == "tf_static")
    if role == "end_effector" and type_name == messages.POSE_STAMPED:
        return bool(_EE_WORDS & set(re.split(r"[^a-z0-9]+", lowered)))
    return True


def _layout_candidates(role: str, topic_types: dict[str, str], chosen: dict[str, str | None]) -> list[str]:
    """The topics a RealSense SDK bag offers for ``role`` (empty for other roles)."""
    if role == "color":
        return realsense.image_topics(topic_types, "Color")
    if role == "depth":
        return realsense.image_topics(topic_types, "Depth")
    if role == "camera_info" and chosen.get("color"):
        info = realsense.camera_info_topic(chosen["color"] or "")
        return [info] if topic_types.get(info) == messages.CAMERA_INFO else []
    return []


def _assign(
    role: str, topic_types: dict[str, str], config: RecordingConfig, layout: str, chosen: dict[str, str | None]
) -> RoleAssignment:
    explicit = config.topics.get(role)
    if explicit is not None:
        if explicit in topic_types:
            return RoleAssignment(role, explicit, "set in config")
        return RoleAssignment(role, None, f"config names {explicit}, which is not in the recording")
    named = next((t for t in DEFAULT_TOPICS[role] if t in topic_types and topic_types[t] in ROLE_TYPES[role]), None)
    if named is not None:
        return RoleAssignment(role, named, "default topic name")
    if layout == "realsense" and role in ("color", "depth", "camera_info"):
        streams = _layout_candidates(role, topic_types, chosen)
        if len(streams) == 1:
            return RoleAssignment(role, streams[0], "the only such stream of the RealSense SDK bag")
        if streams:
            return RoleAssignment(role, None, f"ambiguous: {', '.join(streams)}; name one under [topics] {role} = ...")
    fitting = sorted(t for t, ty in topic_types.items() if _fits(role, t, ty))
    if role in _RANKED_ROLES and fitting:
        best = next(ty for ty in ROLE_TYPES[role] if any(topic_types[t] == ty for t in fitting))
        fitting = [t for t in fitting if topic_types[t] == best]
    if role == "color" and layout == "lerobot" and len(fitting) > 1:
        wrist = [t for t in fitting if "wrist" in t.lower()]
        fitting = wrist if len(wrist) == 1 else fitting
    if role == "depth" and len(fitting) > 1:
        aligned = [t for t in fitting if "aligned" in t]
        fitting = aligned if len(aligned) == 1 else fitting
    if len(fitting) == 1:
        return RoleAssignment(role, fitting[0], f"only {topic_types[fitting[0]]} topic that fits")
    if fitting:
        return RoleAssignment(role, None, f"ambiguous: {', '.join(fitting)}; name one under [topics] {role} = ...")
    return RoleAssignment(role, None, "no topic of a fitting type")


def _notes(
    chosen: dict[str, str | None], topic_types: dict[str, str], layout: str, depth_unit_topic: str | None
) -> tuple[str, ...]:
    notes = []
    depth = chosen.get("depth")
    if layout == "realsense" and depth:
        notes.append(
            f"depth ({depth}) is the RealSense sensor's own stream, not aligned to colour: the same pixel of "
            "colour and depth is not the same point, and the intrinsics are the colour camera's"
        )
        if depth_unit_topic is None:
            notes.append("the bag records no Depth Units option: 16-bit depth is read as millimetres")
    elif depth and "aligned" not in depth.lower():
        notes.append(
            f"depth topic {depth} does not look aligned to colour (no 'aligned' in its name): the same pixel "
            "of colour and depth may not be the same point"
        )
    joints = chosen.get("joint_states")
    if joints and topic_types.get(joints) == messages.FRANKA_STATE:
        notes.append(f"joint states are the q of {joints} (franka_msgs/FrankaState), named panda_joint1..7")
    return tuple(notes)


def detect_profile(topic_types: dict[str, str], config: RecordingConfig) -> TopicProfile:
    """Assign roles to the topics of a recording (``topic -> full type name``)."""
    layout = "realsense" if realsense.is_realsense_layout(topic_types) else "ros"
    if topic_types and all(t.startswith(LEROBOT_PREFIX) for t in topic_types):
        layout = "lerobot"
    chosen: dict[str, str | None] = {}
    assignments = []
    for role in ALL_ROLES:
        assignment = _assign(role, topic_types, config, layout, chosen)
        chosen[role] = assignment.topic
        assignments.append(assignment)
    depth_unit_topic = None
    if layout == "realsense" and chosen.get("depth"):
        depth_unit_topic = next(
            (t for t in realsense.depth_units_topics(chosen["depth"] or "") if topic_types.get(t) == messages.FLOAT32),
            None,
        )
    return TopicProfile(
        tuple(assignments), layout, depth_unit_topic, _notes(chosen, topic_types, layout, depth_unit_topic)
    )
