"""``guider-viz perceive``: run F_static on one RGB-D frame; write candidates, timings and overlays.

Two forms::

    guider-viz perceive --color C.png --depth D.png|D.npy --intrinsics fx,fy,cx,cy [--depth-scale 0.001]
                        [--camera-pose T_base_camera.json|.npy [--camera-mount static|wrist]] [--joints J.json]
    guider-viz perceive RECORDING (--at SECONDS | --step N)

Workspace truncation is defined in the robot base frame: points within --workspace-radius
(default 1.0 m, the Panda's reach) of the base; the paper's camera-distance limit --camera-range
(default 1.0 m) applies on top only for a wrist camera, or for an image pair without a pose.
An image pair without --camera-pose has no robot: T_base_camera is the identity, so the "base"
coordinates written are the camera's optical frame (z forward, x right, y down). With
--camera-pose (a 4x4 T_base_camera, base <- optical frame, as JSON nested lists or .npy) the
camera is static unless --camera-mount wrist; --joints (JSON {joint name: position}) lets the
robot be masked out of the image. A recording gives the frame nearest the time asked for
(seconds from its start, or its N-th trigger, from 1), T_base_camera from its TF (a camera that
moves in the base frame during the recording is a wrist camera) and the joint state at it.
Written to ``--out``: candidates.json and timing.json, and with --overlays the PNGs asked for.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from guider_viz.errors import GuiderVizError, RecordingError
from guider_viz.perception.config import PerceptionConfig, PerceptionMode
from guider_viz.types import CameraIntrinsics

if TYPE_CHECKING:
    from guider_viz.config import RecordingConfig
    from guider_viz.perception.products import PerceptionInput, PerceptionResult
    from guider_viz.workspace import Settings

#: Overlay names --overlays accepts (guider_viz.perception.overlays.OVERLAYS, listed here to keep start-up light).
OVERLAY_NAMES = ("robot", "plane", "clusters", "saliency", "masks", "fused", "grasp", "candidates")
WRIST_MOTION_M = 0.005  # a camera whose base-frame position changes more than this during a recording is on the wrist

CANDIDATES_FORMAT = "guider-viz-candidates/1"
DEFAULT_CAMERA_FRAME = "camera_color_optical_frame"


def _intrinsics(text: str, width: int, height: int) -> CameraIntrinsics:
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise GuiderVizError(f"--intrinsics must be fx,fy,cx,cy (four numbers), not {text!r}") from None
    return CameraIntrinsics(width, height, fx, fy, cx, cy)


def read_color(path: Path) -> np.ndarray:
    """An RGB uint8 image from any file OpenCV reads (GuiderVizError when it cannot)."""
    import cv2

    if not path.is_file():
        raise GuiderVizError(f"{path}: no such colour image")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise GuiderVizError(f"{path}: cannot read the colour image (not an image file?)")
    return np.ascontiguousarray(bgr[..., ::-1])


def read_depth(path: Path, depth_scale: float) -> np.ndarray:
    """Depth in metres from a 16-bit PNG or an .npy (integers times ``depth_scale``; floats are metres)."""
    if not path.is_file():
        raise GuiderVizError(f"{path}: no such depth image")
    if not depth_scale > 0:
        raise GuiderVizError(f"--depth-scale must be > 0 metres per unit, not {depth_scale}")
    if path.suffix.lower() == ".npy":
        try:
            raw = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise GuiderVizError(f"{path}: cannot read the depth array: {exc}") from None
    else:
        import cv2

        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise GuiderVizError(f"{path}: cannot read the depth image (not an image file?)")
    if raw.ndim != 2 or not np.issubdtype(raw.dtype, np.number):
        raise GuiderVizError(f"{path}: depth must be a single-channel numeric image, got shape {raw.shape} {raw.dtype}")
    if np.issubdtype(raw.dtype, np.integer):
        return raw.astype(np.float32) * np.float32(depth_scale)
    return raw.astype(np.float32)


_MAX_SMALL_FILE_BYTES = 1 << 20  # a pose or joint-state file is a few hundred bytes


def _small_file(path: Path, what: str) -> bytes:
    if not path.is_file():
        raise GuiderVizError(f"{path}: no such {what} file")
    if path.stat().st_size > _MAX_SMALL_FILE_BYTES:
        raise GuiderVizError(f"{path}: too large for a {what} file ({path.stat().st_size} bytes)")
    return path.read_bytes()


def read_camera_pose(path: Path) -> np.ndarray:
    """A 4x4 rigid T_base_camera from JSON (nested lists, or {"T_base_camera": ...}) or .npy."""
    data = _small_file(path, "camera pose")
    try:
        if path.suffix.lower() == ".npy":
            import io

            value = np.load(io.BytesIO(data), allow_pickle=False)
        else:
            value = json.loads(data)
            if isinstance(value, dict):
                value = value.get("T_base_camera")
        T = np.asarray(value, dtype=float)
    except (ValueError, TypeError, UnicodeDecodeError) as exc:
        raise GuiderVizError(f"{path}: cannot read a 4x4 camera pose: {exc}") from None
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise GuiderVizError(f"{path}: the camera pose must be a finite 4x4 matrix, got shape {T.shape}")
    if not (
        np.allclose(T[3], [0, 0, 0, 1])
        and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4)
        and np.linalg.det(T[:3, :3]) > 0
    ):
        raise GuiderVizError(
            f"{path}: the camera pose is not a rigid transform (rotation and translation, last row 0 0 0 1)"
        )
    return T


def read_joints(path: Path) -> dict[str, float]:
    """Joint positions by name from a JSON object {name: number}."""
    try:
        value = json.loads(_small_file(path, "joint state"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise GuiderVizError(f"{path}: invalid JSON: {exc}") from None
    if not isinstance(value, dict) or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in value.values()
    ):
        raise GuiderVizError(f"{path}: the joint state must be a JSON object of joint name -> finite number")
    return {str(k): float(v) for k, v in value.items()}


def _input_from_images(args: argparse.Namespace) -> tuple[PerceptionInput, dict]:
    from guider_viz.perception.products import CameraMount, PerceptionInput

    if args.color is None or args.depth is None or args.intrinsics is None:
        raise GuiderVizError("give a recording, or all of --color, --depth and --intrinsics")
    if args.camera_pose is None and (args.camera_mount is not None or args.joints is not None):
        raise GuiderVizError("--camera-mount and --joints need --camera-pose")
    rgb, depth = read_color(args.color), read_depth(args.depth, args.depth_scale)
    intrinsics = _intrinsics(args.intrinsics, rgb.shape[1], rgb.shape[0])
    source = {"color": str(args.color), "depth": str(args.depth)}
    if args.camera_pose is None:
        return PerceptionInput(rgb, depth, intrinsics), {**source, "frame": "camera (T_base_camera = identity)"}
    mount = CameraMount(args.camera_mount or "static")
    joints = read_joints(args.joints) if args.joints is not None else None
    inp = PerceptionInput(
        rgb, depth, intrinsics, read_camera_pose(args.camera_pose), camera_mount=mount, joint_positions=joints
    )
    return inp, {**source, "camera_pose": str(args.camera_pose), "camera_mount": mount.value, "frame": "base"}


def _camera_moves(tf, base: str, camera: str, start_ns: int, end_ns: int) -> bool:
    """Whether the camera's position in the base frame changes during the recording (a wrist camera)."""
    times = np.linspace(start_ns, end_ns, 9).astype(np.int64)
    positions = np.array([tf.lookup(base, camera, int(t))[:3, 3] for t in times])
    return float(np.ptp(positions, axis=0).max()) > WRIST_MOTION_M


