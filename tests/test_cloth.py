"""Tests of the simulated handkerchief (ddpp_bench.cloth): physics sanity, cloth-like
behaviour under pick-and-place, the two-sided rendering, determinism and batching.

Everything runs eagerly on the CPU with one torch thread (cloth + lavapipe share 2 cores).
"""

import math

import numpy as np
import pytest
import torch

import ddpp_bench  # noqa: F401  (sets XDG_RUNTIME_DIR for SAPIEN)
from ddpp_bench.cloth import Cloth, ClothConfig, is_red, red_fraction
from ddpp_bench.cloth.colors import GREEN_RGB, RED_RGB

torch.set_num_threads(1)

SIDE = 0.28
H = SIDE / 2


def _corner_xy(cloth, k):
    return cloth.pos[:, cloth.corner_indices()[k], :2].clone()


# ----------------------------------------------------------------------------- colours --
def test_is_red_rule():
    assert is_red(np.array(RED_RGB, dtype=np.uint8))
    assert not is_red(np.array(GREEN_RGB, dtype=np.uint8))
    px = np.array([[121, 60, 60], [120, 10, 10], [200, 101, 10], [200, 99, 99], [140, 140, 140]],
                  dtype=np.uint8)
    assert is_red(px).tolist() == [True, False, False, True, False]
    # float images in 0..1 and torch tensors follow the same rule
    assert is_red(torch.tensor([0.8, 0.1, 0.1])).item()
    assert red_fraction(np.zeros((4, 4, 3), np.uint8)) == 0.0


# ------------------------------------------------------------------------------ basics --
def test_reset_lays_flat_green_up():
    c = Cloth(ClothConfig(), num_envs=2)
    c.reset(center_xy=[[0.1, -0.05], [0.0, 0.0]], yaw=[0.3, 0.0])
    assert c.pos.shape == (2, 256, 3)
    z = c.pos[..., 2]
    assert torch.allclose(z, torch.full_like(z, c.cfg.rest_z))
    assert torch.allclose(c.pos[0].mean(0)[:2], torch.tensor([0.1, -0.05]), atol=1e-6)
    assert (c.vertex_normals()[..., 2] > 0.999).all()  # green side (normals) up
    assert c.structural_stretch().abs().max() < 1e-5
    bb = c.bounding_box_xy()
    assert bb.shape == (2, 4)
    assert torch.allclose(bb[1], torch.tensor([-H, -H, H, H]) + torch.tensor([-1, -1, 1, 1]) * 0.5 * c.cfg.spacing)
    tri = c.triangles()
    assert tri.shape == (2 * 15 * 15, 3) and tri.min() == 0 and tri.max() == 255
    # every triangle faces +z on the flat cloth
    p = c.pos[1]
    n = torch.linalg.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    assert (n[:, 2] > 0).all()


def test_partial_reset_touches_only_selected_envs():
    c = Cloth(ClothConfig(), num_envs=3)
    c.pick_and_place(_corner_xy(c, 0), torch.tensor([[0.0, 0.0]] * 3))
    before = c.pos.clone()
    c.reset(env_idx=[1], center_xy=[0.05, 0.05])
    assert torch.equal(c.pos[0], before[0]) and torch.equal(c.pos[2], before[2])
    assert torch.allclose(c.pos[1, :, 2], torch.full((256,), c.cfg.rest_z))
    assert torch.allclose(c.pos[1].mean(0)[:2], torch.tensor([0.05, 0.05]), atol=1e-6)


