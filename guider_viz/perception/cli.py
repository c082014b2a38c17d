"""``guider-viz perceive``: run F_static on one RGB-D frame; write candidates, timings and overlays.

Two forms::

    guider-viz perceive --color C.png --depth D.png|D.npy --intrinsics fx,fy,cx,cy [--depth-scale 0.001]
    guider-viz perceive RECORDING (--at SECONDS | --step N)

An image pair has no robot: T_base_camera is the identity, so the "base" coordinates written are
the camera's optical frame (z forward, x right, y down). A recording gives the frame nearest the
time asked for (seconds from its start, or its N-th trigger, from 1) and T_base_camera from its TF.
Written to ``--out``: candidates.json, timing.json and one overlay PNG per product.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from guider_viz.config import find_config, load_recording_config
from guider_viz.errors import GuiderVizError, RecordingError
from guider_viz.perception.config import PerceptionConfig, PerceptionMode, load_perception_config
from guider_viz.perception.products import PerceptionInput, PerceptionResult
from guider_viz.recording import TfLookupError, open_recording
from guider_viz.sim.ground_truth import load_ground_truth
from guider_viz.types import CameraIntrinsics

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
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise GuiderVizError(f"{path}: cannot read the depth image (not an image file?)")
    if raw.ndim != 2 or not np.issubdtype(raw.dtype, np.number):
        raise GuiderVizError(f"{path}: depth must be a single-channel numeric image, got shape {raw.shape} {raw.dtype}")
    if np.issubdtype(raw.dtype, np.integer):
        return raw.astype(np.float32) * np.float32(depth_scale)
    return raw.astype(np.float32)


def _input_from_images(args: argparse.Namespace) -> tuple[PerceptionInput, dict]:
    if args.color is None or args.depth is None or args.intrinsics is None:
        raise GuiderVizError("give a recording, or all of --color, --depth and --intrinsics")
    rgb, depth = read_color(args.color), read_depth(args.depth, args.depth_scale)
    inp = PerceptionInput(rgb, depth, _intrinsics(args.intrinsics, rgb.shape[1], rgb.shape[0]))
    return inp, {"color": str(args.color), "depth": str(args.depth), "frame": "camera (T_base_camera = identity)"}


def _input_from_recording(args: argparse.Namespace) -> tuple[PerceptionInput, dict]:
    if (args.at is None) == (args.step is None):
        raise GuiderVizError("with a recording, give exactly one of --at SECONDS or --step N")
    if not args.recording.exists():
        raise RecordingError(args.recording, "no such file or folder")
    with open_recording(args.recording, load_recording_config(args.config)) as rec:
        if args.step is not None:
            triggers = rec.trigger_times_ns()
            if not 1 <= args.step <= len(triggers):
                raise RecordingError(args.recording, f"--step {args.step}: the recording has {len(triggers)} trigger{'' if len(triggers) == 1 else 's'}")
            t_ns = int(triggers[args.step - 1])
        else:
            t_ns = rec.start_ns + int(round(args.at * 1e9))
            if not rec.start_ns <= t_ns <= rec.end_ns:
                raise RecordingError(args.recording, f"--at {args.at:g} s is outside the recording (0 to {rec.duration_s:.2f} s)")
        frame = rec.rgbd_at(t_ns)
        intrinsics = frame.intrinsics
        if args.intrinsics is not None:
            intrinsics = _intrinsics(args.intrinsics, frame.color.rgb.shape[1], frame.color.rgb.shape[0])
        if intrinsics is None:
            raise RecordingError(args.recording, "no camera_info topic; give --intrinsics fx,fy,cx,cy")
        camera = frame.color.frame_id or DEFAULT_CAMERA_FRAME
        try:
            T, where = rec.tf.lookup(args.base_frame, camera, frame.stamp_ns), args.base_frame
        except TfLookupError as exc:
            print(f"guider-viz: warning: {exc}; candidates are in the camera frame {camera}", file=sys.stderr)
            T, where = np.eye(4), camera
        source = {"recording": str(args.recording), "stamp_ns": frame.stamp_ns,
                  "time_s": (frame.stamp_ns - rec.start_ns) / 1e9, "frame": where}
        return PerceptionInput(frame.color.rgb, frame.depth.depth_m, intrinsics, T, frame.stamp_ns), source


def _recording_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """For a recording: the guider-viz.toml beside it when no --config is given, and its simulated
    scenario's overrides when no --scenario is given and the config has some."""
    config_path = args.config or find_config([args.recording])
    scenario = args.scenario
    if scenario is None:
        truth = load_ground_truth(args.recording) if args.recording.exists() else None
        if truth is not None and truth.scenario in load_perception_config(config_path).scenarios:
            scenario = truth.scenario
    return _with(args, config=config_path, scenario=scenario)


def _with(args: argparse.Namespace, **changes) -> argparse.Namespace:
    return argparse.Namespace(**{**vars(args), **changes})