def _joints_at(rec, t_ns: int) -> dict[str, float] | None:
    """The recorded joint positions nearest ``t_ns`` (None when the recording has none)."""
    try:
        series = rec.joint_states
    except RecordingError:
        return None
    i = int(np.argmin(np.abs(series.times_ns - t_ns)))
    return {n: float(v) for n, v in zip(series.names, series.positions[i]) if np.isfinite(v)}


def _input_from_recording(args: argparse.Namespace, recording: RecordingConfig) -> tuple[PerceptionInput, dict]:
    from guider_viz.perception.products import CameraMount, PerceptionInput
    from guider_viz.recording import TfLookupError, open_recording

    if (args.at is None) == (args.step is None):
        raise GuiderVizError("with a recording, give exactly one of --at SECONDS or --step N")
    if not args.recording.exists():
        raise RecordingError(args.recording, "no such file or folder")
    with open_recording(args.recording, recording) as rec:
        if args.step is not None:
            triggers = rec.trigger_times_ns()
            if not 1 <= args.step <= len(triggers):
                raise RecordingError(
                    args.recording,
                    f"--step {args.step}: the recording has {len(triggers)} trigger{'' if len(triggers) == 1 else 's'}",
                )
            t_ns = int(triggers[args.step - 1])
        else:
            t_ns = rec.start_ns + int(round(args.at * 1e9))
            if not rec.start_ns <= t_ns <= rec.end_ns:
                raise RecordingError(
                    args.recording, f"--at {args.at:g} s is outside the recording (0 to {rec.duration_s:.2f} s)"
                )
        frame = rec.rgbd_at(t_ns)
        intrinsics = frame.intrinsics
        if args.intrinsics is not None:
            intrinsics = _intrinsics(args.intrinsics, frame.color.rgb.shape[1], frame.color.rgb.shape[0])
        if intrinsics is None:
            raise RecordingError(args.recording, "no camera_info topic; give --intrinsics fx,fy,cx,cy")
        camera = frame.color.frame_id or DEFAULT_CAMERA_FRAME
        joints = None
        try:
            T, where = rec.tf.lookup(args.base_frame, camera, frame.stamp_ns), args.base_frame
            moves = _camera_moves(rec.tf, args.base_frame, camera, rec.start_ns, rec.end_ns)
            mount = CameraMount.WRIST if moves else CameraMount.STATIC
            joints = _joints_at(rec, frame.stamp_ns)
        except TfLookupError as exc:
            print(f"guider-viz: warning: {exc}; candidates are in the camera frame {camera}", file=sys.stderr)
            T, where, mount = np.eye(4), camera, CameraMount.UNPOSED
        source = {
            "recording": str(args.recording),
            "stamp_ns": frame.stamp_ns,
            "time_s": (frame.stamp_ns - rec.start_ns) / 1e9,
            "frame": where,
            "camera_mount": mount.value,
        }
        inp = PerceptionInput(frame.color.rgb, frame.depth.depth_m, intrinsics, T, frame.stamp_ns, mount, joints)
        return inp, source


