"""`guider-viz perceive`: both input forms, the files written, and one-line errors instead of tracebacks."""

from __future__ import annotations

import argparse
import gc
import json

import cv2
import numpy as np
import pytest

from guider_viz.perception import STAGE_NAMES
from guider_viz.perception.cli import main, register
from guider_viz.types import CameraIntrinsics

from conftest import real_data, write_small_recording
from test_perception_truth import synthetic_scene

OVERLAYS = {"robot", "plane", "clusters", "saliency", "masks", "fused", "grasp", "candidates"}


def _write_pair(folder, depth_format="png"):
    inp = synthetic_scene([(0.0, 0.0, 0.05, 0.05, 0.03), (-0.1, 0.04, 0.02, 0.1, 0.04)])
    color = folder / "color.png"
    cv2.imwrite(str(color), inp.rgb[..., ::-1])
    if depth_format == "png":
        depth = folder / "depth.png"
        cv2.imwrite(str(depth), np.round(inp.depth_m * 1000).astype(np.uint16))
    else:
        depth = folder / "depth.npy"
        np.save(depth, inp.depth_m)
    k = inp.intrinsics
    return color, depth, f"{k.fx},{k.fy},{k.cx},{k.cy}"


def test_register_adds_the_subcommand():
    parser = argparse.ArgumentParser(prog="guider-viz")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["perceive", "--color", "c.png", "--depth", "d.png", "--intrinsics", "1,1,0,0", "--mode", "object"]
    )
    assert args.command == "perceive" and args.mode == "object" and args.depth_scale == 0.001 and callable(args.func)


@pytest.mark.parametrize("depth_format", ["png", "npy"])
def test_an_image_pair_writes_candidates_timing_and_overlays(tmp_path, capsys, depth_format):
    color, depth, k = _write_pair(tmp_path, depth_format)
    out = tmp_path / "out"
    assert (
        main(["--color", str(color), "--depth", str(depth), "--intrinsics", k, "--out", str(out), "--overlays", "all"])
        == 0
    )
    doc = json.loads((out / "candidates.json").read_text())
    assert doc["format"] == "guider-viz-candidates/1" and doc["mode"] == "grasp" and doc["reason"] is None
    assert doc["source"]["frame"].startswith("camera")
    assert len(doc["candidates"]) >= 2 and sum(c["probability"] for c in doc["candidates"]) == pytest.approx(
        1.0, abs=1e-5
    )
    first = doc["candidates"][0]
    assert set(first) == {
        "id",
        "kind",
        "object_id",
        "anchor_base",
        "approach_base",
        "grasp_width_m",
        "probability",
        "pixels",
    }
    assert first["kind"] == "grasp_region" and first["pixels"] > 0
    assert (
        abs(first["anchor_base"][2] - 0.37) < 0.03 or abs(first["anchor_base"][2] - 0.36) < 0.03
    )  # camera frame: box tops
    timing = json.loads((out / "timing.json").read_text())
    assert [s["name"] for s in timing["stages"]] == list(STAGE_NAMES)
    assert timing["total_seconds"] == pytest.approx(sum(s["seconds"] for s in timing["stages"]))
    for name in OVERLAYS:
        image = cv2.imread(str(out / f"{name}.png"))
        assert image is not None and image.shape[0] == 240
    assert "candidates (grasp mode)" in capsys.readouterr().out


