"""Batched position-based-dynamics (PBD) cloth on torch tensors.

One square handkerchief per environment, an ``R x R`` particle grid (``N = R*R``), all envs
batched.  Device-agnostic: every operation is a torch op on tensors created on
``Cloth.device``, so the same code runs on CPU and CUDA tensors (ManiSkill's GPU backend).
The state is stored coordinate-major ``(3, B, N)`` (``Cloth.pos`` is the ``(B, N, 3)`` view):
every x/y/z reduction is then a row add and every gather one ``index_select``.

Grid layout.  Particle ``(i, j)`` (row ``i``, column ``j``) has flat index ``i*R + j``.  At
``reset`` with ``yaw = 0`` the column index grows along world +x and the row index along +y;
``triangles()`` are counter-clockwise seen from +z, i.e. the vertex normals point to the
green side (top).

Physics per substep (``dt`` = 1/120 s; 1/60 s did not hold a fold in earlier work):

1. damping ``v *= exp(-damping dt)``, gravity, prediction ``x += v dt``; the grasped particle
   is put on the kinematic gripper (inverse mass 0);
2. ``iterations`` Jacobi sweeps.  Constraints are distance constraints in two groups: soft
   (shear = cell diagonals, bend = skip-one neighbours; in the first ``soft_iterations``
   sweeps only, each correction capped at ``soft_max_correction``) and structural (grid
   neighbours; every sweep, last, so stretch has the last word).  Each family of a group
   (one grid offset) is a stencil: its corrections come from two shifted slices of the
   ``(3, B, R, R)`` grid and go back to both ends by padding, summed in a fixed order (no
   gather, no scatter: deterministic on CUDA too), divided by the particle's constraint count
   and over-relaxed (``relaxation``).  Long range attachments
   (Kim et al. 2012) keep every particle within ``(1 + lra_slack)`` times its rest distance
   of the grasped one (a hanging cloth would otherwise stretch, Jacobi moves a pull by one
   edge per sweep);
3. self-collision, once, before sweep ``collision_iteration``: every particle is kept
   ``thickness`` away from the *disks* (radius ``collision_radius`` x spacing, normal = the
   vertex normal) of ``collision_neighbors`` candidates, on the side where the pair was at
   the start of the substep, so layers cannot slip through the gaps between particles.
   Candidates: for every grid row, the nearest particle of that row outside the
   ``exclude_grid_distance`` neighbourhood, keeping the nearest rows; found with one batched
   matmul of quantised distances and an ``amin`` of float keys ``level * N + j`` (index and
   distance in one value), rebuilt every ``collision_rebuild_every`` substeps;
4. support ``z >= table_height + thickness/2`` over the table top (``table_xy``), the floor's
   (``floor_height``) beyond its edges, and the table's sides keep out the particles below its
   top, so a cloth pulled over an edge hangs down the side; ``v = (x - x_prev) / dt``; Coulomb
   friction on what supports a particle, at velocity level (normal force = the particle's
   weight: sliding is braked by ``kinetic_friction g dt`` per substep, stopped below
   ``static_friction g dt``; it never undoes constraint corrections, which would freeze a
   stretched cloth); cloth-cloth contacts lose ``contact_damping`` of their velocity.

No Python loop runs over particles or constraints: a substep is a fixed sequence of small
tensor ops whatever ``B``, so at small ``B`` on CPU per-op overhead dominates, which
``compile=True`` removes: the substep is traced once and TorchInductor fuses it into one
kernel, called without TorchDynamo's per-call guards (after a compile on the first call);
timings: ``python -m ddpp_bench.bench cloth`` and docs/benchmarks.md.

``pick_and_place`` is the action primitive (approach, grasp, lift, move, lower, release,
settle); all envs run the same fixed number of substeps per phase, so a batch gives the
same result as its envs run one by one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial
from typing import Callable, Optional, Sequence, Union

import torch
import torch.nn.functional as F

EnvIdx = Union[None, int, Sequence[int], torch.Tensor]


@dataclass
class ClothConfig:
    """Parameters of the cloth and of the pick-and-place primitive (SI units)."""

    resolution: int = 16
    """Particles per side (R >= 2; the benchmark uses >= 16)."""
    side: float = 0.28
    """Side length of the square cloth at rest [m]."""
    thickness: float = 0.005
    """Cloth thickness [m]: particle centres sit thickness/2 above the table and folded
    layers are held this far apart."""
    mass: float = 0.02
    """Total mass [kg].  All particles have equal mass, so in PBD it only documents the
    cloth; dynamics do not depend on it (the pinned particle has infinite mass)."""
    stretch_stiffness: float = 1.0
    shear_stiffness: float = 0.5
    bend_stiffness: float = 0.05
    """Relative stiffness (0..1] of the three constraint families (Jacobi weights)."""
    relaxation: float = 1.6
    """Jacobi over-relaxation factor (1 = plain averaging; < 2 for stability)."""
    iterations: int = 4
    """Jacobi sweeps of the structural constraints per substep."""
    soft_max_correction: float = 0.0005
    """Cap [m] on the length correction of one shear/bend constraint per sweep: strongly
    compressed shear/bend constraints (a crumpled or tightly folded cloth) then push with a
    bounded, force-like strength instead of stretching the structural edges."""
    soft_iterations: int = 1
    """How many of those sweeps also do the soft (shear + bend) constraints first."""
    dt: float = 1.0 / 120.0
    """Substep [s].  1/120 s with >= 3 iterations holds a fold; 1/60 s did not."""
    gravity: float = 9.81
    damping: float = 3.0
    """Velocity damping rate [1/s] (air drag of a light handkerchief)."""
    static_friction: float = 0.9
    kinetic_friction: float = 0.6
    table_height: float = 0.0
    """World z of the table top."""
    table_xy: tuple[float, float, float, float] = (-1.0, -1.0, 1.0, 1.0)
    """The table top's extent (xmin, ymin, xmax, ymax) [m]: pick and place points outside it
    are refused, and the top supports only the particles over it that were not below it; the
    table is a box from the floor up, so a particle below the top stays outside its sides."""
    floor_height: float = -0.75
    """World z of the floor beyond the table's edges [m], where a cloth that fell off rests."""
    long_range_attachment: bool = True
    """Unilateral "long range attachment" constraints (Kim et al. 2012) to the grasped
    particle: no particle may get farther from it than their rest distance, so the cloth
    hanging from the gripper does not stretch globally (one fully parallel op per
    iteration; Jacobi alone propagates a pull by one edge per iteration)."""
    lra_slack: float = 0.3
    """Allowed relative excess over the rest distance before an attachment pulls (0 pulls
    the lying cloth in as soon as the gripper moves: it crumples; 0.3 keeps drops within
    ~2 cm and a corner-over-corner fold a clean triangle)."""
    self_collision: bool = True
    collision_radius: float = 0.8
    """Radius of a particle's collision disk, as a fraction of the grid spacing (> 0.71 so
    that a particle above the middle of a cell of another layer is still held)."""
    collision_neighbors: int = 3
    collision_rebuild_every: int = 2
    collision_iteration: int = 2
    """The self-collision projection runs before this Jacobi sweep (>= iterations: after
    the last one)."""
    collision_stiffness: float = 0.5
    """Fraction of a contact's gap closed per substep (< 1 avoids push/pull chatter)."""
    contact_damping: float = 0.5
    """Fraction of its velocity a particle in cloth-cloth contact loses per substep."""
    exclude_grid_distance: int = 2
    """Pairs within this Chebyshev grid distance never collide (they share constraints)."""
    # --- pick-and-place primitive -------------------------------------------------------
    lift: float = 0.12
    """Height above the table the gripper carries the grasped particle at [m]."""
    release_height: float = 0.02
    """Height above the table (of the grasped particle) where it is released [m]."""
    lift_substeps: int = 16
    move_substeps: int = 45
    lower_substeps: int = 16
    """Substeps of the lift (to ``lift``), the move (whatever its length: 0.4 m takes 0.375 s,
    1.7 m/s peak) and the lowering (to ``release_height``), smooth-step profiles."""
    settle_substeps: int = 28
    """At most this many substeps after the release (the gripper retreats meanwhile)."""
    settle_min_substeps: int = 12
    relax_sweeps: int = 8
    """Structural sweeps run at rest at the end of ``pick_and_place`` (see ``relax``)."""
    rest_speed: float = 0.05
    """An env is at rest (and frozen for the rest of the settle) once no particle is
    faster than this [m/s]; 0 = always run all ``settle_substeps``."""
    approach_points: int = 4
    """Gripper way points reported (callback only, no physics) while descending to the
    pick point, and while retreating during the settle."""
    compile: bool = False
    """Compile the substep and the collision search with TorchInductor (opt-in: the first
    call pays the compile)."""

    @property
    def spacing(self) -> float:
        return self.side / (self.resolution - 1)

    @property
    def rest_z(self) -> float:
        """World z of a particle resting on the table."""
        return self.table_height + 0.5 * self.thickness

    @property
    def floor_rest_z(self) -> float:
        """World z of a particle resting on the floor."""
        return self.floor_height + 0.5 * self.thickness