def _recording_defaults(args: argparse.Namespace, settings: Settings) -> argparse.Namespace:
    """For a recording: its simulated scenario's overrides when no --scenario is given and the settings have some."""
    from guider_viz.annotations.ground_truth import load_ground_truth

    scenario = args.scenario
    if scenario is None:
        truth = load_ground_truth(args.recording) if args.recording.exists() else None
        if truth is not None and truth.scenario in settings.perception.scenarios:
            scenario = truth.scenario
    return _with(args, scenario=scenario)


def _with(args: argparse.Namespace, **changes) -> argparse.Namespace:
    return argparse.Namespace(**{**vars(args), **changes})


def _config(args: argparse.Namespace, settings: Settings) -> PerceptionConfig:
    config = settings.perception.for_scenario(args.scenario)
    for option, name in (("camera_range", "camera_range_m"), ("workspace_radius", "workspace_radius_m")):
        value = getattr(args, option)
        if value is not None:
            try:
                config = replace(config, geometry=replace(config.geometry, **{name: value}))
            except GuiderVizError as exc:
                raise GuiderVizError(f"--{option.replace('_', '-')}: {exc}") from None
    return config


def candidates_document(result: PerceptionResult, source: dict) -> dict:
    """What candidates.json holds: the source frame, the plane, and every candidate."""
    plane = result.plane.plane
    return {
        "format": CANDIDATES_FORMAT,
        "source": source,
        "mode": result.mode.value,
        "reason": result.reason,
        "plane": None
        if plane is None
        else {
            "normal_camera": [round(float(v), 6) for v in plane.normal],
            "offset_m": round(plane.offset_m, 6),
            "inlier_count": plane.inlier_count,
            "inlier_share": round(plane.inlier_share, 6),
            "clearance_m": result.plane.clearance_m,
            "supports": len(result.plane.supports),
        },
        "robot_pixels_removed": int(np.count_nonzero(result.cloud.robot)),
        "candidates": [
            {
                "id": c.candidate_id,
                "kind": c.kind.value,
                "object_id": c.object_id,
                "anchor_base": [round(float(v), 6) for v in c.anchor_base],
                "approach_base": [round(float(v), 6) for v in c.approach_base],
                "grasp_width_m": round(c.grasp_width_m, 6),
                "probability": round(c.probability, 6),
                "pixels": int(np.count_nonzero(c.mask)),
            }
            for c in result.candidates
        ],
    }


def timing_document(result: PerceptionResult) -> dict:
    return {
        "stages": [{"name": t.name, "seconds": t.seconds} for t in result.timings],
        "total_seconds": result.total_seconds,
    }


