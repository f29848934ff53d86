"""Drawing the two-sided handkerchief in SAPIEN: green top, red underside.

Two routes, one interface (``build(scene)`` once from the task's ``_load_scene``, then
``update(cloth)`` before every render):

* ``ClothMeshRenderer`` (CPU backend, the default there): per sub-scene one entity with a
  ``RenderBodyComponent`` holding two triangle meshes built from the particles, a green one
  offset +``offset`` along the vertex normals and a red one with reversed winding offset
  -``offset``.  SAPIEN 3.0.3 cannot rewrite a mesh's vertices, so ``update`` replaces the
  component (cheap next to the render).  The mesh is lit from both sides correctly because each colour
  faces its own side; seen from above, whichever layer is on top wins the depth test.
  Works with a ``ManiSkillScene`` on the CPU backend or with bare ``sapien.Scene`` objects.
  It cannot work on the GPU backend: batched rendering there only draws bodies that have a
  GPU pose slot (actors/links), and meshes cannot be rebuilt after the render group exists.

* ``ClothTileRenderer`` (the batched route for the GPU backend, also runs on CPU): one
  visual-only kinematic actor per grid cell with two thin boxes (green above, red below its
  local z = 0), all cells merged into one ManiSkill ``Actor`` view so that ``update`` is one
  batched pose write (``(R-1)^2 * B`` poses) computed from the cells' corners, like
  ManiSkill's ``TableTopFreeDraw`` dots.  On the GPU backend the write goes straight into
  ``px.cuda_rigid_body_data``, which the render group reads; call ``update`` after the
  last ``scene._gpu_fetch_all()`` and before ``scene.update_render()``.

``make_cloth_renderer(scene, cloth)`` picks the route from ``scene.gpu_sim_enabled``.
"""

from __future__ import annotations

from typing import Optional, Sequence, Union

import numpy as np
import sapien
import torch
from mani_skill.utils.geometry.rotation_conversions import matrix_to_quaternion

from .colors import GREEN_RGBA, RED_RGBA
from .pbd import Cloth

SceneLike = Union["ManiSkillScene", sapien.Scene, Sequence[sapien.Scene]]  # noqa: F821


def _sub_scenes(scene) -> list:
    if isinstance(scene, sapien.Scene):
        return [scene]
    if hasattr(scene, "sub_scenes"):
        return list(scene.sub_scenes)
    return list(scene)


def _material(rgba, roughness=0.9, metallic=0.0, specular=0.1):
    m = sapien.render.RenderMaterial()
    m.base_color = list(rgba)
    m.roughness = roughness
    m.metallic = metallic
    m.specular = specular
    return m


class ClothMeshRenderer:
    """CPU route: two triangle meshes per sub-scene, rebuilt every ``update``.

    ``scene``: a ``ManiSkillScene`` (CPU backend), a ``sapien.Scene`` or a list of them; env
    ``b`` of the cloth is drawn in sub-scene ``b`` (a single sub-scene with ``env_index``
    draws that one env).
    """

    def __init__(self, cloth: Cloth, offset: float = 0.0008, green=GREEN_RGBA, red=RED_RGBA,
                 name: str = "cloth"):
        self.cloth = cloth
        self.offset = float(offset)
        self.name = name
        tri = cloth.triangles().numpy().astype(np.uint32)
        self._tri_green = np.ascontiguousarray(tri)
        self._tri_red = np.ascontiguousarray(tri[:, ::-1])
        self._uv = np.zeros((cloth.N, 2), dtype=np.float32)
        self._mat_green = _material(green)
        self._mat_red = _material(red)
        self._entities: list = []
        self._bodies: list = []
        self._env_of_scene: list[int] = []

    def build(self, scene: SceneLike, env_index: Optional[Sequence[int]] = None):
        """Create one (empty) cloth entity per sub-scene.  ``env_index[s]`` is the cloth env
        drawn in sub-scene ``s`` (default: ``s``)."""
        subs = _sub_scenes(scene)
        self._env_of_scene = list(range(len(subs))) if env_index is None else list(env_index)
        self._entities, self._bodies = [], []
        for s in subs:
            ent = sapien.Entity()
            ent.name = self.name
            s.add_entity(ent)
            self._entities.append(ent)
            self._bodies.append(None)
        return self

    def update(self, cloth: Optional[Cloth] = None):
        """Rebuild the meshes from the cloth's current particles (all sub-scenes)."""
        if cloth is not None:
            self.cloth = cloth
        c = self.cloth
        pos = c.pos.detach().to("cpu", torch.float32)
        nrm = c.vertex_normals().detach().to("cpu", torch.float32)
        off = nrm * self.offset
        vg = (pos + off).numpy()
        vr = (pos - off).numpy()
        nn = nrm.numpy()
        nr = -nn
        for s, ent in enumerate(self._entities):
            b = self._env_of_scene[s]
            old = self._bodies[s]
            if old is not None:
                ent.remove_component(old)
            body = sapien.render.RenderBodyComponent()
            body.attach(sapien.render.RenderShapeTriangleMesh(
                np.ascontiguousarray(vg[b]), self._tri_green, np.ascontiguousarray(nn[b]),
                self._uv, self._mat_green))
            body.attach(sapien.render.RenderShapeTriangleMesh(
                np.ascontiguousarray(vr[b]), self._tri_red, np.ascontiguousarray(nr[b]),
                self._uv, self._mat_red))
            ent.add_component(body)
            self._bodies[s] = body

    def remove(self):
        for ent in self._entities:
            if ent.scene is not None:
                ent.remove_from_scene()
        self._entities, self._bodies = [], []