def test_random_actions_stay_sane():
    """30 random pick/place actions over the table region: no NaN, nothing below the table,
    structural (edge) stretch below 10% once the cloth rests."""
    g = torch.Generator().manual_seed(0)
    c = Cloth(ClothConfig(), num_envs=1)
    stretch = []
    for _ in range(30):
        bb = c.bounding_box_xy()[0]
        u = torch.rand(2, generator=g)
        pick = bb[:2] + u * (bb[2:] - bb[:2])
        place = (torch.rand(2, generator=g) - 0.5) * 0.5  # table region [-0.25, 0.25]^2
        c.pick_and_place(pick[None], place[None])
        assert torch.isfinite(c.pos).all()
        assert c.pos[..., 2].min() >= c.cfg.rest_z - 1e-6
        stretch.append(c.structural_stretch().item())
    print("max edge stretch after each action:", np.round(stretch, 3).tolist())
    assert stretch[-1] < 0.10
    assert np.median(stretch) < 0.10 and max(stretch) < 0.25
    assert (c.pos[..., :2].abs() < 0.6).all()  # nothing flew away


# -------------------------------------------------------------------- cloth behaviour --
def test_drop_lands_where_aimed():
    """A corner carried to an empty spot of the table ends within ~2 cm (2.5 cm) of the place
    point (measured: 0.8, 1.2, 0.1 cm for these three)."""
    c = Cloth(ClothConfig(), num_envs=3)
    pick = torch.stack([_corner_xy(c, 0)[0], _corner_xy(c, 1)[0], _corner_xy(c, 3)[0]])
    place = torch.tensor([[-0.24, -0.20], [0.25, -0.22], [0.05, 0.26]])
    res = c.pick_and_place(pick, place)
    assert res.grasped.all()
    landed = c.pos[torch.arange(3), res.particle, :2]
    err = (landed - place).norm(dim=-1)
    assert (err < 0.025).all(), err
    assert err.mean() < 0.015, err


def test_not_a_rigid_plate():
    """Dragging one corner 10 cm moves the far corner much less than 10 cm."""
    c = Cloth(ClothConfig(), num_envs=2)
    c0 = _corner_xy(c, 0)
    far0 = _corner_xy(c, 3)
    # env 0: drag along the table towards the centre; env 1: sideways along an edge
    place = c0 + torch.tensor([[0.0707, 0.0707], [0.10, 0.0]])
    res = c.pick_and_place(c0, place, lift=0.02)
    moved = (c.pos[torch.arange(2), res.particle, :2] - c0).norm(dim=-1)
    far_moved = (_corner_xy(c, 3) - far0).norm(dim=-1)
    assert (moved > 0.07).all(), moved
    assert (far_moved < 0.03).all(), far_moved
    assert c.structural_stretch().max() < 0.15  # measured 0.6% and 12%


def test_determinism():
    def run():
        c = Cloth(ClothConfig(), num_envs=1)
        c.pick_and_place(_corner_xy(c, 0), torch.tensor([[0.1, 0.12]]))
        c.pick_and_place(torch.tensor([[0.05, 0.0]]), torch.tensor([[-0.2, 0.1]]))
        return c.pos.clone()

    assert torch.equal(run(), run())


def test_batch_equals_single_runs():
    picks = [torch.tensor([[-H, -H]]), torch.tensor([[H, -H]]), torch.tensor([[0.0, 0.05]]),
             torch.tensor([[H, H]])]
    places = [torch.tensor([[H, H]]), torch.tensor([[-0.2, 0.2]]), torch.tensor([[0.2, 0.0]]),
              torch.tensor([[0.0, 0.0]])]
    single = []
    for p, q in zip(picks, places):
        c = Cloth(ClothConfig(), num_envs=1)
        c.pick_and_place(p, q)
        single.append(c.pos[0].clone())
    cb = Cloth(ClothConfig(), num_envs=4)
    cb.pick_and_place(torch.cat(picks), torch.cat(places))
    for b in range(4):
        assert torch.allclose(cb.pos[b], single[b], atol=1e-5, rtol=0), (b, (cb.pos[b] - single[b]).abs().max())