@dataclass
class PickPlaceResult:
    """What ``Cloth.pick_and_place`` did, per env."""

    grasped: torch.Tensor
    """``(B,)`` bool: the env grasped a particle."""
    particle: torch.Tensor
    """``(B,)`` long: index of the grasped particle (nearest the pick point), -1 if none."""
    waypoints: torch.Tensor
    """``(B, 6, 3)`` gripper key points: above pick, pick, lifted, above place, release,
    retreat (above place)."""
    path: Optional[torch.Tensor] = None
    """``(T, B, 3)`` gripper position at every reported step (when ``record_path``)."""
    phases: list = field(default_factory=list)
    """Phase name of each row of ``path``."""


def _table_points(points, name: str, B: int, table_xy, device: torch.device) -> torch.Tensor:
    """``points`` as float32 ``(B, 2)`` on ``device``; a ValueError names one that is not finite
    or not over the table ``table_xy`` (on an accelerator the check is asynchronous: no sync)."""
    t = torch.as_tensor(points, dtype=torch.float32)
    if t.numel() != 2 * B:
        raise ValueError(f"{name} must hold one (x, y) per env, shape ({B}, 2); got {tuple(t.shape)}")
    t = t.reshape(B, 2)
    lo, hi = torch.tensor(table_xy[:2], device=t.device), torch.tensor(table_xy[2:], device=t.device)
    on_table = ((t >= lo) & (t <= hi)).all(1)  # False for nan
    if t.device.type == "cpu":
        if not bool(on_table.all()):
            raise ValueError(f"{name} must be finite points over the table {tuple(table_xy)}, "
                             f"got {t[~on_table].tolist()}")
    else:
        torch._assert_async(on_table.all())
    return t.to(device)


def _smoothstep(t: float) -> float:
    return 0.5 - 0.5 * math.cos(math.pi * t)


def _inductor_build(fn: Callable, example_args: tuple) -> Callable:
    """``fn`` traced once (``make_fx``) on ``example_args`` (tensors and tuples of tensors)
    and compiled by TorchInductor. Unlike ``torch.compile`` the call runs no TorchDynamo
    guards, which cost more than a substep's arithmetic at B=1: the trace fixes shapes and
    constants, and the caller passes arguments of the traced shapes."""
    import torch._inductor
    from torch._subclasses.fake_tensor import FakeTensorMode
    from torch.fx.experimental.proxy_tensor import make_fx
    from torch.fx.experimental.symbolic_shapes import ShapeEnv

    # a one-level flatten of our own: torch's pytree costs more per call than a substep's kernel
    lengths = [len(a) if isinstance(a, tuple) else None for a in example_args]

    def leaves(args):
        return [t for a in args for t in (a if isinstance(a, tuple) else (a,))]

    def unflatten(flat):
        args, i = [], 0
        for n in lengths:
            args.append(flat[i] if n is None else tuple(flat[i:i + n]))
            i += 1 if n is None else n
        return args

    graph = make_fx(lambda *flat: fn(*unflatten(flat)))(*leaves(example_args))
    # fake inputs with a (static) shape environment: Inductor's on-disk graph cache needs one
    fake_mode = FakeTensorMode(shape_env=ShapeEnv())
    fake = [fake_mode.from_tensor(t, static_shapes=True) for t in leaves(example_args)]
    # no per-call size asserts: the Cloth passes its own fixed-shape state
    compiled = torch._inductor.compile(graph, fake, options={"size_asserts": False})
    return lambda *args: compiled(*leaves(args))