def _config(args: argparse.Namespace) -> PerceptionConfig:
    config = load_perception_config(args.config).for_scenario(args.scenario)
    if args.max_range is not None:
        try:
            config = replace(config, geometry=replace(config.geometry, max_range_m=args.max_range))
        except GuiderVizError as exc:
            raise GuiderVizError(f"--max-range: {exc}") from None
    return config


def candidates_document(result: PerceptionResult, source: dict) -> dict:
    """What candidates.json holds: the source frame, the plane, and every candidate."""
    plane = result.plane.plane
    return {
        "format": CANDIDATES_FORMAT,
        "source": source,
        "mode": result.mode.value,
        "reason": result.reason,
        "plane": None if plane is None else {
            "normal_camera": [round(float(v), 6) for v in plane.normal],
            "offset_m": round(plane.offset_m, 6),
            "inlier_count": plane.inlier_count,
            "inlier_share": round(plane.inlier_share, 6),
            "clearance_m": result.plane.clearance_m,
        },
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
    return {"stages": [{"name": t.name, "seconds": t.seconds} for t in result.timings], "total_seconds": result.total_seconds}


def write_outputs(result: PerceptionResult, source: dict, out: Path) -> list[Path]:
    """candidates.json, timing.json and the overlay PNGs in ``out`` (created); the paths written."""
    from guider_viz.perception.overlays import all_overlays

    try:
        out.mkdir(parents=True, exist_ok=True)
        written = [out / "candidates.json", out / "timing.json"]
        written[0].write_text(json.dumps(candidates_document(result, source), indent=1) + "\n")
        written[1].write_text(json.dumps(timing_document(result), indent=1) + "\n")
        for name, image in all_overlays(result).items():
            path = out / f"{name}.png"
            if not cv2.imwrite(str(path), image[..., ::-1]):
                raise OSError(f"cannot write {path}")
            written.append(path)
    except OSError as exc:
        raise GuiderVizError(f"{out}: cannot write the outputs: {exc}") from None
    return written


def run_perceive(args: argparse.Namespace) -> int:
    """The ``perceive`` subcommand: 0 when it ran (zero candidates included, with the reason printed)."""
    from guider_viz.perception.pipeline import Pipeline  # open3d and scikit-learn: only when perceiving

    if args.recording is not None and (args.color is not None or args.depth is not None):
        raise GuiderVizError("give either a recording or --color/--depth, not both")
    if args.recording is not None:
        args = _recording_defaults(args)
    inp, source = _input_from_recording(args) if args.recording is not None else _input_from_images(args)
    result = Pipeline(_config(args)).run(inp, PerceptionMode(args.mode))
    write_outputs(result, source, args.out)
    print(f"{len(result.candidates)} candidates ({result.mode.value} mode) in {result.total_seconds:.3f} s -> {args.out}")
    if result.reason:
        print(f"  no candidates: {result.reason}")
    for c in result.candidates:
        x, y, z = c.anchor_base
        print(f"  {c.candidate_id:>3}  object {c.object_id:>2}  p={c.probability:.3f}  anchor ({x:+.3f}, {y:+.3f}, {z:+.3f}) m"
              f"  width {c.grasp_width_m * 1000:.0f} mm")
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``perceive`` subcommand to a ``guider-viz`` parser's subparsers."""
    p = subparsers.add_parser("perceive", help="run the static perception pipeline on one RGB-D frame",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recording", nargs="?", type=Path, help="a rosbag2 folder or .mcap file (or use --color/--depth)")
    p.add_argument("--at", type=float, metavar="SECONDS", help="recording: the frame nearest this many seconds after its start")
    p.add_argument("--step", type=int, metavar="N", help="recording: the frame at its N-th trigger (from 1)")
    p.add_argument("--color", type=Path, metavar="IMAGE", help="colour image (PNG, JPEG, ...)")
    p.add_argument("--depth", type=Path, metavar="PNG|NPY", help="depth aligned to the colour image: 16-bit PNG or .npy")
    p.add_argument("--intrinsics", metavar="FX,FY,CX,CY", help="fx,fy,cx,cy in pixels (required with --color; overrides camera_info)")
    p.add_argument("--depth-scale", type=float, default=0.001, metavar="M",
                   help="metres per unit of integer depth (default 0.001: millimetres; TUM RGB-D: 0.0002); float .npy depth is metres")
    p.add_argument("--mode", choices=[m.value for m in PerceptionMode], default=PerceptionMode.GRASP.value,
                   help="grasp: feasible grasp regions (default); object: whole objects")
    p.add_argument("--max-range", type=float, metavar="M", help="workspace truncation in metres (default 1.0, or the config's)")
    p.add_argument("--config", type=Path, metavar="TOML", help="TOML with [perception] (and [topics]/[recording] for recordings)")
    p.add_argument("--scenario", metavar="NAME", help="apply the config's [perception.scenarios.NAME] overrides")
    p.add_argument("--base-frame", default="panda_link0", metavar="FRAME", help="recording: TF frame of the robot base (default panda_link0)")
    p.add_argument("--out", type=Path, default=Path("perception"), metavar="DIR", help="output folder (default ./perception)")
    p.set_defaults(func=run_perceive)
    return p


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