def test_waypoints_and_callback():
    c = Cloth(ClothConfig(), num_envs=2)
    seen = []
    res = c.pick_and_place(_corner_xy(c, 0), torch.tensor([[0.2, 0.2], [0.0, -0.2]]),
                           callback=lambda g, phase, k: seen.append((phase, g.shape)),
                           record_path=True)
    assert res.waypoints.shape == (2, 6, 3)
    assert torch.allclose(res.waypoints[:, 3, 2], torch.tensor(c.cfg.table_height + c.cfg.lift))
    phases = [p for p, _ in seen]
    for ph in ("approach", "lift", "move", "lower", "settle"):
        assert ph in phases
    assert all(s == (2, 3) for _, s in seen)
    assert res.path.shape == (len(seen), 2, 3)
    assert (c.grasped == -1).all()


# ---------------------------------------------------------------------- rendering --
@pytest.fixture(scope="module")
def preview():
    from ddpp_bench.cloth.render import make_preview_scene, top_down_camera

    scene = make_preview_scene()
    cam = top_down_camera(scene, size=84, height=0.6, extent=0.6)
    return scene, cam


def test_fold_shows_red_underside_and_unfold_hides_it(preview):
    from ddpp_bench.cloth.render import ClothMeshRenderer, take_rgb

    scene, cam = preview
    c = Cloth(ClothConfig(), num_envs=1)
    r = ClothMeshRenderer(c).build(scene)
    try:
        def red():
            r.update()
            scene.update_render()
            return red_fraction(take_rgb(cam))

        flat = red()
        c.pick_and_place(_corner_xy(c, 0), torch.tensor([[H, H]]))  # corner over opposite corner
        folded = red()
        top = c.nearest_particle(torch.tensor([[H, H]]))
        c.pick_and_place(c.pos[:, top[0], :2], torch.tensor([[-H, -H]]))  # and back
        unfolded = red()
    finally:
        r.remove()
    print(f"red fraction flat {flat:.4f} folded {folded:.4f} unfolded {unfolded:.4f}")
    assert flat < 0.005
    assert folded > 0.05
    assert unfolded < 0.5 * folded


def test_tile_renderer_on_cpu_maniskill_scene():
    """The batched (GPU-route) tile renderer also draws through a CPU ManiSkillScene."""
    from mani_skill.envs.scene import ManiSkillScene
    from mani_skill.envs.utils.system.backend import parse_sim_and_render_backend

    from ddpp_bench.cloth.render import (ClothTileRenderer, cell_poses, make_preview_scene,
                                         take_rgb, top_down_camera)

    sub = make_preview_scene()
    scene = ManiSkillScene(sub_scenes=[sub], device="cpu",
                           backend=parse_sim_and_render_backend("cpu", "cpu"))
    c = Cloth(ClothConfig(), num_envs=1)
    tiles = ClothTileRenderer(c).build(scene)
    cam = top_down_camera(sub, size=84)
    p, q = cell_poses(c)
    assert p.shape == (1, 225, 3) and q.shape == (1, 225, 4)
    assert torch.allclose(q.norm(dim=-1), torch.ones(1, 225), atol=1e-5)
    tiles.update()
    sub.update_render()
    img = take_rgb(cam)
    assert red_fraction(img) < 0.005
    green = (img[..., 1].astype(int) > img[..., 0].astype(int) + 40).mean()
    assert abs(green - (SIDE / 0.6) ** 2) < 0.05  # the cloth covers its area
    c.pick_and_place(_corner_xy(c, 0), torch.tensor([[H, H]]))
    tiles.update()
    sub.update_render()
    assert red_fraction(take_rgb(cam)) > 0.05


@pytest.mark.slow
@pytest.mark.skipif(not __import__("os").environ.get("DDPP_TEST_COMPILE"),
                    reason="torch.compile costs ~30 s on 2 cores; set DDPP_TEST_COMPILE=1")
def test_compiled_matches_eager():
    picks, places = torch.tensor([[-H, -H]]), torch.tensor([[H, H]])
    out = []
    for comp in (False, True):
        c = Cloth(ClothConfig(compile=comp), num_envs=1)
        c.pick_and_place(picks, places)
        out.append(c.pos.clone())
    # same algorithm, different float rounding (fused kernels): the fold ends the same
    assert (out[0] - out[1]).norm(dim=-1).max() < 0.02