def write_outputs(
    result: PerceptionResult, source: dict, out: Path, overlays: tuple[str, ...] = OVERLAY_NAMES
) -> list[Path]:
    """candidates.json, timing.json and the ``overlays`` PNGs in ``out`` (created); the paths written."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        written = [out / "candidates.json", out / "timing.json"]
        written[0].write_text(json.dumps(candidates_document(result, source), indent=1) + "\n")
        written[1].write_text(json.dumps(timing_document(result), indent=1) + "\n")
        if not overlays:
            return written
        import cv2

        from guider_viz.perception.overlays import all_overlays

        for name, image in all_overlays(result, overlays).items():
            path = out / f"{name}.png"
            if not cv2.imwrite(str(path), image[..., ::-1]):
                raise OSError(f"cannot write {path}")
            written.append(path)
    except OSError as exc:
        raise GuiderVizError(f"{out}: cannot write the outputs: {exc}") from None
    return written


def _overlay_names(text: str | None) -> tuple[str, ...]:
    if text is None or text == "none":
        return ()
    if text == "all":
        return OVERLAY_NAMES
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in OVERLAY_NAMES]
    if unknown:
        raise GuiderVizError(
            f"--overlays: unknown {', '.join(unknown)}; choose from all, none, {', '.join(OVERLAY_NAMES)}"
        )
    return names


@contextmanager
def _loading() -> Iterator[None]:
    """No cyclic garbage collection while the pipeline loads, and what it loaded frozen after (:func:`gc.freeze`).

    Importing open3d, scikit-learn and SciPy makes some 200 000 objects that live as long as the process. The
    collections they trigger scan them again and again (0.15 s of CPU), and so would the interpreter's last
    collections at exit (about 0.1 s each), only to free memory the process gives back anyway. Frozen objects
    are never collected: the cycles the imports left (in a longer process, also those not yet collected) stay.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        if enabled:
            gc.enable()


