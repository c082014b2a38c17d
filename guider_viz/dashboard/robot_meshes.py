"""The robot in a tab's 3D scene: light meshes, exported to GLB once per robot model for every tab and recording switch.

viser's :class:`~viser.extras.ViserUrdf` copies, transforms and exports every
visual mesh to GLB (PNG-encoding its textures) each time a robot is added:
seconds per tab on a busy machine. And the Panda's visual meshes (about 100k
textured triangles) are most of what a software-WebGL browser spends on each
frame. :class:`CachedUrdf` keeps the GLBs of each URDF object (a session's robot
model lives as long as its session); each mesh keeps :data:`KEPT_FACES` of its
triangles (quadric decimation), coloured per vertex from its texture or
material. :func:`prepare` builds them ahead (the dashboard does it while it
opens recordings).
"""

from __future__ import annotations

import io
import threading
import weakref
from typing import TYPE_CHECKING

import numpy as np
import trimesh
from viser.extras import ViserUrdf

if TYPE_CHECKING:  # yourdfpy is imported only where a URDF is parsed
    import yourdfpy

KEPT_FACES = 0.2  # share of each visual mesh's triangles shown (small meshes keep up to MIN_FACES)
MIN_FACES = 100

# id(urdf) -> (scale, GLBs); an entry goes with its URDF object (URDF objects are not hashable)
_glbs: dict[int, tuple[float, dict[str, bytes]]] = {}
_lock = threading.Lock()  # one export per robot at a time: a tab waits for the one the background is making


def _vertex_colors(mesh: trimesh.Trimesh) -> np.ndarray:
    """RGB (0-255) per vertex: the texture sampled at the vertex, else the material's colour, else light grey."""
    visual = mesh.visual
    try:
        if isinstance(visual, trimesh.visual.TextureVisuals):
            return np.asarray(visual.to_color().vertex_colors)[:, :3]
    except Exception:  # no texture coordinates or image: trimesh raises anything from AttributeError to TypeError
        pass
    color = getattr(getattr(visual, "material", None), "main_color", None)
    return np.tile(np.asarray(color if color is not None else (200, 200, 200))[:3], (len(mesh.vertices), 1))


def _glb(mesh: trimesh.Trimesh, T_parent_child: np.ndarray, scale: float) -> bytes:
    import open3d as o3d  # heavy; the replays load it anyway

    light = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.asarray(mesh.vertices, float)),
        o3d.utility.Vector3iVector(np.asarray(mesh.faces, np.int32)),
    )
    light.vertex_colors = o3d.utility.Vector3dVector(_vertex_colors(mesh) / 255.0)
    faces = len(mesh.faces)
    light = light.simplify_quadric_decimation(max(int(faces * KEPT_FACES), min(faces, MIN_FACES)))
    colors = np.clip(np.asarray(light.vertex_colors) * 255.0, 0, 255).astype(np.uint8)
    shown = trimesh.Trimesh(
        np.asarray(light.vertices), np.asarray(light.triangles), vertex_colors=colors, process=False
    )
    shown.apply_scale(scale)
    shown.apply_transform(T_parent_child)
    with io.BytesIO() as buffer:
        shown.export(buffer, file_type="glb")
        return buffer.getvalue()


def visual_glbs(urdf: yourdfpy.URDF, scale: float = 1.0) -> dict[str, bytes]:
    """GLB of each visual geometry of ``urdf`` (by geometry name), in its link's frame; made once per URDF object."""
    with _lock:
        cached = _glbs.get(id(urdf))
        if cached is not None and cached[0] == scale:
            return cached[1]
        if cached is None:
            weakref.finalize(urdf, _glbs.pop, id(urdf), None)
        scene = urdf.scene
        made = {}
        for name, mesh in scene.geometry.items() if scene is not None else ():
            T = urdf.get_transform(name, scene.graph.transforms.parents[name], collision_geometry=False)
            made[name] = _glb(mesh, T, scale)
        _glbs[id(urdf)] = (scale, made)
        return made


def prepare(urdf: yourdfpy.URDF | None) -> None:
    """Export ``urdf``'s meshes now (e.g. in a background thread), so the first tab showing it finds them."""
    if urdf is not None and urdf.scene is not None:
        visual_glbs(urdf)


class CachedUrdf(ViserUrdf):
    """A :class:`~viser.extras.ViserUrdf` (visual meshes only) whose meshes come from :func:`visual_glbs`."""

    def _add_joint_frames_and_meshes(self, scene, root_node_name, collision_geometry, mesh_color_override):
        if collision_geometry or mesh_color_override is not None:  # not used by the dashboard: viser's own way
            return super()._add_joint_frames_and_meshes(scene, root_node_name, collision_geometry, mesh_color_override)
        from viser.extras._urdf import _viser_name_from_frame

        root = f"{root_node_name}/visual".replace("//", "/")
        root_frame = self._target.scene.add_frame(root, show_axes=False)
        for joint in self._urdf.joint_map.values():
            self._joint_frames.append(
                self._target.scene.add_frame(_viser_name_from_frame(scene, joint.child, root), show_axes=False)
            )
        glbs = visual_glbs(self._urdf, self._scale)
        for link_name in scene.geometry:
            self._meshes.append(
                self._target.scene.add_glb(
                    _viser_name_from_frame(scene, link_name, root), glb_data=glbs[link_name], cast_shadow=False
                )
            )
        return root_frame