def test_overlays_only_when_asked(tmp_path):
    color, depth, k = _write_pair(tmp_path)
    out = tmp_path / "out"
    assert main(["--color", str(color), "--depth", str(depth), "--intrinsics", k, "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["candidates.json", "timing.json"]
    assert (
        main(
            [
                "--color",
                str(color),
                "--depth",
                str(depth),
                "--intrinsics",
                k,
                "--out",
                str(out),
                "--overlays",
                "robot,plane",
            ]
        )
        == 0
    )
    assert sorted(p.name for p in out.glob("*.png")) == ["plane.png", "robot.png"]


@pytest.mark.parametrize("enabled", [True, False])
def test_the_garbage_collector_is_left_as_it_was(tmp_path, enabled):
    """perceive pauses the cyclic collector while the pipeline loads; a caller's setting stays."""
    color, depth, k = _write_pair(tmp_path)
    (gc.enable if enabled else gc.disable)()
    try:
        assert main(["--color", str(color), "--depth", str(depth), "--intrinsics", k, "--out", str(tmp_path)]) == 0
        assert gc.isenabled() is enabled
    finally:
        gc.enable()


def test_object_mode_and_camera_range(tmp_path, capsys):
    color, depth, k = _write_pair(tmp_path)
    out = tmp_path / "out"
    assert (
        main(["--color", str(color), "--depth", str(depth), "--intrinsics", k, "--mode", "object", "--out", str(out)])
        == 0
    )
    assert {c["kind"] for c in json.loads((out / "candidates.json").read_text())["candidates"]} == {"object"}
    assert (
        main(["--color", str(color), "--depth", str(depth), "--intrinsics", k, "--max-range", "0.3", "--out", str(out)])
        == 0
    )
    doc = json.loads((out / "candidates.json").read_text())
    assert doc["candidates"] == [] and doc["reason"] == "no valid depth within 0.3 m of the camera"
    assert "no candidates: no valid depth within 0.3 m of the camera" in capsys.readouterr().out


def test_a_recording_at_its_first_trigger(sample_dir, tmp_path, capsys):
    out = tmp_path / "rec"
    assert main([str(sample_dir / "making_tea_trial1"), "--step", "1", "--out", str(out)]) == 0
    doc = json.loads((out / "candidates.json").read_text())
    assert doc["source"]["frame"] == "panda_link0" and doc["source"]["time_s"] > 0
    assert doc["plane"]["inlier_share"] > 0.5
    assert (
        all(0 < c["anchor_base"][2] < 0.3 for c in doc["candidates"]) and doc["candidates"]
    )  # on the table, base frame
    assert main([str(sample_dir / "making_tea_trial1"), "--at", "10.8", "--mode", "object", "--out", str(out)]) == 0


def test_a_recording_without_tf_falls_back_to_the_camera_frame(tmp_path, capsys):
    write_small_recording(tmp_path / "bag", n=3)  # random images; TF has no panda_link0
    assert main([str(tmp_path / "bag"), "--at", "0.1", "--out", str(tmp_path / "out")]) == 0
    captured = capsys.readouterr()
    assert "warning" in captured.err and "camera frame" in captured.err
    doc = json.loads((tmp_path / "out" / "candidates.json").read_text())
    assert doc["source"]["frame"] == "camera_color_optical_frame"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--color", "{tmp}/missing.png", "--depth", "{tmp}/d.png", "--intrinsics", "1,1,1,1"], "no such colour image"),
        (
            ["--color", "{tmp}/junk.png", "--depth", "{tmp}/depth.png", "--intrinsics", "300,300,160,120"],
            "cannot read the colour image",
        ),
        (
            ["--color", "{tmp}/color.png", "--depth", "{tmp}/junk.png", "--intrinsics", "300,300,160,120"],
            "cannot read the depth image",
        ),
        (
            ["--color", "{tmp}/color.png", "--depth", "{tmp}/junk.npy", "--intrinsics", "300,300,160,120"],
            "cannot read the depth array",
        ),
        (
            ["--color", "{tmp}/color.png", "--depth", "{tmp}/color.png", "--intrinsics", "300,300,160,120"],
            "single-channel",
        ),
        (
            ["--color", "{tmp}/color.png", "--depth", "{tmp}/small.png", "--intrinsics", "300,300,160,120"],
            "sizes differ",
        ),
        (["--color", "{tmp}/color.png", "--depth", "{tmp}/depth.png", "--intrinsics", "300,300"], "fx,fy,cx,cy"),
        (["--color", "{tmp}/color.png", "--depth", "{tmp}/depth.png"], "give a recording, or all of"),
        (
            [
                "--color",
                "{tmp}/color.png",
                "--depth",
                "{tmp}/depth.png",
                "--intrinsics",
                "300,300,160,120",
                "--depth-scale",
                "0",
            ],
            "depth-scale",
        ),
        (
            [
                "--color",
                "{tmp}/color.png",
                "--depth",
                "{tmp}/depth.png",
                "--intrinsics",
                "300,300,160,120",
                "--max-range",
                "-1",
            ],
            "camera-range",
        ),
        (
            [
                "--color",
                "{tmp}/color.png",
                "--depth",
                "{tmp}/depth.png",
                "--intrinsics",
                "300,300,160,120",
                "--workspace-radius",
                "0",
            ],
            "workspace-radius",
        ),
        (
            [
                "--color",
                "{tmp}/color.png",
                "--depth",
                "{tmp}/depth.png",
                "--intrinsics",
                "300,300,160,120",
                "--camera-pose",
                "{tmp}/pose.json",
            ],
            "not a rigid transform",
        ),
        (
            [
                "--color",
                "{tmp}/color.png",
                "--depth",
                "{tmp}/depth.png",
                "--intrinsics",
                "300,300,160,120",
                "--camera-pose",
                "{tmp}/junk.npy",
            ],
            "cannot read a 4x4 camera pose",
        ),
        (
            [
                "--color",
                "{tmp}/color.png",
                "--depth",
                "{tmp}/depth.png",
                "--intrinsics",
                "300,300,160,120",
                "--camera-pose",
                "{tmp}/missing.json",
            ],
            "no such camera pose file",
        ),
        (
            [
                "--color",
                "{tmp}/color.png",
                "--depth",
                "{tmp}/depth.png",
                "--intrinsics",
                "300,300,160,120",
                "--joints",
                "{tmp}/pose.json",
            ],
            "need --camera-pose",
        ),
        (
            [
                "--color",
                "{tmp}/color.png",
                "--depth",
                "{tmp}/depth.png",
                "--intrinsics",
                "300,300,160,120",
                "--overlays",
                "plane,optics",
            ],
            "unknown optics",
        ),
        (
            [
                "--color",
                "{tmp}/color.png",
                "--depth",
                "{tmp}/depth.png",
                "--intrinsics",
                "300,300,160,120",
                "--config",
                "{tmp}/bad.toml",
            ],
            "unknown sections",
        ),
        (
            [
                "--color",
                "{tmp}/color.png",
                "--depth",
                "{tmp}/depth.png",
                "--intrinsics",
                "300,300,160,120",
                "--scenario",
                "tea",
            ],
            "no perception settings",
        ),
        (["{tmp}/nothing_here"], "no such file or folder"),
        (["{tmp}/bag"], "exactly one of --at"),
        (["{tmp}/nothing_here", "--at", "1"], "no such file or folder"),
        (["{tmp}/bag", "--step", "5"], "has 1 trigger"),
        (["{tmp}/bag", "--at", "99"], "outside the recording"),
        (["{tmp}/bag", "--at", "1", "--color", "{tmp}/color.png"], "not both"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys, argv, message):
    _write_pair(tmp_path)
    (tmp_path / "junk.png").write_bytes(b"not a png")
    (tmp_path / "junk.npy").write_bytes(b"not an array")
    cv2.imwrite(str(tmp_path / "small.png"), np.full((10, 10), 400, np.uint16))
    (tmp_path / "bad.toml").write_text("[perception.optics]\nx = 1\n")
    (tmp_path / "pose.json").write_text(json.dumps((2 * np.eye(4)).tolist()))
    write_small_recording(tmp_path / "bag", n=10)
    assert main([a.format(tmp=tmp_path) for a in argv] + ["--out", str(tmp_path / "out")]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and "Traceback" not in captured.err + captured.out
    assert len(captured.err.strip().splitlines()) == 1


def test_the_real_tum_frame(tmp_path, capsys):
    folder = real_data("tum_rgbd")
    out = tmp_path / "tum"
    argv = [
        "--color",
        str(folder / "TUM_color.png"),
        "--depth",
        str(folder / "TUM_depth.png"),
        "--intrinsics",
        "525,525,319.5,239.5",
        "--depth-scale",
        "0.0002",
        "--max-range",
        "3",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    doc = json.loads((out / "candidates.json").read_text())
    assert doc["candidates"] and doc["plane"]["inlier_share"] > 0.05


def test_a_static_camera_pose_and_joint_state(tmp_path):
    from guider_viz.sim.lab import render_lab_frame

    k = CameraIntrinsics(640, 360, 455.0, 455.0, 319.5, 179.5)
    frame = render_lab_frame("lab_kitchen", 0, 1, k)
    cv2.imwrite(str(tmp_path / "c.png"), frame.rgb[..., ::-1])
    cv2.imwrite(str(tmp_path / "d.png"), np.round(frame.depth_m * 1000).astype(np.uint16))
    np.save(tmp_path / "pose.npy", frame.T_base_camera)
    (tmp_path / "joints.json").write_text(json.dumps(frame.joint_positions))
    out = tmp_path / "out"
    argv = [
        "--color",
        str(tmp_path / "c.png"),
        "--depth",
        str(tmp_path / "d.png"),
        "--intrinsics",
        "455,455,319.5,179.5",
        "--camera-pose",
        str(tmp_path / "pose.npy"),
        "--joints",
        str(tmp_path / "joints.json"),
        "--out",
        str(out),
        "--overlays",
        "robot",
    ]
    assert main(argv) == 0
    doc = json.loads((out / "candidates.json").read_text())
    assert doc["source"]["camera_mount"] == "static" and doc["source"]["frame"] == "base"
    assert doc["robot_pixels_removed"] > 1000 and doc["candidates"]
    assert all(0.0 <= c["anchor_base"][2] < 0.3 for c in doc["candidates"])  # on the tables, in the base frame
    assert (out / "robot.png").is_file()
