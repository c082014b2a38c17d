"""The dashboard's robot: the same scene nodes as viser's ViserUrdf, lighter meshes, exported once per robot model."""

from __future__ import annotations

import io

import numpy as np
import trimesh
import viser
from viser.extras import ViserUrdf

from guider_viz.dashboard import robot_meshes
from guider_viz.dashboard.robot_meshes import CachedUrdf, visual_glbs
from guider_viz.robot import RobotModel


def test_cached_urdf_matches_viser_nodes_with_lighter_meshes_made_once() -> None:
    urdf = RobotModel.panda(load_meshes=True).urdf
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        ours = CachedUrdf(server, urdf, root_node_name="/ours")
        theirs = ViserUrdf(server, urdf, root_node_name="/theirs")
        strip = lambda handles, root: sorted(h.name.removeprefix(root) for h in handles)  # noqa: E731
        assert strip(ours._meshes, "/ours") == strip(theirs._meshes, "/theirs")
        assert strip(ours._joint_frames, "/ours") == strip(theirs._joint_frames, "/theirs")
        cfg = np.full(len(ours.get_actuated_joint_names()), 0.3)
        ours.update_cfg(cfg)  # the joints move the same frames
        theirs.update_cfg(cfg)
        for a, b in zip(
            sorted(ours._joint_frames, key=lambda h: h.name), sorted(theirs._joint_frames, key=lambda h: h.name)
        ):
            np.testing.assert_allclose(a.wxyz, b.wxyz, atol=1e-9)
            np.testing.assert_allclose(a.position, b.position, atol=1e-9)
    finally:
        server.stop()
    glbs = visual_glbs(urdf)
    assert visual_glbs(urdf) is glbs  # made once per URDF object
    shown = sum(len(trimesh.load(io.BytesIO(g), file_type="glb", force="mesh").faces) for g in glbs.values())
    source = sum(len(m.faces) for m in urdf.scene.geometry.values())
    assert shown <= robot_meshes.KEPT_FACES * source + robot_meshes.MIN_FACES * len(glbs)
    assert shown > 0.1 * source
    # placed like viser's own export: each mesh's vertices in its link frame
    name = next(iter(urdf.scene.geometry))
    mesh = urdf.scene.geometry[name].copy()
    mesh.apply_transform(urdf.get_transform(name, urdf.scene.graph.transforms.parents[name], collision_geometry=False))
    light = trimesh.load(io.BytesIO(glbs[name]), file_type="glb", force="mesh")
    np.testing.assert_allclose(light.bounds, mesh.bounds, atol=0.01)