def run_perceive(args: argparse.Namespace) -> int:
    """The ``perceive`` subcommand: 0 when it ran (zero candidates included, with the reason printed)."""
    clock = [("start", time.perf_counter(), time.process_time())]
    overlays = _overlay_names(args.overlays)
    if args.recording is not None and (args.color is not None or args.depth is not None):
        raise GuiderVizError("give either a recording or --color/--depth, not both")
    if args.recording is not None:
        from guider_viz.recording import is_recording

        if not Path(args.recording).exists() and not is_recording(Path(args.recording)):  # before asking for --at
            raise RecordingError(args.recording, "no such file or folder")
    from guider_viz.config import find_config
    from guider_viz.workspace import Settings

    with _loading():
        # one read of the config file: --config, else (for a recording) the guider-viz.toml beside it
        settings = Settings.load(args.config or (find_config([args.recording]) if args.recording is not None else None))
        if args.recording is not None:
            args = _recording_defaults(args, settings)
        config = _config(args, settings)
        inp, source = (
            _input_from_recording(args, settings.recording) if args.recording is not None else _input_from_images(args)
        )
        clock.append(("read the input", time.perf_counter(), time.process_time()))
        from guider_viz.perception.pipeline import Pipeline  # open3d and scikit-learn: only when perceiving

        pipeline = Pipeline(config)
        if inp.joint_positions is not None and config.robot_filter.enabled:
            pipeline.robot()
    clock.append(("load the pipeline (open3d, scikit-learn, robot model)", time.perf_counter(), time.process_time()))
    result = pipeline.run(inp, PerceptionMode(args.mode))
    clock.append(
        (
            f"F_static ({inp.shape[1]}x{inp.shape[0]} -> {result.input.shape[1]}x{result.input.shape[0]})",
            time.perf_counter(),
            time.process_time(),
        )
    )
    write_outputs(result, source, args.out, overlays)
    clock.append((f"write the outputs ({len(overlays)} overlays)", time.perf_counter(), time.process_time()))
    print(
        f"{len(result.candidates)} candidates ({result.mode.value} mode) in {result.total_seconds:.3f} s -> {args.out}"
    )
    if result.reason:
        print(f"  no candidates: {result.reason}")
    for c in result.candidates:
        x, y, z = c.anchor_base
        print(
            f"  {c.candidate_id:>3}  object {c.object_id:>2}  p={c.probability:.3f}  "
            f"anchor ({x:+.3f}, {y:+.3f}, {z:+.3f}) m"
            f"  width {c.grasp_width_m * 1000:.0f} mm"
        )
    if args.profile:  # wall and CPU seconds: on a busy machine the wall time is mostly waiting for a core
        age = _process_age_s()
        if age is not None:
            print(
                f"time: {age - (time.perf_counter() - clock[0][1]):7.3f} s wall {clock[0][2]:7.3f} s CPU  "
                "start-up (interpreter, imports, arguments)"
            )
        for (_, wall0, cpu0), (what, wall1, cpu1) in zip(clock[:-1], clock[1:]):
            print(f"time: {wall1 - wall0:7.3f} s wall {cpu1 - cpu0:7.3f} s CPU  {what}")
        for t in result.timings:
            print(f"time: {t.seconds:7.3f} s wall                stage {t.name}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``perceive`` subcommand to a ``guider-viz`` parser's subparsers."""
    p = subparsers.add_parser(
        "perceive",
        help="run the static perception pipeline on one RGB-D frame",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("recording", nargs="?", type=Path, help="a rosbag2 folder or .mcap file (or use --color/--depth)")
    p.add_argument(
        "--at", type=float, metavar="SECONDS", help="recording: the frame nearest this many seconds after its start"
    )
    p.add_argument("--step", type=int, metavar="N", help="recording: the frame at its N-th trigger (from 1)")
    p.add_argument("--color", type=Path, metavar="IMAGE", help="colour image (PNG, JPEG, ...)")
    p.add_argument(
        "--depth", type=Path, metavar="PNG|NPY", help="depth aligned to the colour image: 16-bit PNG or .npy"
    )
    p.add_argument(
        "--intrinsics",
        metavar="FX,FY,CX,CY",
        help="fx,fy,cx,cy in pixels (required with --color; overrides camera_info)",
    )
    p.add_argument(
        "--depth-scale",
        type=float,
        default=0.001,
        metavar="M",
        help=(
            "metres per unit of integer depth (default 0.001: millimetres; TUM RGB-D: 0.0002); "
            "float .npy depth is metres"
        ),
    )
    p.add_argument(
        "--mode",
        choices=[m.value for m in PerceptionMode],
        default=PerceptionMode.GRASP.value,
        help="grasp: feasible grasp regions (default); object: whole objects",
    )
    p.add_argument(
        "--camera-pose",
        type=Path,
        metavar="JSON|NPY",
        help="image pair: 4x4 T_base_camera (robot base <- optical camera frame); the camera is then static",
    )
    p.add_argument(
        "--camera-mount",
        choices=["static", "wrist"],
        help="image pair with --camera-pose: where the camera is (default static)",
    )
    p.add_argument(
        "--joints",
        type=Path,
        metavar="JSON",
        help="image pair with --camera-pose: joint positions {name: value} at the frame, to mask the robot out",
    )
    p.add_argument(
        "--workspace-radius",
        type=float,
        metavar="M",
        help="workspace truncation in the robot base frame: keep points within M of the base "
        "(geometry.workspace_radius_m, default 1.0: the Panda's reach)",
    )
    p.add_argument(
        "--camera-range",
        "--max-range",
        dest="camera_range",
        type=float,
        metavar="M",
        help="the paper's camera-distance limit, for a wrist camera or an image pair without a pose "
        "(geometry.camera_range_m, default 1.0; never applied to a static camera)",
    )
    p.add_argument(
        "--overlays",
        metavar="NAMES",
        help=f"overlay PNGs to write: all, none (default) or some of {','.join(OVERLAY_NAMES)}",
    )
    p.add_argument("--profile", action="store_true", help="print where the time went")
    p.add_argument(
        "--config", type=Path, metavar="TOML", help="TOML with [perception] (and [topics]/[recording] for recordings)"
    )
    p.add_argument("--scenario", metavar="NAME", help="apply the config's [perception.scenarios.NAME] overrides")
    p.add_argument(
        "--base-frame",
        default="panda_link0",
        metavar="FRAME",
        help="recording: TF frame of the robot base (default panda_link0)",
    )
    p.add_argument(
        "--out", type=Path, default=Path("perception"), metavar="DIR", help="output folder (default ./perception)"
    )
    p.set_defaults(func=run_perceive)
    return p


def _process_age_s() -> float | None:
    """Seconds since this process started (Linux /proc; None elsewhere)."""
    try:
        start_ticks = int(Path("/proc/self/stat").read_text().rpartition(")")[2].split()[19])
        uptime_s = float(Path("/proc/uptime").read_text().split()[0])
        import os

        return uptime_s - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def main(argv: list[str] | None = None) -> int:
    """``python -m guider_viz.perception.cli ...``: the subcommand alone, errors as one line (exit 2)."""
    parser = argparse.ArgumentParser(prog="guider-viz")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["perceive", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except GuiderVizError as exc:
        print(f"guider-viz: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
