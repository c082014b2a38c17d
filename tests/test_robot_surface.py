"""The robot's cached surface: the same posed meshes as the URDF model, bit for bit, without parsing the
URDF; a stale, damaged or oversized cache file is rebuilt with one warning line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import guider_viz.robot.surface as surface_module
from guider_viz.perception.config import RobotFilterConfig
from guider_viz.perception.robot_mask import robot_pixels
from guider_viz.robot import RobotModel, panda_urdf_path
from guider_viz.robot.meshes import posed_meshes
from guider_viz.robot.surface import surface_file, urdf_surface
from guider_viz.sim.lab import render_lab_frame

TOY_URDF = """<robot name="toy">
  <link name="base"><collision><geometry><mesh filename="part.obj"/></geometry></collision></link>
  <link name="hand">
    <collision><origin xyz="0 0 0.1" rpy="0.3 0 0"/><geometry><mesh filename="part.obj" scale="2 2 2"/></geometry>
    </collision>
  </link>
  <joint name="j" type="revolute"><parent link="base"/><child link="hand"/><origin xyz="0 0 0.5"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>
"""


def _toy(folder: Path, far: float = 1.0) -> Path:
    (folder / "part.obj").write_text(f"v 0 0 0\nv {far} 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\n")
    urdf = folder / "toy.urdf"
    urdf.write_text(TOY_URDF)
    return urdf


def _same(a: list[tuple[np.ndarray, np.ndarray]], b: list[tuple[np.ndarray, np.ndarray]]) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(va, vb) and va.dtype == vb.dtype and np.array_equal(fa, fb) and fa.dtype == fb.dtype
        for (va, fa), (vb, fb) in zip(a, b)
    )


def _joint_states(model: RobotModel, n: int) -> list[dict[str, float]]:
    rng = np.random.default_rng(3)
    states: list[dict[str, float]] = [{}]
    for i in range(n):
        q = rng.uniform(model.arm_lower_limits, model.arm_upper_limits)
        state = {name: float(v) for name, v in zip(model.arm_joint_names, q)}
        if i % 2:
            state["panda_finger_joint1"] = 0.01 * i  # panda_finger_joint2 follows it (mimic)
        states.append(state)
    return states


@pytest.mark.parametrize("kind", ["collision", "visual"])
def test_the_cached_panda_poses_like_the_model_bit_for_bit(tmp_path, kind):
    model = RobotModel.panda(load_meshes=False)
    built = urdf_surface(panda_urdf_path(), kind, tmp_path)
    assert surface_file(panda_urdf_path(), kind, tmp_path).is_file()
    read = urdf_surface(panda_urdf_path(), kind, tmp_path)
    for state in _joint_states(model, 6):
        expected = posed_meshes(model, state, kind)
        assert _same(built.posed(state), expected) and _same(read.posed(state), expected)
        assert all(np.array_equal(read.link_poses(state)[k], v) for k, v in model.link_poses(state).items())


def test_a_cache_hit_does_not_parse_the_urdf(tmp_path):
    model = RobotModel.panda(load_meshes=False)
    state = _joint_states(model, 1)[1]
    script = (
        "import json, sys, numpy as np\n"
        "from pathlib import Path\n"
        "from guider_viz.robot import panda_urdf_path\n"
        "from guider_viz.robot.surface import urdf_surface\n"
        f"s = urdf_surface(panda_urdf_path(), 'collision', Path({str(tmp_path)!r}))\n"
        f"posed = s.posed(json.loads({json.dumps(json.dumps(state))}))\n"
        f"np.savez({str(tmp_path / 'posed.npz')!r}, *[a for pair in posed for a in pair])\n"
        "print('yourdfpy' in sys.modules, 'trimesh' in sys.modules)\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    runs = [subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env) for _ in (0, 1)]
    assert [r.returncode for r in runs] == [0, 0], runs[1].stderr
    assert runs[0].stdout.split() == ["True", "True"]  # the first run builds the cache from the URDF
    assert runs[1].stdout.split() == ["False", "False"] and runs[1].stderr == ""
    with np.load(tmp_path / "posed.npz") as data:
        arrays = [data[f"arr_{i}"] for i in range(len(data.files))]
    assert _same(list(zip(arrays[::2], arrays[1::2])), posed_meshes(model, state))


def test_a_changed_mesh_file_is_read_again(tmp_path):
    urdf = _toy(tmp_path)
    first = urdf_surface(urdf, "collision", tmp_path / "cache")
    assert first.meshes[0].vertices[1, 0] == 1.0
    _toy(tmp_path, far=0.25)  # a different size and modification time
    again = urdf_surface(urdf, "collision", tmp_path / "cache")
    assert again.meshes[0].vertices[1, 0] == 0.25
    assert _same(again.posed({"j": 0.4}), posed_meshes(RobotModel.from_urdf_path(urdf, load_meshes=False), {"j": 0.4}))


def test_a_change_to_the_code_that_reads_the_meshes_makes_the_file_stale(tmp_path, monkeypatch):
    urdf = _toy(tmp_path)
    code = tmp_path / "meshes.py"
    code.write_text("# one version\n")
    monkeypatch.setattr(surface_module, "_CODE", (code,))
    urdf_surface(urdf, "collision", tmp_path / "cache")
    path = surface_file(urdf, "collision", tmp_path / "cache")
    with np.load(path) as data:
        assert str(code) in data["files"].tolist()
    written = path.stat().st_mtime_ns
    urdf_surface(urdf, "collision", tmp_path / "cache")
    assert path.stat().st_mtime_ns == written  # current: read, not written again
    code.write_text("# another version\n")
    urdf_surface(urdf, "collision", tmp_path / "cache")
    with np.load(path) as data:
        stamp = data["stamps"][data["files"].tolist().index(str(code))]
    assert stamp.tolist() == [code.stat().st_mtime_ns, code.stat().st_size]  # written again for the new code


def _damage_faces(path: Path) -> None:
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["faces"] = arrays["faces"] + 1000  # indices past the vertices: would crash the ray caster
    with open(path, "wb") as f:
        np.savez(f, **arrays)


@pytest.mark.parametrize(
    "damage",
    [
        lambda p: p.write_bytes(b"not a zip file"),
        lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
        _damage_faces,
    ],
    ids=["garbage", "truncated", "faces-out-of-range"],
)
def test_a_damaged_cache_file_is_rebuilt_with_one_warning(tmp_path, capsys, damage):
    urdf = _toy(tmp_path)
    model = RobotModel.from_urdf_path(urdf, load_meshes=False)
    urdf_surface(urdf, "collision", tmp_path / "cache")
    path = surface_file(urdf, "collision", tmp_path / "cache")
    damage(path)
    capsys.readouterr()
    surface = urdf_surface(urdf, "collision", tmp_path / "cache")
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{path}: unreadable robot mesh cache" in err and "rebuilt" in err
    assert "Traceback" not in err
    assert _same(surface.posed({"j": -0.7}), posed_meshes(model, {"j": -0.7}))
    urdf_surface(urdf, "collision", tmp_path / "cache")  # the rebuilt file reads cleanly
    assert capsys.readouterr().err == ""


def test_an_oversized_cache_file_is_not_read(tmp_path, capsys, monkeypatch):
    urdf = _toy(tmp_path)
    urdf_surface(urdf, "collision", tmp_path / "cache")
    monkeypatch.setattr(surface_module, "MAX_SURFACE_FILE_BYTES", 100)
    surface = urdf_surface(urdf, "collision", tmp_path / "cache")
    assert "more than 100" in capsys.readouterr().err and len(surface.meshes) == 2


def test_the_self_filter_masks_the_same_pixels_with_the_surface(tmp_path):
    frame = render_lab_frame("lab_kitchen", 0, 1)
    config = RobotFilterConfig()
    joints = dict(frame.joint_positions)
    by_model = robot_pixels(
        RobotModel.panda(load_meshes=False), joints, frame.T_base_camera, frame.intrinsics, frame.depth_m, config
    )
    surface = urdf_surface(panda_urdf_path(), config.mesh_kind, tmp_path)
    by_surface = robot_pixels(surface, joints, frame.T_base_camera, frame.intrinsics, frame.depth_m, config)
    assert by_model.any() and np.array_equal(by_model, by_surface)
    with pytest.raises(ValueError, match="visual surface"):
        robot_pixels(
            urdf_surface(panda_urdf_path(), "visual", tmp_path),
            joints,
            frame.T_base_camera,
            frame.intrinsics,
            frame.depth_m,
            config,
        )
