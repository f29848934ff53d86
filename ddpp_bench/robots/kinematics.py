"""Batched forward / inverse kinematics of the NEXTAGE arms (tool tip in the WAIST frame).

The kinematic model is read from ``ddpp_bench/assets/nextage/nextage.urdf`` with pytorch_kinematics, so the
URDF is the single source of truth:

* :meth:`NextageKinematics.fk` is pytorch_kinematics' own forward kinematics (chain
  ``WAIST -> CHEST_JOINT0 -> *ARM_JOINT0..5 -> *ARM_tool_tip``).
* :meth:`NextageKinematics.ik` is a batched damped-least-squares solver. Its inner loop uses a
  lean re-implementation of the same chain (constants taken from the pytorch_kinematics chain,
  float64) because pytorch_kinematics' generic ``jacobian`` is general-purpose and slow inside
  an iterative solver's loop.

Conventions
-----------
* Frames: everything is in the ``WAIST`` frame (x forward, y left, z up; the robot's WAIST
  is fixed 0.97 m above the floor, axis-aligned with the world, so "down" is -z of WAIST).
* The tool axis is **-x** of ``*ARM_JOINT5_Link`` / ``*ARM_tool_tip``; the tool tip is the chuck
  tip, 0.199 m along the tool axis from the JOINT5 origin, on the wrist-roll (J5) axis.
* Arm joint order: J0..J5 (``LARM_JOINT0`` ... ``LARM_JOINT5`` or the ``RARM_`` ones).
* ``side``: ``"left"``/``"right"`` (also accepted: ``"l"``, ``"r"``, ``"larm"``, ``"rarm"``).

Tool-down IK
------------
With the tool pointing straight down, J5 (roll about the tool axis) only spins the hand about
the vertical, and the tip lies on its axis. The 5-D task (tip position + tool axis = -z) is
therefore solved exactly with J0..J4 (square system, DLS from ``q_init``, limits clamped each
step), and J5 is then set analytically to give the requested hand *yaw*: the heading of the
tool frame's +y axis (the direction across the two chuck fingers) measured about world +z
from world +y. ``yaw=None`` keeps the home-pose heading (0: fingers across world y for both
arms), so the hand does not twist from one pick to the next.

The arms' measured tool-down reach is a table in docs/robot.md; :meth:`NextageKinematics.reachable`
checks points against the solver itself.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Sequence, Union

import torch

import pytorch_kinematics as pk

from ddpp_bench.package_data import package_file

TensorLike = Union[torch.Tensor, Sequence[float], float]

NEXTAGE_URDF = package_file("assets", "nextage", "nextage.urdf")

TOOL_TIP_OFFSET = 0.199  # m, JOINT5 origin -> chuck tip along the tool axis (-x of JOINT5)
ARM_DOF = 6

# home pose (docs/robot.md: the vendor's goInitial, SRDF init_rtm), rad, J0..J5
HOME_RARM = (-0.010472, 0.0, -1.745329, 0.265290, 0.164061, 0.055851)
HOME_LARM = (0.010472, 0.0, -1.745329, -0.265290, 0.164061, -0.055851)

_SIDES = {
    "left": "LARM", "l": "LARM", "larm": "LARM",
    "right": "RARM", "r": "RARM", "rarm": "RARM",
}


def arm_prefix(side: str) -> str:
    """``"LARM"`` or ``"RARM"`` for a side name (left/right/l/r/larm/rarm, any case)."""
    try:
        return _SIDES[side.lower()]
    except (KeyError, AttributeError):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}") from None


def _skew(a: torch.Tensor) -> torch.Tensor:
    z = torch.zeros((), dtype=a.dtype, device=a.device)
    return torch.stack(
        [torch.stack([z, -a[2], a[1]]), torch.stack([a[2], z, -a[0]]), torch.stack([-a[1], a[0], z])]
    )


class _ArmChain:
    """Constants of one WAIST->tool_tip chain: per revolute joint a fixed transform (R0, t)
    from the previous joint frame and an axis; plus the constant joint5->tip transform."""

    def __init__(self, chain: pk.SerialChain, dtype: torch.dtype, device: torch.device):
        # ``chain`` is on the CPU: the constants are composed and the flags below read there,
        # then moved to ``device`` (no host sync, and no mixed-device product).
        segs, cur = [], torch.eye(4, dtype=torch.float64)
        self.joint_names: list[str] = []
        for frame in (chain.find_frame(name) for name in chain.get_frame_names(exclude_fixed=False)):  # root -> tip
            if frame.link.offset is not None:
                cur = cur @ frame.link.offset.get_matrix()[0].to(torch.float64)
            if frame.joint.offset is not None:
                cur = cur @ frame.joint.offset.get_matrix()[0].to(torch.float64)
            if frame.joint.joint_type == "revolute":
                segs.append((cur, frame.joint.axis.to(torch.float64)))
                self.joint_names.append(frame.joint.name)
                cur = torch.eye(4, dtype=torch.float64)
            elif frame.joint.joint_type != "fixed":
                raise ValueError(f"unsupported joint type {frame.joint.joint_type}")
        self.n = len(segs)
        R0 = torch.stack([s[0][:3, :3] for s in segs])  # (n,3,3)
        axis = torch.stack([s[1] for s in segs])  # (n,3)
        eye = torch.eye(3, dtype=torch.float64)
        # skip the identity rotations and use column picks for principal axes (speed only)
        self._R0_is_eye = [bool(torch.allclose(r, eye, atol=1e-15)) for r in R0]
        self._axis_col = []
        for a in axis:
            hits = [k for k in range(3) if bool(torch.allclose(a, eye[k], atol=1e-15))]
            self._axis_col.append(hits[0] if hits else None)
        self._R_end_is_eye = bool(torch.allclose(cur[:3, :3], eye, atol=1e-15))
        kw = dict(dtype=dtype, device=device)
        self.R0 = R0.to(**kw)
        self.t = torch.stack([s[0][:3, 3] for s in segs]).to(**kw)  # (n,3)
        self.axis = axis.to(**kw)
        self.K = torch.stack([_skew(a) for a in axis]).to(**kw)  # (n,3,3)
        self.aaT = self.axis[:, :, None] * self.axis[:, None, :]
        self.R_end = cur[:3, :3].to(**kw)
        self.t_end = cur[:3, 3].to(**kw)

    def fk(self, q: torch.Tensor):
        """q (B, n) -> tip position (B,3), tip rotation (B,3,3), joint axes (B,n,3) and joint
        origins (B,n,3), all in the chain root (WAIST) frame."""
        B = q.shape[0]
        c, s = torch.cos(q), torch.sin(q)
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        # Rodrigues for all joints at once: (B,n,3,3)
        rot = (
            c[..., None, None] * eye
            + s[..., None, None] * self.K
            + (1 - c)[..., None, None] * self.aaT
        )
        R = None  # identity
        p = None
        axes, origins = [], []
        for i in range(self.n):
            if R is None:
                p = self.t[i].expand(B, 3)
                R = self.R0[i].expand(B, 3, 3)
            else:
                p = p + R @ self.t[i]
                if not self._R0_is_eye[i]:
                    R = R @ self.R0[i]
            k = self._axis_col[i]
            axes.append(R[:, :, k] if k is not None else R @ self.axis[i])
            origins.append(p)
            R = R @ rot[:, i]
        p_tip = p + R @ self.t_end
        R_tip = R if self._R_end_is_eye else R @ self.R_end
        return p_tip, R_tip, torch.stack(axes, 1), torch.stack(origins, 1)


class NextageKinematics:
    """Forward / inverse kinematics of both NEXTAGE arms, batched over environments.

    Args:
        device: torch device for the chains and the outputs' default device.
        urdf_path: the URDF to read (default ``NEXTAGE_URDF``).
    """

    ARM_DOF = ARM_DOF
    TOOL_TIP_OFFSET = TOOL_TIP_OFFSET

    def __init__(self, device: Union[str, torch.device] = "cpu", urdf_path: Union[str, Path, None] = None):
        self.device = torch.device(device)
        self.urdf_path = Path(urdf_path) if urdf_path is not None else NEXTAGE_URDF
        data = self.urdf_path.read_bytes()
        self._pk: dict[str, pk.SerialChain] = {}
        self._chain: dict[str, _ArmChain] = {}
        self.joint_names: dict[str, list[str]] = {}
        self.lower: dict[str, torch.Tensor] = {}
        self.upper: dict[str, torch.Tensor] = {}
        self._home: dict[str, torch.Tensor] = {}
        self._seeds: dict[str, tuple] = {}
        for arm, home in (("LARM", HOME_LARM), ("RARM", HOME_RARM)):
            # the chain's constants are read on the host, then it moves to the device
            ch = pk.build_serial_chain_from_urdf(data, f"{arm}_tool_tip", "WAIST").to(dtype=torch.float64)
            names = ch.get_joint_parameter_names()
            assert names[0] == "CHEST_JOINT0" and names[1:] == [f"{arm}_JOINT{i}" for i in range(6)], names
            self._chain[arm] = _ArmChain(ch, torch.float64, self.device)
            self._pk[arm] = ch = ch.to(device=self.device)
            assert self._chain[arm]._R_end_is_eye, "tool tip must share the JOINT5 link's orientation"
            lo, hi = ch.get_joint_limits()
            self.joint_names[arm] = names[1:]
            self.lower[arm] = torch.as_tensor(lo[1:], dtype=torch.float64, device=self.device)
            self.upper[arm] = torch.as_tensor(hi[1:], dtype=torch.float64, device=self.device)
            self._home[arm] = torch.tensor(home, dtype=torch.float64, device=self.device)

    # ------------------------------------------------------------------------------------ #
    def home(self, side: str, batch: int = 1) -> torch.Tensor:
        """The home-pose arm angles (batch, 6), float32."""
        return self._home[arm_prefix(side)].float().expand(batch, ARM_DOF).clone()

    def joint_limits(self, side: str) -> tuple[torch.Tensor, torch.Tensor]:
        """(lower, upper) of J0..J5 of one arm, float64 (6,) each, from the URDF."""
        arm = arm_prefix(side)
        return self.lower[arm].clone(), self.upper[arm].clone()

    def _chest(self, chest: TensorLike, B: int) -> torch.Tensor:
        c = torch.as_tensor(chest, dtype=torch.float64, device=self.device)
        return c.reshape(-1).expand(B) if c.numel() == 1 else c.reshape(B)

    def fk(self, qpos_arm: TensorLike, side: str, chest: TensorLike = 0.0, frame: str = "tool_tip") -> torch.Tensor:
        """Pose (B,4,4) in the WAIST frame of the tool tip (``frame="tool_tip"``) or of the
        ``*ARM_JOINT5_Link`` (``frame="joint5"``), for arm angles ``qpos_arm`` (B,6) or (6,)
        and waist yaw ``chest`` (scalar or (B,)). Computed by pytorch_kinematics."""
        arm = arm_prefix(side)
        q = torch.as_tensor(qpos_arm, device=self.device)
        out_dtype = q.dtype if q.is_floating_point() else torch.float32
        q = q.to(torch.float64).reshape(-1, ARM_DOF)
        th = torch.cat([self._chest(chest, q.shape[0])[:, None], q], 1)
        m = self._pk[arm].forward_kinematics(th).get_matrix()
        if frame == "joint5":
            m = m.clone()
            m[:, :3, 3] += TOOL_TIP_OFFSET * m[:, :3, 0]
        elif frame != "tool_tip":
            raise ValueError(f"frame must be 'tool_tip' or 'joint5', got {frame!r}")
        return m.to(out_dtype)

    def tool_axis(self, pose: torch.Tensor) -> torch.Tensor:
        """Unit tool direction (B,3) of a tool-tip or JOINT5 pose: -x of that frame."""
        return -pose[..., :3, 0]

    # ------------------------------------------------------------------------------------ #
    def ik(
        self,
        target_pos: TensorLike,
        side: str,
        q_init: Optional[TensorLike] = None,
        tool_down: bool = True,
        *,
        yaw: Optional[TensorLike] = None,
        chest: TensorLike = 0.0,
        max_iters: int = 30,
        tol: float = 1e-5,
        return_error: bool = False,
    ):
        """Arm angles (B,6) that put the tool tip at ``target_pos`` (B,3) or (3,) in the WAIST
        frame, inside the URDF joint limits.

        Args:
            target_pos: tool-tip targets in the WAIST frame (m).
            side: which arm.
            q_init: initial guess (B,6) or (6,). The solver converges to the solution branch
                nearest to it (deterministic, no random restarts). Default: with ``tool_down``
                the nearest entry of a table of tool-down solutions on a 5 cm grid, all on the
                branch reached from the home pose (2-4 iterations); else the home pose.
            tool_down: if True also make the tool axis point straight down (-z) and set J5 from
                ``yaw``; if False solve position only (J0..J4, J5 kept from ``q_init``).
            yaw: hand heading about world z (rad, scalar or (B,)), tool-down only: the tool
                frame's +y axis is (-sin yaw, cos yaw, 0). Default 0 (the home heading).
                Where J5's limits (+-163 deg) forbid the heading, the nearest limit is used.
            chest: waist yaw CHEST_JOINT0 (scalar or (B,)); the arm moves with the chest.
            max_iters, tol: DLS iterations and convergence tolerance (m / rad).
            return_error: also return the residual tip position error (B,) in m and the
                tool-axis angle from straight down (B,) in rad (zero when ``tool_down=False``).

        Returns:
            q (B,6) in ``target_pos``'s float dtype, or ``(q, pos_err, axis_err)``. Check
            ``pos_err`` for unreachable targets: the solver then returns its best clamped try.
        """
        arm = arm_prefix(side)
        ch = self._chain[arm]
        tgt = torch.as_tensor(target_pos, device=self.device)
        out_dtype = tgt.dtype if tgt.is_floating_point() else torch.float32
        tgt = tgt.to(torch.float64).reshape(-1, 3)
        B = tgt.shape[0]
        lo, hi = self.lower[arm], self.upper[arm]
        c = self._chest(chest, B)[:, None]
        if q_init is not None:
            q = torch.as_tensor(q_init, device=self.device).to(torch.float64).reshape(-1, ARM_DOF)
            q = q.expand(B, ARM_DOF).clone()
        elif tool_down:
            q = self._seed(arm, tgt, c[:, 0])
        else:
            q = self._home[arm].expand(B, ARM_DOF).clone()
        q = torch.minimum(torch.maximum(q, lo), hi)
        q, p_tip, R_tip = self._solve(ch, q, c, tgt, lo, hi, tool_down, max_iters, tol)
        if tool_down:
            q[:, 5] = self._roll_for_yaw(q[:, 5], R_tip, yaw, lo[5], hi[5])
        if not return_error:
            return q.to(out_dtype)
        # J5 moves neither the tip nor the tool axis, so the residuals are the solver's
        pos_err, axis_err = self._residual(p_tip, R_tip, tgt, tool_down)
        return q.to(out_dtype), pos_err.to(out_dtype), axis_err.to(out_dtype)

    _DOWN = (0.0, 0.0, -1.0)
    _N_ACT = 5  # J0..J4 move the tip / tool axis; J5 (roll about the tool axis) moves neither

    def _residual(self, p_tip, R_tip, tgt, tool_down: bool):
        pos_err = (tgt - p_tip).norm(dim=1)
        if tool_down:
            d = -R_tip[:, :, 0]  # angle between the tool axis d and -z
            down = torch.tensor(self._DOWN, dtype=d.dtype, device=d.device).expand_as(d)
            axis_err = torch.atan2(torch.cross(d, down, dim=-1).norm(dim=1), -d[:, 2])
        else:
            axis_err = torch.zeros_like(pos_err)
        return pos_err, axis_err

    @staticmethod
    def _solve(ch: _ArmChain, q, c, tgt, lo, hi, tool_down: bool, max_iters: int, tol: float,
               lam2: float = 1e-4, max_step: float = 0.35, patience: int = 4):
        """Damped least squares on J0..J4 with joint-limit clamping. Rows that converge, or
        whose best error has not dropped by 1% for ``patience`` iterations (unreachable, pinned
        at a limit), are frozen; the loop ends when all are. Returns the best iterate of each
        row with its tip position and rotation."""
        B, n = q.shape[0], NextageKinematics._N_ACT
        down = torch.tensor(NextageKinematics._DOWN, dtype=q.dtype, device=q.device)
        eye_n = torch.eye(n, dtype=q.dtype, device=q.device)
        active = torch.ones(B, dtype=torch.bool, device=q.device)
        best = torch.full((B,), float("inf"), dtype=q.dtype, device=q.device)
        best_q, best_p, best_R = q.clone(), None, None
        waited = torch.zeros(B, dtype=torch.long, device=q.device)
        for it in range(max_iters + 1):
            p_tip, R_tip, axes, origins = ch.fk(torch.cat([c, q], 1))
            e_pos = tgt - p_tip
            if tool_down:
                d = -R_tip[:, :, 0]
                e_rot = torch.cross(d, down.expand_as(d), dim=-1)
                err = torch.maximum(e_pos.norm(dim=1), e_rot.norm(dim=1))
            else:
                err = e_pos.norm(dim=1)
            better = err < best
            if best_p is None:
                best_q, best_p, best_R = q, p_tip, R_tip
            else:
                best_q = torch.where(better[:, None], q, best_q)
                best_p = torch.where(better[:, None], p_tip, best_p)
                best_R = torch.where(better[:, None, None], R_tip, best_R)
            waited = torch.where(err < 0.99 * best, torch.zeros_like(waited), waited + 1)
            best = torch.minimum(best, err)
            active = active & (err >= tol) & (waited < patience)
            # Frozen rows no longer change, so when the check runs changes no result: every
            # iteration on the CPU, every 8th on an accelerator (each check is a host sync).
            if it == max_iters or ((q.device.type == "cpu" or it % 8 == 7) and not bool(active.any())):
                break
            w = axes[:, 1 : 1 + n]
            J_pos = torch.cross(w, p_tip[:, None] - origins[:, 1 : 1 + n], dim=-1)  # (B,n,3)
            if tool_down:
                # only rotations perpendicular to the tool axis move the tool axis
                w = w - (w * d[:, None]).sum(-1, keepdim=True) * d[:, None]
                J = torch.cat([J_pos, w], 2).transpose(1, 2)  # (B,6,n)
                e = torch.cat([e_pos, e_rot], 1)
            else:
                J = J_pos.transpose(1, 2)  # (B,3,n)
                e = e_pos
            JT = J.transpose(1, 2)
            dq = torch.linalg.solve(JT @ J + lam2 * eye_n, JT @ e[..., None])[..., 0]
            dq = dq * (max_step / dq.abs().amax(1, keepdim=True).clamp_min(1e-12)).clamp(max=1.0)
            q_new = torch.minimum(torch.maximum(q[:, :n] + dq, lo[:n]), hi[:n])
            q = q.clone()
            q[:, :n] = torch.where(active[:, None], q_new, q[:, :n])
        return best_q.clone(), best_p, best_R

    # Seeds: tool-down solutions on a 5 cm grid around the table area, all on the branch that
    # the solver reaches from the home pose; unreachable cells hold their nearest reachable
    # neighbour's solution. Built once per arm on first use, then an O(1) lookup.
    SEED_GRID_X = (0.10, 0.65)
    SEED_GRID_Y_OWN = (-0.30, 0.55)  # for the left arm; mirrored for the right
    SEED_GRID_Z = (-0.30, 0.20)
    SEED_STEP = 0.05

    def _seed_table(self, arm: str):
        if arm in self._seeds:
            return self._seeds[arm]
        sgn = 1.0 if arm == "LARM" else -1.0
        step = self.SEED_STEP
        def axis(a, b):
            return torch.arange(a, b + 1e-9, step, dtype=torch.float64, device=self.device)
        xs, ys, zs = axis(*self.SEED_GRID_X), axis(*self.SEED_GRID_Y_OWN) * sgn, axis(*self.SEED_GRID_Z)
        g = torch.cartesian_prod(xs, ys, zs)
        lo, hi = self.lower[arm], self.upper[arm]
        c = torch.zeros(len(g), 1, dtype=torch.float64, device=self.device)
        q = self._home[arm].expand(len(g), ARM_DOF).clone()
        q, p_tip, R_tip = self._solve(self._chain[arm], q, c, g, lo, hi, True, 150, 1e-7, patience=8)
        pos_err, axis_err = self._residual(p_tip, R_tip, g, True)
        ok = (pos_err < 1e-5) & (axis_err < 1e-5)
        nearest = torch.cdist(g, g[ok]).argmin(1)
        q = q[ok][nearest]
        origin = torch.stack([xs[0], ys[0], zs[0]])
        pitch = torch.tensor([step, sgn * step, step], dtype=torch.float64, device=self.device)
        shape = torch.tensor([len(xs), len(ys), len(zs)], device=self.device)
        self._seeds[arm] = (q.reshape(len(xs), len(ys), len(zs), ARM_DOF), origin, pitch, shape)
        return self._seeds[arm]

    def _seed(self, arm: str, tgt: torch.Tensor, chest: torch.Tensor) -> torch.Tensor:
        table, origin, pitch, shape = self._seed_table(arm)
        # targets in the chest frame (the table was built with the chest at 0)
        cc, sc = torch.cos(chest), torch.sin(chest)
        local = torch.stack([cc * tgt[:, 0] + sc * tgt[:, 1], -sc * tgt[:, 0] + cc * tgt[:, 1], tgt[:, 2]], 1)
        idx = torch.round((local - origin) / pitch).long()
        idx = torch.minimum(idx.clamp_min(0), shape - 1)
        return table[idx[:, 0], idx[:, 1], idx[:, 2]].clone()

    @staticmethod
    def _roll_for_yaw(q5_now, R_tip, yaw, lo5, hi5) -> torch.Tensor:
        """J5 that turns the tool frame's +y axis to heading ``yaw`` (see :meth:`ik`), given the
        current J5 and tool-tip rotation (the tip frame has the JOINT5 link's orientation)."""
        B = R_tip.shape[0]
        c5, s5 = torch.cos(q5_now)[:, None], torch.sin(q5_now)[:, None]
        ty, tz = R_tip[:, :, 1], R_tip[:, :, 2]
        y4 = c5 * ty - s5 * tz  # the J5 frame's y / z axes at J5 = 0
        z4 = s5 * ty + c5 * tz
        if yaw is None:
            yaw_t = torch.zeros(B, dtype=R_tip.dtype, device=R_tip.device)
        else:
            yaw_t = torch.as_tensor(yaw, dtype=R_tip.dtype, device=R_tip.device).reshape(-1).expand(B)
        h = torch.stack([-torch.sin(yaw_t), torch.cos(yaw_t), torch.zeros_like(yaw_t)], 1)
        # y5 = cos(q5) y4 + sin(q5) z4
        q5 = torch.atan2((h * z4).sum(1), (h * y4).sum(1))
        # wrap into [lo5, lo5 + 2pi); if that lands beyond hi5 take the nearer limit
        two_pi = 2 * math.pi
        q5 = lo5 + torch.remainder(q5 - lo5, two_pi)
        beyond = q5 > hi5
        nearer_lo = (q5 - hi5) > (lo5 + two_pi - q5)
        return torch.where(beyond & nearer_lo, lo5.expand_as(q5), torch.where(beyond, hi5.expand_as(q5), q5))

    def reachable(self, target_pos: TensorLike, side: str, tol: float = 5e-3, axis_tol: float = 0.01,
                  chest: TensorLike = 0.0) -> torch.Tensor:
        """(B,) bool: does :meth:`ik` (tool down, default seed) put the tip within ``tol`` m of
        the target with the tool within ``axis_tol`` rad of straight down, inside the limits."""
        _, pos_err, axis_err = self.ik(target_pos, side, chest=chest, return_error=True)
        return (pos_err < tol) & (axis_err < axis_tol)

    def hand_yaw(self, qpos_arm: TensorLike, side: str, chest: TensorLike = 0.0) -> torch.Tensor:
        """Heading (B,) of the tool frame's +y axis about world z (the ``yaw`` of :meth:`ik`)."""
        m = self.fk(qpos_arm, side, chest).to(torch.float64)
        y = m[:, :3, 1]
        return torch.atan2(-y[:, 0], y[:, 1])