# The Inductor builds of this process, shared by its cloths: a build bakes in only constants
# that the config, the batch size and the device determine (a new env then skips the trace)
_BUILDS: dict[tuple, Callable] = {}


class _Family:
    """The distance constraints ``(i, j) -> (i + di, j + dj)`` of an ``R x R`` grid: a
    stencil, so a sweep reads shifted slices of the ``(3, B, R, R)`` grid (no gather)."""

    def __init__(self, R: int, di: int, dj: int, stiffness: float, local: torch.Tensor, dev):
        self.di, self.dj = di, dj
        r0, r1 = max(0, -di), R - max(0, di)  # rows and columns of the first ends
        c0, c1 = max(0, -dj), R - max(0, dj)
        self.first = (slice(r0, r1), slice(c0, c1))
        self.second = (slice(r0 + di, r1 + di), slice(c0 + dj, c1 + dj))
        # F.pad widths (left, right, top, bottom) putting a first-end / second-end grid back
        # on the R x R grid
        self.pad_first = (c0, R - c1, r0, R - r1)
        self.pad_second = (c0 + dj, R - c1 - dj, r0 + di, R - r1 - di)
        g = local.view(R, R, 3)
        self.rest = (g[self.second] - g[self.first]).norm(dim=-1).to(dev)  # (rows, cols)
        self.k = torch.tensor(float(stiffness), device=dev)

    def edges(self, R: int) -> torch.Tensor:
        """``(E, 2)`` flat particle indices of the constraint ends, row-major."""
        idx = torch.arange(R * R).view(R, R)
        return torch.stack([idx[self.first].reshape(-1), idx[self.second].reshape(-1)], 1)


class _Group:
    """One Jacobi group: families of distance constraints swept together."""

    def __init__(self, fams: list[_Family], R: int, relaxation: float, dev):
        self.fams = fams
        cnt = torch.zeros(R, R)
        for f in fams:
            one = torch.ones(f.rest.shape)
            cnt += F.pad(one, f.pad_first) + F.pad(one, f.pad_second)
        # Jacobi averaging with over-relaxation: relaxation / (constraints at the particle)
        self.inv_cnt = (relaxation / cnt.clamp_min(1.0)).view(1, 1, R * R).to(dev)

    def end_weights(self, w: torch.Tensor, R: int) -> tuple[torch.Tensor, ...]:
        """Per family, the ``(1, B, rows, cols)`` signed weights ``k w_a/(w_a+w_b)`` of the
        first ends and ``-k w_b/(w_a+w_b)`` of the second, in one flat tuple (``w`` ``(B, N)``
        inverse masses)."""
        wg = w.view(1, -1, R, R)
        out = []
        for f in self.fams:
            wa, wb = wg[(..., *f.first)], wg[(..., *f.second)]
            s = (wa + wb).clamp_min(1e-12)
            out += [f.k * wa / s, -f.k * wb / s]
        return tuple(out)