def test_previews_ignore_the_process_wide_render_settings_maniskill_leaves():
    """A ManiSkill env switches SAPIEN's camera shader and the Color format (8-bit) for the whole
    process; the preview camera and take_rgb must draw the same cloth afterwards."""
    import sapien

    from ddpp_bench.cloth.render import ClothMeshRenderer, make_preview_scene, take_rgb, top_down_camera

    def green_fraction():
        scene = make_preview_scene()
        cam = top_down_camera(scene)
        renderer = ClothMeshRenderer(Cloth(ClothConfig(), num_envs=1)).build(scene)
        renderer.update()
        scene.update_render()
        img = take_rgb(cam)
        return (img[..., 1].astype(int) > img[..., 0].astype(int) + 40).mean()

    before = green_fraction()
    shader, color = sapien.render.get_camera_shader_dir(), "r32g32b32a32sfloat"
    try:
        sapien.render.set_camera_shader_dir("minimal")
        sapien.render.set_picture_format("Color", "r8g8b8a8unorm")  # what ManiSkill's minimal setup does
        after = green_fraction()
    finally:
        sapien.render.set_camera_shader_dir(shader)
        sapien.render.set_picture_format("Color", color)
    assert abs(before - (SIDE / 0.6) ** 2) < 0.05 and after == pytest.approx(before, abs=0.01)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 5.0])
def test_pick_and_place_refuses_points_off_the_table_and_keeps_the_cloth(bad):
    cloth = Cloth(ClothConfig(resolution=4), num_envs=2)
    before = cloth.pos.clone()
    with pytest.raises(ValueError, match=r"pick_xy must be finite points over the table .*, got \[\[0.1"):
        cloth.pick_and_place(torch.tensor([[0.0, 0.0], [0.1, bad]]), torch.zeros(2, 2))
    with pytest.raises(ValueError, match=r"place_xy must hold one \(x, y\) per env"):
        cloth.pick_and_place(torch.zeros(2, 2), torch.zeros(3))
    assert torch.equal(cloth.pos, before) and torch.isfinite(cloth.pos).all()


# ------------------------------------------------------------------------- table edges --
def _two_moves(table_xy):
    c = Cloth(ClothConfig(table_xy=table_xy), num_envs=1)
    c.pick_and_place(_corner_xy(c, 0), torch.tensor([[0.1, 0.12]]))
    c.pick_and_place(torch.tensor([[0.05, 0.0]]), torch.tensor([[-0.2, 0.1]]))
    return c


def test_edges_far_from_the_cloth_change_nothing_bit_for_bit():
    """The cloth never gets near these edges: the same physics as on an unbounded table."""
    assert torch.equal(_two_moves((-1.0, -1.0, 1.0, 1.0)).pos, _two_moves((-100.0, -100.0, 100.0, 100.0)).pos)


def test_a_cloth_over_the_edge_hangs_down_the_table_s_side_and_one_past_it_falls_to_the_floor():
    cfg = ClothConfig(table_xy=(-0.5, -0.5, 0.2, 0.5))
    c = Cloth(cfg, num_envs=2)
    # env 0 half over the edge at x = 0.2, env 1 wholly past it
    c.reset(center_xy=torch.tensor([[0.2, 0.0], [0.5, 0.0]]), yaw=torch.zeros(2))
    for _ in range(4):
        c.step(n_substeps=60)  # 2 s
    x = c.pos
    hanging = x[0, :, 2] < cfg.rest_z - 0.01
    assert hanging.sum() > 50 and x[0, hanging, 2].min() < -0.15  # the overhang hangs, not in mid-air...
    assert (x[0, hanging, 0] >= 0.2 - 1e-6).all()  # ...down the side, not through the table
    assert (x[0, ~hanging, 2] >= cfg.rest_z - 1e-6).all()  # the rest still lies on the top
    assert x[1, :, 2].max() == pytest.approx(cfg.floor_rest_z, abs=0.005)  # lies on the floor
    assert (x[1, :, 2] >= cfg.floor_rest_z - 1e-6).all() and torch.isfinite(x).all()