def cell_poses(cloth: Cloth) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose of every grid cell: ``p`` ``(B, F, 3)`` centres and ``q`` ``(B, F, 4)`` (wxyz),
    ``F = (R-1)^2``, row-major over cells.  Local x follows the cell's column direction,
    local z its normal (green side)."""
    R, B = cloth.R, cloth.B
    P = cloth.pos.reshape(B, R, R, 3)
    p00, p01 = P[:, :-1, :-1], P[:, :-1, 1:]
    p10, p11 = P[:, 1:, :-1], P[:, 1:, 1:]
    centre = 0.25 * (p00 + p01 + p10 + p11)
    ex = (p01 + p11) - (p00 + p10)
    ey = (p10 + p11) - (p00 + p01)
    ez = torch.linalg.cross(ex, ey, dim=-1)
    ez = ez / ez.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    ex = ex - (ex * ez).sum(-1, keepdim=True) * ez
    ex = ex / ex.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    ey = torch.linalg.cross(ez, ex, dim=-1)
    rot = torch.stack([ex, ey, ez], dim=-1)  # columns = local axes
    q = matrix_to_quaternion(rot)
    F = (R - 1) ** 2
    return centre.reshape(B, F, 3), q.reshape(B, F, 4)


class ClothTileRenderer:
    """Batched route (GPU backend; also runs on CPU): one kinematic visual-only actor per grid
    cell, a green box above and a red box below the cell plane, all merged into one
    ``Actor`` so ``update`` is a single pose write.

    ``scene`` must be a ``ManiSkillScene`` whose sub-scenes are the cloth's envs (sub-scene
    ``b`` = env ``b``).  Build it inside ``_load_scene``.
    """

    def __init__(self, cloth: Cloth, layer: float = 0.0004, gap: float = 0.0004,
                 overlap: float = 1.08, green=GREEN_RGBA, red=RED_RGBA, name: str = "cloth"):
        self.cloth = cloth
        self.layer = float(layer)
        self.gap = float(gap)
        self.overlap = float(overlap)
        self.green, self.red = green, red
        self.name = name
        self.actor = None
        self.scene = None

    def build(self, scene):
        from mani_skill.utils.structs.actor import Actor

        c = self.cloth
        half = 0.5 * c.cfg.spacing * self.overlap
        hz = 0.5 * self.layer
        zc = self.gap * 0.5 + hz
        mg, mr = _material(self.green), _material(self.red)
        tiles = []
        F = (c.R - 1) ** 2
        for f in range(F):
            b = scene.create_actor_builder()
            b.add_box_visual(pose=sapien.Pose([0, 0, zc]), half_size=[half, half, hz], material=mg)
            b.add_box_visual(pose=sapien.Pose([0, 0, -zc]), half_size=[half, half, hz], material=mr)
            b.initial_pose = sapien.Pose([0, 0, -1.0 - 0.01 * f])
            tiles.append(b.build_kinematic(name=f"{self.name}_tile_{f}"))
        self.tiles = tiles
        self.actor = Actor.merge(tiles, name=f"{self.name}_tiles")
        self.scene = scene
        self._F = F
        return self

    def update(self, cloth: Optional[Cloth] = None):
        """Write every tile pose (one batched write).  On the GPU backend this lands in
        ``px.cuda_rigid_body_data``; call it after any ``_gpu_fetch_all`` and before
        ``update_render``."""
        from mani_skill.utils.structs.pose import Pose

        if cloth is not None:
            self.cloth = cloth
        p, q = cell_poses(self.cloth)  # [B, F, 3], [B, F, 4]
        dev = self.actor.device if hasattr(self.actor, "device") else p.device
        # merged actor order: tile-major, then sub-scene
        raw = torch.cat([p, q], -1).transpose(0, 1).reshape(-1, 7).to(dev)
        self.actor.set_pose(Pose.create(raw))


def make_cloth_renderer(scene, cloth: Cloth, route: str = "auto", **kw):
    """Build the renderer suited to ``scene`` (``route``: "auto", "mesh" or "tiles")."""
    if route == "auto":
        route = "tiles" if getattr(scene, "gpu_sim_enabled", False) else "mesh"
    r = ClothTileRenderer(cloth, **kw) if route == "tiles" else ClothMeshRenderer(cloth, **kw)
    return r.build(scene)


def top_down_camera(scene: sapien.Scene, center=(0.0, 0.0), height: float = 0.6,
                    extent: float = 0.6, size: int = 84, name: str = "top_down"):
    """Add a camera looking straight down at ``center`` from ``height`` above z = 0, seeing an
    ``extent`` x ``extent`` square at z = 0 (``size`` x ``size`` pixels).  Returns the SAPIEN
    ``RenderCameraComponent``; call ``scene.update_render()`` and ``take_rgb(cam)``."""
    import math

    import os

    # SAPIEN's "default" shader by name: scene.add_camera would take the process-wide shader,
    # which every ManiSkill env built earlier in the process switches (e.g. to "minimal").
    cam = sapien.render.RenderCameraComponent(size, size, os.path.join(os.path.dirname(sapien.__file__),
                                                                       "vulkan_shader", "default"))
    cam.set_fovy(2.0 * math.atan(0.5 * extent / height), compute_x=True)
    cam.near, cam.far = 0.01, 10.0
    mount = sapien.Entity()
    mount.name = name
    mount.add_component(cam)
    # SAPIEN cameras look along local +x with +z up; pitch down by 90 degrees.
    q = [math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0]
    mount.set_pose(sapien.Pose([center[0], center[1], height], q))
    scene.add_entity(mount)
    return cam


def make_preview_scene(table_height: float = 0.0, table_rgba=(0.55, 0.55, 0.55, 1.0)):
    """A tiny render-only ``sapien.Scene``: lights and a grey table top (thin box whose top
    is at ``table_height``).  For tests and previews."""
    scene = sapien.Scene()
    scene.set_ambient_light([0.45, 0.45, 0.45])
    scene.add_directional_light([0.2, 0.3, -1.0], [0.8, 0.8, 0.8])
    ent = sapien.Entity()
    body = sapien.render.RenderBodyComponent()
    body.attach(sapien.render.RenderShapeBox([0.5, 0.5, 0.01], _material(table_rgba)))
    ent.add_component(body)
    ent.set_pose(sapien.Pose([0, 0, table_height - 0.01]))
    scene.add_entity(ent)
    return scene


def take_rgb(cam) -> np.ndarray:
    """Render ``cam`` and return ``(H, W, 3)`` uint8 RGB (call ``scene.update_render()``
    first)."""
    cam.take_picture()
    rgba = cam.get_picture("Color")
    if rgba.dtype == np.uint8:  # ManiSkill's "minimal" shader setup switches Color to 8-bit process-wide
        return np.ascontiguousarray(rgba[..., :3])
    return (np.clip(rgba[..., :3], 0, 1) * 255).astype(np.uint8)