class Cloth:
    """A batch of ``num_envs`` PBD handkerchiefs.

    State (tensors on ``device``, float32), stored coordinate-major ``(3, B, N)`` so that
    every reduction over x/y/z is a cheap row add and every gather is one ``index_select``;
    the public views are

    * ``pos`` ``(B, N, 3)`` particle world positions (a view: writes go to the state),
    * ``vel`` ``(B, N, 3)`` velocities,
    * ``grasped`` ``(B,)`` long, the pinned particle (-1 = nothing held),
    * ``gripper`` ``(B, 3)`` kinematic gripper position.
    """

    def __init__(self, config: Optional[ClothConfig] = None, num_envs: int = 1, device="cpu"):
        cfg = config or ClothConfig()
        if cfg.resolution < 2:
            raise ValueError("resolution must be >= 2")
        self.cfg = cfg
        self.B = B = int(num_envs)
        self.R = R = cfg.resolution
        self.N = N = R * R
        self.device = dev = torch.device(device)
        f32, i64 = torch.float32, torch.long
        h = cfg.spacing
        env_off = torch.arange(B) * N  # global particle offset of each env

        # ---- rest grid (local, centred, z = 0) ----
        ii, jj = torch.meshgrid(torch.arange(R), torch.arange(R), indexing="ij")
        local = torch.stack(
            [(jj.float() - (R - 1) / 2) * h, (ii.float() - (R - 1) / 2) * h, torch.zeros(R, R)],
            dim=-1,
        ).reshape(N, 3)
        self._local = local.to(dev)

        # ---- distance constraints, in two Jacobi groups: soft (shear + bend), then
        # structural (stretch), so that the stiff stretch constraints have the last word ----
        soft_fams = [_Family(R, 1, 1, cfg.shear_stiffness, local, dev),
                     _Family(R, 1, -1, cfg.shear_stiffness, local, dev),
                     _Family(R, 0, 2, cfg.bend_stiffness, local, dev),
                     _Family(R, 2, 0, cfg.bend_stiffness, local, dev)]
        struct_fams = [_Family(R, 0, 1, cfg.stretch_stiffness, local, dev),
                       _Family(R, 1, 0, cfg.stretch_stiffness, local, dev)]
        self._groups = [_Group(soft_fams, R, cfg.relaxation, dev),
                        _Group(struct_fams, R, cfg.relaxation, dev)]
        self._struct_edges = torch.cat([f.edges(R) for f in struct_fams]).to(dev)
        self._struct_rest = torch.cat([f.rest.reshape(-1) for f in struct_fams])

        # ---- self-collision: candidate search ----
        gi, gj = ii.reshape(-1), jj.reshape(-1)
        cheb = torch.maximum((gi[:, None] - gi[None]).abs(), (gj[:, None] - gj[None]).abs())
        self._K = K = max(1, min(cfg.collision_neighbors, R))
        self._levels = float(2 ** 24 // N - 1)  # exact float32 keys: level * N + j < 2^24
        self._search_r2 = (3.0 * h) ** 2
        self._inv_q = self._levels / self._search_r2
        self._penalty_q = torch.where(cheb <= cfg.exclude_grid_distance, 1e3 * self._inv_q,
                                      0.0).to(dev).unsqueeze(0)
        self._jcode = torch.arange(N, dtype=f32).view(1, N, 1).to(dev)
        self._env_off_k = env_off.view(B, 1, 1).to(dev)

        # ---- triangles ----
        # "union jack" split: cells in the (-,-) and (+,+) quadrants are cut along the
        # main diagonal, the others along the anti-diagonal, so that folds along either
        # diagonal of the cloth follow triangle edges (no staircase along the crease)
        a = (ii[:-1, :-1] * R + jj[:-1, :-1]).reshape(-1)
        ci, cj = ii[:-1, :-1].reshape(-1), jj[:-1, :-1].reshape(-1)
        main = ((2 * ci + 1 < R - 1) == (2 * cj + 1 < R - 1)).view(-1, 1)
        t_main = torch.stack([torch.stack([a, a + 1, a + R + 1], 1),
                              torch.stack([a, a + R + 1, a + R], 1)], 1)
        t_anti = torch.stack([torch.stack([a, a + 1, a + R], 1),
                              torch.stack([a + 1, a + R + 1, a + R], 1)], 1)
        self._tri = torch.where(main.view(-1, 1, 1), t_main, t_anti).reshape(-1, 3)

        # ---- state ----
        self._x = torch.zeros(3, B, N, device=dev, dtype=f32)
        self._v = torch.zeros(3, B, N, device=dev, dtype=f32)
        self.grasped = torch.full((B,), -1, dtype=i64, device=dev)
        self.gripper = torch.zeros(B, 3, device=dev, dtype=f32)
        self._pin = torch.zeros(1, B, N, dtype=torch.bool, device=dev)
        self._nbr = (torch.zeros(B, K, N, dtype=i64, device=dev) + self._env_off_k).reshape(-1)
        self._nbr_valid = torch.zeros(B, K, N, dtype=torch.bool, device=dev)
        self._steps_since_rebuild = 10**9
        self._gvec = torch.tensor([0.0, 0.0, cfg.gravity], device=dev).view(3, 1, 1)
        self._no_frozen = torch.zeros(1, B, 1, dtype=torch.bool, device=dev)
        self._zero = torch.zeros((), device=dev)
        self._one = torch.ones((), device=dev)
        self._h = torch.tensor(float(cfg.thickness), device=dev)
        self._r2 = float((cfg.collision_radius * h) ** 2)
        self._h2x2 = float(2.0 * cfg.thickness ** 2)
        if not (cfg.table_xy[0] < cfg.table_xy[2] and cfg.table_xy[1] < cfg.table_xy[3]
                and cfg.floor_height < cfg.table_height):
            raise ValueError(f"the table {cfg.table_xy} must have xmin < xmax and ymin < ymax, and the floor "
                             f"({cfg.floor_height}) must lie below its top ({cfg.table_height})")
        self._table_lo = torch.tensor(cfg.table_xy[:2], device=dev).view(2, 1, 1)
        self._table_hi = torch.tensor(cfg.table_xy[2:], device=dev).view(2, 1, 1)
        self._top_z = torch.tensor(cfg.rest_z, device=dev)
        self._floor_z = torch.tensor(cfg.floor_rest_z, device=dev)
        self._refresh_pin()
        self._compiled: dict[str, Callable] = {}  # cfg.compile: traced and compiled at first use
        self.reset()

    # ------------------------------------------------------------------ views ----
    @property
    def pos(self) -> torch.Tensor:
        """``(B, N, 3)`` particle positions (a view of the internal ``(3, B, N)`` state)."""
        return self._x.permute(1, 2, 0)

    @pos.setter
    def pos(self, value: torch.Tensor):
        self._x.copy_(torch.as_tensor(value, dtype=torch.float32, device=self.device)
                      .reshape(self.B, self.N, 3).permute(2, 0, 1))
        self._steps_since_rebuild = 10**9

    @property
    def vel(self) -> torch.Tensor:
        """``(B, N, 3)`` particle velocities (view)."""
        return self._v.permute(1, 2, 0)

    @vel.setter
    def vel(self, value: torch.Tensor):
        self._v.copy_(torch.as_tensor(value, dtype=torch.float32, device=self.device)
                      .reshape(self.B, self.N, 3).permute(2, 0, 1))

    # ------------------------------------------------------------------ helpers ----
    def _env_mask(self, env_idx: EnvIdx) -> torch.Tensor:
        if env_idx is None:
            return torch.ones(self.B, dtype=torch.bool, device=self.device)
        t = torch.as_tensor(env_idx, device=self.device)
        if t.dtype == torch.bool:
            return t.reshape(self.B).clone()
        m = torch.zeros(self.B, dtype=torch.bool, device=self.device)
        m[t.reshape(-1).long()] = True
        return m

    def _env_rows(self, env_idx: EnvIdx) -> torch.Tensor:
        """The selected envs as long indices: None (all), indices (kept in their order) or a
        ``(B,)`` bool mask (ascending)."""
        if env_idx is None:
            return torch.arange(self.B, device=self.device)
        t = torch.as_tensor(env_idx, device=self.device)
        return t.reshape(self.B).nonzero()[:, 0] if t.dtype == torch.bool else t.reshape(-1).long()

    def _refresh_pin(self):
        B, N = self.B, self.N
        g = self.grasped
        has = g >= 0
        pin = torch.arange(N, device=self.device) == g[:, None]  # g = -1 pins nothing; no host sync
        self._pin = pin.view(1, B, N)
        self._held = has.view(1, B, 1)
        w = (~pin).float()
        self._wf = w.view(1, B, N)
        # per group and family: the first end of a constraint moves along +corr, the second along -corr
        self._end_w = tuple(grp.end_weights(w, self.R) for grp in self._groups)
        # long range attachments: rest distance of every particle to the grasped one
        lra = (self._local.unsqueeze(0) - self._local[g.clamp_min(0)].unsqueeze(1)).norm(dim=-1)
        lra = lra * (1.0 + self.cfg.lra_slack)
        self._lra = torch.where(has[:, None], lra, torch.full_like(lra, 1e6)).view(1, B, N)

    def vertex_normals(self) -> torch.Tensor:
        """Unit per-vertex normals ``(B, N, 3)`` (central differences on the grid); they
        point to the green side."""
        return self._normals(self._x).permute(1, 2, 0)

    def _normals(self, x: torch.Tensor) -> torch.Tensor:
        B, R = self.B, self.R
        # central differences along the grid, one-sided at the border (edge padding)
        g = F.pad(x.reshape(3 * B, R, R), (1, 1, 1, 1), mode="replicate").view(3, B, R + 2, R + 2)
        along_j = g[:, :, 1:-1, 2:] - g[:, :, 1:-1, :-2]
        along_i = g[:, :, 2:, 1:-1] - g[:, :, :-2, 1:-1]
        n = torch.linalg.cross(along_j, along_i, dim=0).reshape(3, B, R * R)
        return n * torch.rsqrt((n * n).sum(0, keepdim=True) + 1e-20)

    def triangles(self) -> torch.Tensor:
        """``(F, 3)`` long vertex indices, ``F = 2 (R-1)^2``, counter-clockwise seen from
        the green side (CPU tensor)."""
        return self._tri.clone()

    def corner_indices(self) -> torch.Tensor:
        """``(4,)`` long: particles at grid (0,0), (0,R-1), (R-1,0), (R-1,R-1).  With yaw 0
        they are the (-x,-y), (+x,-y), (-x,+y), (+x,+y) corners."""
        R = self.R
        return torch.tensor([0, R - 1, R * (R - 1), R * R - 1], device=self.device)

    def bounding_box_xy(self) -> torch.Tensor:
        """``(B, 4)``: ``xmin, ymin, xmax, ymax`` of the particles, widened by half a grid
        spacing (the cloth's extent on the table seen from above)."""
        xy = self._x[:2]
        m = 0.5 * self.cfg.spacing
        return torch.cat([xy.amin(2).t() - m, xy.amax(2).t() + m], dim=1)

    def edge_lengths(self) -> torch.Tensor:
        """``(B, E)`` current lengths of the structural (grid-neighbour) edges."""
        e = self._struct_edges
        p = self.pos
        return (p[:, e[:, 1]] - p[:, e[:, 0]]).norm(dim=-1)

    def structural_stretch(self) -> torch.Tensor:
        """``(B,)`` max relative elongation ``(l - l0) / l0`` over structural edges."""
        l0 = self._struct_rest
        return ((self.edge_lengths() - l0) / l0).amax(dim=1)

    def nearest_particle(self, xy: torch.Tensor, prefer_top: bool = True) -> torch.Tensor:
        """``(B,)`` index of the particle nearest (in xy) to ``xy`` ``(B, 2)``.  With
        ``prefer_top``, among particles within half a spacing of the nearest distance the
        highest one is taken (a gripper coming from above grasps the top layer)."""
        xy = torch.as_tensor(xy, dtype=torch.float32, device=self.device).reshape(self.B, 2)
        p = self.pos
        d = (p[..., :2] - xy[:, None]).norm(dim=-1)  # [B, N]
        if not prefer_top:
            return d.argmin(dim=1)
        near = d <= d.amin(dim=1, keepdim=True) + 0.5 * self.cfg.spacing
        z = torch.where(near, p[..., 2], torch.full_like(d, -1e9))
        return z.argmax(dim=1)

    # ------------------------------------------------------------------- state ----
    def reset(self, env_idx: EnvIdx = None, center_xy=None, yaw=None):
        """Lay the cloth flat, green side up, at rest on the table in the selected envs.

        ``env_idx``: None (all), indices or a ``(B,)`` bool mask.  ``center_xy``: ``(2,)`` or
        ``(n, 2)`` (n = number of selected envs) world centre, default (0, 0).  ``yaw``:
        scalar or ``(n,)`` rotation about +z [rad], default 0.  Releases any grasp there.
        """
        rows = self._env_rows(env_idx)  # in the caller's order: row k of center_xy / yaw is env rows[k]
        n = len(rows)
        if n == 0:
            return
        dev = self.device
        c = torch.zeros(n, 2, device=dev) if center_xy is None else torch.as_tensor(
            center_xy, dtype=torch.float32, device=dev).reshape(-1, 2).expand(n, 2)
        y = torch.zeros(n, device=dev) if yaw is None else torch.as_tensor(
            yaw, dtype=torch.float32, device=dev).reshape(-1).expand(n)
        cs, sn = torch.cos(y)[:, None], torch.sin(y)[:, None]
        lx, ly = self._local[:, 0], self._local[:, 1]
        px = c[:, :1] + cs * lx - sn * ly
        py = c[:, 1:] + sn * lx + cs * ly
        pz = torch.full_like(px, self.cfg.rest_z)
        self._x[:, rows] = torch.stack([px, py, pz])
        self._v[:, rows] = 0.0
        self.gripper[rows] = torch.cat([c, torch.full((n, 1), self.cfg.rest_z + self.cfg.lift,
                                                      device=dev)], 1)
        self.release(rows)
        self._steps_since_rebuild = 10**9

    def grasp(self, env_mask: EnvIdx, particle_idx: torch.Tensor):
        """Pin ``particle_idx`` ``(B,)`` (long) to the gripper in the envs of ``env_mask``
        (None = all).  The gripper is placed on the particle."""
        m = self._env_mask(env_mask)
        idx = torch.as_tensor(particle_idx, device=self.device).long().reshape(self.B)
        self.grasped = torch.where(m, idx, self.grasped)
        ar = torch.arange(self.B, device=self.device)
        held = self.pos[ar, idx.clamp_min(0)]
        self.gripper = torch.where(m[:, None], held, self.gripper)
        self._refresh_pin()

    def release(self, env_mask: EnvIdx = None):
        """Let go of the grasped particle in the selected envs (None = all)."""
        m = self._env_mask(env_mask)
        self.grasped = torch.where(m, torch.full_like(self.grasped, -1), self.grasped)
        self._refresh_pin()

    def state_dict(self) -> dict:
        """Copies of ``pos``, ``vel`` ``(B, N, 3)``, ``grasped`` and ``gripper``."""
        return {"pos": self.pos.clone(), "vel": self.vel.clone(),
                "grasped": self.grasped.clone(), "gripper": self.gripper.clone()}

    def load_state_dict(self, s: dict):
        self.pos = s["pos"]
        self.vel = s["vel"]
        self.gripper = s["gripper"].clone().to(self.device)
        self.grasped = s["grasped"].clone().to(self.device)
        self._refresh_pin()
        self._steps_since_rebuild = 10**9

    # ----------------------------------------------------------------- physics ----
    def _rebuild_impl(self, x: torch.Tensor) -> torch.Tensor:
        """Self-collision candidates: for every particle and every grid row of the cloth,
        the nearest non-excluded particle of that row; keep the ``K`` nearest rows.  Float
        keys ``level(d^2) * N + j`` make one ``amin`` return distance and index together."""
        B, N, R, K = self.B, self.N, self.R, self._K
        # quantised squared distances in one batched matmul: [p_j, |p_j|^2, 1] . [-2 p_i,
        # 1, |p_i|^2] = |p_i - p_j|^2, scaled by 1/q, plus the exclusion penalty
        p = x.permute(1, 2, 0)  # [B, N, 3]
        sq = (x * x).sum(0).unsqueeze(2)  # [B, N, 1]
        one = torch.ones_like(sq)
        a = torch.cat([p, sq, one], 2)  # [B, N(j), 5]
        b = torch.cat([-2.0 * p, one, sq], 2).transpose(1, 2)  # [B, 5, N(i)]
        d2q = torch.baddbmm(self._penalty_q, a, b, alpha=self._inv_q)  # [B, j, i]
        lvl = torch.clamp(d2q, 0.0, self._levels).floor_()
        key = torch.add(self._jcode, lvl, alpha=float(N))  # [B, j, i]
        kr = key.view(B, R, R, N).amin(2)  # [B, rows, i]
        out = []
        for _ in range(K):
            m = kr.amin(1, keepdim=True)  # [B, 1, i]
            out.append(m)
            kr = torch.where(kr == m, 3.0e38, kr)
        keys = torch.cat(out, 1)  # [B, K, i]
        j = torch.remainder(keys, float(N)).long()
        valid = keys < self._levels * N  # within the search radius and not excluded
        return (j + self._env_off_k).reshape(-1), valid

    def _jacobi(self, x, grp: "_Group", end_w, max_corr: float = 0.0):
        """One Jacobi sweep over ``grp``; ``max_corr`` > 0 caps each constraint's length
        correction (a bounded, force-like soft constraint). A particle sums its corrections
        family by family, second end before first: the order of a row-major list of the
        constraints, which the published cloth runs were made with (same bits)."""
        B, R = self.B, self.R
        xg = x.reshape(3, B, R, R)
        delta = None
        for fam, w_first, w_second in zip(grp.fams, end_w[0::2], end_w[1::2]):
            d = xg[(..., *fam.second)] - xg[(..., *fam.first)]  # [3, B, rows, cols]
            inv_l = torch.rsqrt((d * d).sum(0) + 1e-20)
            if max_corr > 0:
                frac = 1.0 - fam.rest * inv_l  # (l - l0) / l
                bound = inv_l * max_corr
                corr = d * torch.maximum(torch.minimum(frac, bound), -bound)
            else:
                corr = torch.addcmul(d, d, fam.rest * inv_l, value=-1.0)  # d (l - l0) / l
            second = F.pad(corr * w_second, fam.pad_second)
            delta = second if delta is None else delta + second
            delta = delta + F.pad(corr * w_first, fam.pad_first)
        return torch.addcmul(x, delta.view(3, B, R * R), grp.inv_cnt)

    def _collide(self, x, prev, wf, nbr, nbr_valid):
        """Self-collision projection; returns the new ``x`` and the number of active
        contacts per particle ``(B, N)``."""
        cfg = self.cfg
        B, N, K = self.B, self.N, self._K
        # self-collision: keep ``thickness`` from the disks of the candidate neighbours
        # (radius collision_radius * spacing, normal n_j), on the side of the pair at the
        # start of the substep
        nrm = self._normals(x)
        # a partner resting on the table (or pinned) cannot give way: the particle
        # then takes the whole correction (mass weighting w_i / (w_i + w_j))
        free = torch.where(x[2:] > cfg.rest_z + 2e-4, wf, self._zero)
        packed = torch.cat([x, prev, nrm, free], 0).reshape(10, B * N)
        G = torch.index_select(packed, 1, nbr).view(10, B, K, N)
        nj = G[6:9]
        d = x.unsqueeze(2) - G[0:3]  # [3, B, K, N]
        s = (d * nj).sum(0)  # [B, K, N] signed distance from j's disk plane
        sp = ((prev.unsqueeze(2) - G[3:6]) * nj).sum(0)
        t2 = (d * d).sum(0) - s * s  # squared tangential distance
        target = torch.copysign(self._h, sp)
        gap = target - s
        # active: inside the disk radius, closer than ``thickness`` on the pair's side, and
        # not already deeper than one thickness on the wrong side (a tunnelled pair is
        # left for the cloth's constraints to untangle instead of being pushed forever)
        gt = gap * target
        active = (t2 < self._r2) & (gt > 0) & (gt < self._h2x2) & nbr_valid
        wi = wf[0].unsqueeze(1)  # [B, 1, N]
        wfrac = torch.addcmul(wi, wi, G[9], value=-0.5) * cfg.collision_stiffness
        dl = torch.where(active, gap * wfrac, self._zero)
        n_act = active.sum(1, dtype=x.dtype)  # [B, N]
        x = x + (dl.unsqueeze(0) * nj).sum(2) / n_act.clamp_min(1.0)
        return x, n_act

    def _outside_table(self, x, prev) -> tuple[torch.Tensor, torch.Tensor]:
        """``x`` kept out of the table, a box from the floor to the top over ``table_xy``: a
        particle below the top does not cross the box's sides, one over the top that was not
        below it rests on the top, the floor holds the others. Returns the new ``x`` and the
        ``(B, N)`` bool of the particles the top holds."""
        lo, hi = self._table_lo, self._table_hi
        below = x[2:] < self._top_z
        xy = torch.where(below & (prev[:2] >= hi), torch.maximum(x[:2], hi), x[:2])
        xy = torch.where(below & (prev[:2] <= lo), torch.minimum(xy, lo), xy)
        on_top = ((xy >= lo) & (xy <= hi)).all(0) & (prev[2] >= self._top_z)
        z = torch.maximum(x[2:], torch.where(on_top, self._top_z, self._floor_z))
        return torch.cat([xy, z]), on_top

    def _substep_impl(self, x, v, gripb, pin, held, wf, soft_w, struct_w, lra, nbr, nbr_valid, frozen,
                      dt: float, has_frozen: bool):
        """One substep on the ``(3, B, N)`` state; returns the new ``(x, v)``.

        ``gripb`` ``(3, B, 1)`` gripper, ``pin`` ``(1, B, N)`` bool, ``held`` ``(1, B, 1)``
        its any over particles, ``wf`` its float complement, ``soft_w`` / ``struct_w`` the
        groups' end weights (``_Group.end_weights``), ``frozen`` ``(1, B, 1)`` bool
        (envs at rest are left untouched). The pin and the attachments are selects, exact
        no-ops in envs that hold nothing, so that no step reads the grasp back to the host."""
        cfg = self.cfg
        dt = float(dt)
        # 1. damping, gravity, prediction, pin
        v = torch.sub(v * math.exp(-cfg.damping * dt), self._gvec, alpha=dt)
        prev = x
        x = torch.add(x, v, alpha=dt)
        x = torch.where(pin, gripb, x)
        # 2. Jacobi sweeps: the soft group (shear, bend) in the first ``soft_iterations``
        # sweeps, the structural group (and long range attachments) in every sweep; 3. the
        # self-collision projection runs once among them, before the last ``iterations -
        # collision_iteration`` sweeps, so that the stretch constraints have the last word
        soft, struct = self._groups
        n_act = None
        for it in range(cfg.iterations):
            if cfg.self_collision and it == cfg.collision_iteration:
                x, n_act = self._collide(x, prev, wf, nbr, nbr_valid)
            if it < cfg.soft_iterations:
                x = self._jacobi(x, soft, soft_w, cfg.soft_max_correction)
            x = self._jacobi(x, struct, struct_w)
            if cfg.long_range_attachment and it == cfg.iterations - 1:
                dp = x - gripb
                scale = (lra * torch.rsqrt((dp * dp).sum(0, keepdim=True) + 1e-20)).clamp_max(1.0)
                x = torch.where(held, torch.addcmul(gripb, dp, scale), x)
        if cfg.self_collision and n_act is None:
            x, n_act = self._collide(x, prev, wf, nbr, nbr_valid)
        # 4. support (the table top or the floor); velocity; Coulomb friction on it (the normal
        # force of a resting particle is its weight: sliding is braked by mu_k g dt per substep and
        # stopped below mu_s g dt), lossy cloth-cloth contact
        z_free = x[2]
        x, on_top = self._outside_table(x, prev)
        contact = torch.where(on_top, z_free <= cfg.rest_z + 1e-5, z_free <= cfg.floor_rest_z + 1e-5)
        x = torch.where(pin, gripb, x)
        v = (x - prev) * (1.0 / dt)
        gdt = cfg.gravity * dt
        vt2 = (v[:2] * v[:2]).sum(0)
        keep = torch.rsub(torch.rsqrt(vt2 + 1e-20), 1.0, alpha=cfg.kinetic_friction * gdt)
        keep = keep.clamp_min(0.0).masked_fill(vt2 < (cfg.static_friction * gdt) ** 2, 0.0)
        keep = torch.where(contact, keep, self._one)
        if cfg.self_collision and cfg.contact_damping > 0:
            m = torch.where(n_act > 0, self._one - cfg.contact_damping, self._one)
            v = v * torch.stack([keep * m, keep * m, m])
        else:
            v = v * torch.stack([keep, keep, self._one.expand_as(keep)])
        if has_frozen:
            x = torch.where(frozen, prev, x)
            v = v.masked_fill(frozen, 0.0)
        return x, v

    def _run(self, name: str, fn: Callable, *args):
        """``fn(*args)``, or with ``cfg.compile`` its TorchInductor build (traced on the first
        call's arguments, whose shapes and Python constants it then fixes)."""
        if not self.cfg.compile:
            return fn(*args)
        compiled = self._compiled.get(name)
        if compiled is None:
            key = (name, repr(self.cfg), self.B, str(self.device))
            if key not in _BUILDS:
                _BUILDS[key] = _inductor_build(fn, args)
            compiled = self._compiled[name] = _BUILDS[key]
        return compiled(*args)

    def _substep(self, grip: torch.Tensor, frozen: Optional[torch.Tensor] = None):
        """One substep with the gripper at ``grip`` ``(B, 3)`` (assumed above the table), after a
        new collision search when one is due (in the same compiled call)."""
        cfg = self.cfg
        self.gripper = grip
        fr = self._no_frozen if frozen is None else frozen.view(1, self.B, 1)
        # compiled: one graph, so the (then no-op) freeze selects always run
        impl = partial(self._substep_impl, dt=cfg.dt, has_frozen=cfg.compile or frozen is not None)
        state = (self._x, self._v, grip.t().unsqueeze(2), self._pin, self._held, self._wf, *self._end_w, self._lra)
        if cfg.self_collision and self._steps_since_rebuild >= cfg.collision_rebuild_every:
            self._x, self._v, self._nbr, self._nbr_valid = self._run(
                "rebuild_substep", partial(self._rebuild_then_substep, impl), *state, fr)
            self._steps_since_rebuild = 0
        else:
            self._x, self._v = self._run("substep", impl, *state, self._nbr, self._nbr_valid, fr)
        self._steps_since_rebuild += 1

    def _rebuild_then_substep(self, substep: Callable, x, *state_and_frozen):
        """The collision search on ``x``, then ``substep`` with its candidates."""
        nbr, nbr_valid = self._rebuild_impl(x)
        *state, frozen = state_and_frozen
        x, v = substep(x, *state, nbr, nbr_valid, frozen)
        return x, v, nbr, nbr_valid

    @torch.no_grad()
    def step(self, gripper_pos: Optional[torch.Tensor] = None, n_substeps: int = 1):
        """Advance ``n_substeps`` substeps; the gripper (and the particle it holds) moves
        linearly from its current position to ``gripper_pos`` ``(B, 3)`` over them (None:
        it stays)."""
        start = self.gripper.clone()
        goal = start if gripper_pos is None else torch.as_tensor(
            gripper_pos, dtype=torch.float32, device=self.device).reshape(self.B, 3)
        goal = torch.cat([goal[:, :2], goal[:, 2:].clamp_min(self.cfg.rest_z)], 1)
        for k in range(1, n_substeps + 1):
            self._substep(start + (goal - start) * (k / n_substeps))

    @torch.no_grad()
    def relax(self, sweeps: int):
        """``sweeps`` extra structural Jacobi sweeps at rest (positions only, then the table
        projection): removes the residual stretch a short settle leaves."""
        prev = self._x
        for _ in range(sweeps):
            self._x = self._jacobi(self._x, self._groups[1], self._end_w[1])
        self._x = self._outside_table(self._x, prev)[0]

    # ---------------------------------------------------------- pick and place ----
    @torch.no_grad()
    def pick_and_place(
        self,
        pick_xy: torch.Tensor,
        place_xy: torch.Tensor,
        lift: Optional[float] = None,
        env_mask: EnvIdx = None,
        callback: Optional[Callable[[torch.Tensor, str, int], None]] = None,
        record_path: bool = False,
    ) -> PickPlaceResult:
        """One pick-and-place action in every env (batched).

        Grasps the (top-most) particle nearest ``pick_xy`` ``(B, 2)``, then drives the
        gripper: approach (from ``lift`` above, no physics) -> grasp -> lift to ``lift``
        above the table -> move to above ``place_xy`` ``(B, 2)`` -> lower until the
        particle is ``release_height`` above the table -> release -> settle (the gripper
        retreats upwards while the cloth settles; an env whose particles all move slower
        than ``rest_speed`` is frozen, and the settle ends when all are) -> ``relax``.
        Phase substep counts are fixed by the config, whatever the distances, and every
        decision is per env, so a batch equals the same envs run one by one.  Returns the
        grasped particles and gripper way points (for driving a robot arm along the path).

        ``env_mask``: envs that act (others only settle); ``callback(gripper_pos
        (B, 3), phase, k)`` is called at every reported gripper position (phase in
        "approach", "lift", "move", "lower", "settle"); ``record_path`` returns them all.
        """
        cfg = self.cfg
        B, dev = self.B, self.device
        lift = cfg.lift if lift is None else float(lift)
        pick_xy = _table_points(pick_xy, "pick_xy", B, cfg.table_xy, dev)
        place_xy = _table_points(place_xy, "place_xy", B, cfg.table_xy, dev)
        act = self._env_mask(env_mask)
        idx = self.nearest_particle(pick_xy)
        ar = torch.arange(B, device=dev)
        p0 = self.pos[ar, idx].clone()
        # gripper key points
        z_top = torch.full((B,), cfg.table_height + lift, device=dev)
        z_rel = torch.full((B,), cfg.rest_z + cfg.release_height, device=dev)
        grasp_pt = torch.where(act[:, None], p0, torch.cat([pick_xy, p0[:, 2:]], 1))
        above_pick = torch.cat([grasp_pt[:, :2], torch.maximum(z_top, grasp_pt[:, 2])[:, None]], 1)
        lifted = torch.cat([grasp_pt[:, :2], z_top[:, None]], 1)
        above_place = torch.cat([place_xy, z_top[:, None]], 1)
        release_pt = torch.cat([place_xy, z_rel[:, None]], 1)
        waypoints = torch.stack([above_pick, grasp_pt, lifted, above_place, release_pt,
                                 above_place], dim=1)

        path, phases = [], []

        def report(g, phase, k):
            if callback is not None:
                callback(g, phase, k)
            if record_path:
                path.append(g.clone())
                phases.append(phase)

        def smooth_path(a, b, n):  # (n, B, 3): the gripper at k = 1..n of a smooth-step move
            s = torch.tensor([_smoothstep(k / n) for k in range(1, n + 1)], device=dev).view(n, 1, 1)
            return a + (b - a) * s

        def segment(a, b, n, phase, physics=True):
            for k, g in enumerate(smooth_path(a, b, n), start=1):
                if physics:
                    self._substep(g)
                report(g, phase, k)

        segment(above_pick, grasp_pt, cfg.approach_points, "approach", physics=False)
        self.gripper = grasp_pt.clone()
        self.grasp(act, idx)
        segment(grasp_pt, lifted, cfg.lift_substeps, "lift")
        segment(lifted, above_place, cfg.move_substeps, "move")
        segment(above_place, release_pt, cfg.lower_substeps, "lower")
        self.release(act)
        # settle: the gripper retreats (reported ``approach_points`` times) while the cloth
        # settles; an env whose particles are all slower than ``rest_speed`` (checked every
        # 4 substeps after ``settle_min_substeps``) is frozen, and the loop ends early once
        # every env rests.  Per-env decisions keep a batch identical to single-env runs.
        n = cfg.settle_substeps
        every = max(1, n // max(1, cfg.approach_points))
        frozen = torch.zeros(B, dtype=torch.bool, device=dev)
        done = False
        for k, g in enumerate(smooth_path(release_pt, above_place, n), start=1):
            if not done:
                self._substep(g, frozen=frozen)
                if cfg.rest_speed > 0 and k >= cfg.settle_min_substeps and k % 4 == 0:
                    speed2 = (self._v * self._v).sum(0).amax(1)  # [B]
                    frozen = frozen | (speed2 < cfg.rest_speed ** 2)
                    done = bool(frozen.all())
            else:
                self.gripper = g
            if k % every == 0 or k == n:
                report(g, "settle", k)
        self.gripper = above_place.clone()
        self.relax(cfg.relax_sweeps)
        return PickPlaceResult(
            grasped=act.clone(),
            particle=torch.where(act, idx, torch.full_like(idx, -1)),
            waypoints=waypoints,
            path=torch.stack(path) if record_path and path else None,
            phases=phases,
        )