def test_a_table_that_is_no_table_is_refused():
    with pytest.raises(ValueError, match="xmin < xmax"):
        Cloth(ClothConfig(table_xy=(0.5, -0.5, 0.2, 0.5)), num_envs=1)
    with pytest.raises(ValueError, match="must lie below its top"):
        Cloth(ClothConfig(floor_height=0.1), num_envs=1)


def test_jacobi_sweep_matches_a_sum_over_an_explicit_constraint_list():
    """The stencil sweep (shifted slices of the grid) against the textbook form: every
    constraint of the group listed, its correction added to both ends (float64 index_add),
    divided by the particle's constraint count and over-relaxed."""
    torch.manual_seed(0)
    c = Cloth(ClothConfig(), num_envs=2)
    c.pos = c.pos + 0.004 * torch.randn(2, c.N, 3)
    c.grasp(torch.tensor([True, False]), torch.tensor([37, 0]))
    x = c._x.clone()
    for grp, end_w, cap in ((c._groups[0], c._end_w[0], c.cfg.soft_max_correction), (c._groups[1], c._end_w[1], 0.0)):
        got = c._jacobi(x, grp, end_w, cap)
        xd = x.double()
        w = c._wf[0].double()  # (B, N) inverse masses
        delta = torch.zeros_like(xd)
        count = torch.zeros(c.N, dtype=torch.float64)
        for fam in grp.fams:
            e = fam.edges(c.R)
            a, b = e[:, 0], e[:, 1]
            d = xd[:, :, b] - xd[:, :, a]
            length = d.norm(dim=0)
            rest = fam.rest.reshape(-1).double()
            if cap > 0:
                dl = torch.maximum(torch.minimum(length - rest, torch.full_like(length, cap)), torch.full_like(length, -cap))
            else:
                dl = length - rest
            corr = d / length * dl * float(fam.k)
            s = (w[:, a] + w[:, b]).clamp_min(1e-12)
            delta.index_add_(2, a, corr * w[:, a] / s)
            delta.index_add_(2, b, -corr * w[:, b] / s)
            count.index_add_(0, a, torch.ones(len(a), dtype=torch.float64))
            count.index_add_(0, b, torch.ones(len(b), dtype=torch.float64))
        want = xd + delta * c.cfg.relaxation / count.clamp_min(1.0)
        assert (got.double() - want).abs().max() < 1e-6
        assert (got - x).abs().max() > 1e-5  # the sweep moved something


def test_cloths_of_one_config_share_their_compiled_builds(monkeypatch):
    """A compiled build bakes in constants of its cloth, all set by the config, the batch size and
    the device: cloths alike share one build, a cloth that differs in any of them gets its own."""
    from ddpp_bench.cloth import pbd

    built = []

    def build(fn, args):  # the eager function stands in for its compiled build
        built.append(fn)
        return fn

    monkeypatch.setattr(pbd, "_inductor_build", build)
    monkeypatch.setattr(pbd, "_BUILDS", {})
    picks, places = torch.tensor([[-H, -H]]), torch.tensor([[0.05, 0.05]])
    for cfg, B in ((ClothConfig(compile=True), 1), (ClothConfig(compile=True), 1),
                   (ClothConfig(compile=True, damping=2.0), 1), (ClothConfig(compile=True), 2)):
        Cloth(cfg, num_envs=B).pick_and_place(picks.expand(B, 2), places.expand(B, 2))
    assert len(built) == 6  # substep and rebuild_substep, for three of the four cloths
    assert len(pbd._BUILDS) == 6
