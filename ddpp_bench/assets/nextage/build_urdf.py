#!/usr/bin/env python3
"""Generate ``nextage.urdf`` (a primitive-only NEXTAGE OPEN model) from the two CSVs next to it.

    python ddpp_bench/assets/nextage/build_urdf.py            # writes ddpp_bench/assets/nextage/nextage.urdf
    python ddpp_bench/assets/nextage/build_urdf.py --check    # exit 1 if the committed URDF is stale

Source data (public NEXTAGE OPEN facts, docs/robot.md):
  * ``nextage_joints.csv``: every joint of the vendor URDF with its exact origin, axis,
    limits, velocity and effort, plus the camera frames.
  * ``nextage_links.csv``: mass / CoM / inertia from the vendor URDF and box/cylinder
    approximations measured from the vendor meshes (``approx_*`` columns).

What this model is:
  * 15 revolute joints exactly as in the CSV (origins, axes, limits, velocity, effort),
    ``<dynamics damping="0.2" friction="0"/>`` as in the vendor URDF.
  * Root link ``WAIST`` (the waist-yaw axis; the world->WAIST 0.97 m offset is NOT in the
    URDF: the ManiSkill agent fixes the root there).
  * Visual AND collision geometry are the same primitives from ``approx_*`` (no vendor meshes:
    their licence forbids redistribution of derived works).
  * The chuck hand is drawn as boxes on ``*ARM_JOINT5_Link``: flange cylinder, tool changer,
    chuck body and two finger blocks that end at the chuck tip, x = -0.199. The tool axis is
    -x of ``*ARM_JOINT5_Link``.
  * ``LARM_tool_tip`` / ``RARM_tool_tip``: fixed, geometry-less frames at (-0.199, 0, 0) of
    ``*ARM_JOINT5_Link`` (on the wrist-roll axis, so wrist roll J5 only spins the hand about
    the tool axis), same orientation as the JOINT5 link (tool axis = -x).
  * ``CAMERA_HEAD_L_mount`` / ``CAMERA_HEAD_R_mount``: fixed, geometry-less frames on
    ``HEAD_JOINT1_Link`` at the vendor model's (main.wrl) head VisionSensor poses, converted
    from the CSV's ROS optical axes to SAPIEN camera axes (x = viewing direction, y left,
    z up). The Gazebo xacro camera links (``CAMERA_HEAD_*_Link``, "NOT precisely adjusted")
    and the hand cameras are not modelled.
"""

import csv
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

import numpy as np

HERE = Path(__file__).resolve().parent
JOINTS_CSV = HERE / "nextage_joints.csv"
LINKS_CSV = HERE / "nextage_links.csv"
URDF_OUT = HERE / "nextage.urdf"

ROBOT_NAME = "nextage"
TOOL_TIP_X = -0.199  # chuck-hand tip along x of *ARM_JOINT5_Link (tool axis is -x)
JOINT_DAMPING = 0.2  # vendor URDF: every joint has damping 0.2, friction 0
JOINT_FRICTION = 0.0
FRAME_MASS = 1e-3  # geometry-less fixed frames get a token mass so PhysX accepts them
FRAME_INERTIA = 1e-7

# Neutral colours (the real robot is white / light grey). No reds or greens: the cloth task's
# reward counts red pixels in the head-camera image.
COLOURS = {
    "white": (0.92, 0.92, 0.90, 1.0),
    "lightgrey": (0.74, 0.75, 0.76, 1.0),
    "grey": (0.52, 0.53, 0.55, 1.0),
    "dark": (0.22, 0.22, 0.24, 1.0),
}
LINK_COLOURS = {
    "WAIST": ["grey", "grey", "lightgrey"],
    "CHEST_JOINT0_Link": ["white"],
    "HEAD_JOINT0_Link": ["lightgrey"],
    "HEAD_JOINT1_Link": ["white"],
}
ARM_COLOURS = {
    "JOINT0": ["lightgrey"],
    "JOINT1": ["white"],
    "JOINT2": ["white"],
    "JOINT3": ["white"],
    "JOINT4": ["lightgrey"],
    "JOINT5": ["lightgrey", "grey", "dark"],
}

# The chuck-hand AABB from the CSV (0.134 x 0.110 x 0.088 at (-0.132, 0, -0.009), x from -0.199
# to -0.065) is split into a body block and two finger blocks ending at the tip.
CHUCK_FINGER_LEN = 0.039  # fingers span x -0.199 .. -0.160
CHUCK_FINGER_WIDTH = 0.020  # along y; the outer faces stay at the AABB's y = +-0.055
CHUCK_FINGER_THICK = 0.040  # along z, centred on the chuck's z centre


def _floats(s: str) -> list[float]:
    return [float(v) for v in s.split()]


def read_joints() -> list[dict]:
    with open(JOINTS_CSV, newline="") as f:
        return list(csv.DictReader(f))


def read_links() -> dict[str, dict]:
    with open(LINKS_CSV, newline="") as f:
        return {row["link"]: row for row in csv.DictReader(f)}


# ---------------------------------------------------------------------------------------- #
# rotations (URDF rpy = fixed-axis roll about x, then pitch about y, then yaw about z)
# ---------------------------------------------------------------------------------------- #
def rpy_to_matrix(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def matrix_to_rpy(m: np.ndarray) -> tuple[float, float, float]:
    pitch = math.asin(max(-1.0, min(1.0, -m[2, 0])))
    roll = math.atan2(m[2, 1], m[2, 2])
    yaw = math.atan2(m[1, 0], m[0, 0])
    return roll, pitch, yaw


# optical (x right, y down, z view) -> SAPIEN camera (x view, y left, z up):
# columns are the camera axes written in the optical frame.
OPTICAL_TO_CAMERA = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def optical_rpy_to_camera_rpy(rpy_opt: list[float]) -> tuple[float, float, float]:
    return matrix_to_rpy(rpy_to_matrix(*rpy_opt) @ OPTICAL_TO_CAMERA)


# ---------------------------------------------------------------------------------------- #
# geometry
# ---------------------------------------------------------------------------------------- #
def _fmt(vals) -> str:
    out = []
    for v in vals:
        v = float(v)
        s = f"{v:.10g}"
        out.append("0" if float(s) == 0.0 else s)
    return " ".join(out)


def primitives_for(link: str, row: dict) -> list[dict]:
    """[{kind: box|cylinder, size: [...], xyz: [...], rpy: [...], colour: name}] for one link."""
    kinds = row["approx_primitive"].split(";") if row["approx_primitive"] else []
    if not kinds or kinds == ["none"]:
        return []
    sizes = [_floats(s) for s in row["approx_size_m"].split(";")]
    centres = [_floats(s) for s in row["approx_center_xyz"].split(";")]
    assert len(kinds) == len(sizes) == len(centres), link
    if link in LINK_COLOURS:
        colours = LINK_COLOURS[link]
    else:
        colours = ARM_COLOURS[link.split("_", 1)[1].replace("_Link", "")]
    prims = []
    for kind, size, centre, colour in zip(kinds, sizes, centres, colours):
        if kind == "box":
            prims.append(dict(kind="box", size=size, xyz=centre, rpy=[0, 0, 0], colour=colour))
        elif kind in ("cylinder_z", "cylinder_x"):
            radius, length = size
            rpy = [0, 0, 0] if kind == "cylinder_z" else [0, math.pi / 2, 0]
            prims.append(dict(kind="cylinder", size=[radius, length], xyz=centre, rpy=rpy, colour=colour))
        else:
            raise ValueError(f"{link}: unknown primitive {kind}")
    if link.endswith("ARM_JOINT5_Link"):
        prims = _split_chuck(prims)
    return prims


def _split_chuck(prims: list[dict]) -> list[dict]:
    chuck = prims[-1]
    (sx, sy, sz), (cx, cy, cz) = chuck["size"], chuck["xyz"]
    x_tip, x_base = cx - sx / 2, cx + sx / 2
    assert abs(x_tip - TOOL_TIP_X) < 1e-6, (x_tip, TOOL_TIP_X)
    x_split = x_tip + CHUCK_FINGER_LEN
    body = dict(chuck, size=[x_base - x_split, sy, sz], xyz=[(x_base + x_split) / 2, cy, cz])
    fingers = []
    for side in (+1, -1):
        yc = cy + side * (sy / 2 - CHUCK_FINGER_WIDTH / 2)
        fingers.append(
            dict(chuck, size=[CHUCK_FINGER_LEN, CHUCK_FINGER_WIDTH, CHUCK_FINGER_THICK], xyz=[(x_tip + x_split) / 2, yc, cz])
        )
    return prims[:-1] + [body] + fingers


def _geometry_xml(p: dict) -> str:
    if p["kind"] == "box":
        return f'<box size="{_fmt(p["size"])}"/>'
    return f'<cylinder radius="{_fmt([p["size"][0]])}" length="{_fmt([p["size"][1]])}"/>'


def link_xml(name: str, row: dict | None, prims: list[dict]) -> str:
    lines = [f'  <link name="{name}">']
    if row is not None and float(row["mass"]) > 0 and row["inertia_ixx_ixy_ixz_iyy_iyz_izz"]:
        ixx, ixy, ixz, iyy, iyz, izz = _floats(row["inertia_ixx_ixy_ixz_iyy_iyz_izz"])
        com = _floats(row["inertia_origin_xyz"]) if row["inertia_origin_xyz"] else [0, 0, 0]
        mass = float(row["mass"])
    else:  # geometry-less frame
        com, mass = [0, 0, 0], FRAME_MASS
        ixx = iyy = izz = FRAME_INERTIA
        ixy = ixz = iyz = 0.0
    lines += [
        "    <inertial>",
        f'      <origin xyz="{_fmt(com)}" rpy="0 0 0"/>',
        f'      <mass value="{_fmt([mass])}"/>',
        f'      <inertia ixx="{_fmt([ixx])}" ixy="{_fmt([ixy])}" ixz="{_fmt([ixz])}" '
        f'iyy="{_fmt([iyy])}" iyz="{_fmt([iyz])}" izz="{_fmt([izz])}"/>',
        "    </inertial>",
    ]
    for tag in ("visual", "collision"):
        for p in prims:
            lines.append(f"    <{tag}>")
            lines.append(f'      <origin xyz="{_fmt(p["xyz"])}" rpy="{_fmt(p["rpy"])}"/>')
            lines.append(f"      <geometry>{_geometry_xml(p)}</geometry>")
            if tag == "visual":
                rgba = _fmt(COLOURS[p["colour"]])
                lines.append(f'      <material name="nxo_{p["colour"]}"><color rgba="{rgba}"/></material>')
            lines.append(f"    </{tag}>")
    lines.append("  </link>")
    return "\n".join(lines)


def joint_xml(j: dict) -> str:
    jtype = j["type"]
    lines = [
        f'  <joint name="{j["joint"]}" type="{jtype}">',
        f'    <parent link="{j["parent_link"]}"/>',
        f'    <child link="{j["child_link"]}"/>',
        f'    <origin xyz="{j["origin_xyz"]}" rpy="{j["origin_rpy"]}"/>',
    ]
    if jtype == "revolute":
        lines += [
            f'    <axis xyz="{j["axis"]}"/>',
            f'    <limit lower="{j["lower_rad"]}" upper="{j["upper_rad"]}" '
            f'velocity="{j["velocity_limit"]}" effort="{j["effort_limit"]}"/>',
            f'    <dynamics damping="{JOINT_DAMPING}" friction="{JOINT_FRICTION}"/>',
        ]
    lines.append("  </joint>")
    return "\n".join(lines)


def build() -> str:
    joints = read_joints()
    links = read_links()
    by_name = {j["joint"]: j for j in joints}

    # kinematic joints: everything revolute in the CSV, in CSV order (the root WAIST row is
    # the world placement and belongs to the agent, not the URDF).
    revolute = [j for j in joints if j["type"] == "revolute"]
    assert len(revolute) == 15, len(revolute)

    extra_joints: list[dict] = []
    # head camera mounts from the vendor VisionSensor rows
    for side in ("L", "R"):
        src = by_name[f"CAMERA_HEAD_{side}_SENSOR"]
        rpy = optical_rpy_to_camera_rpy(_floats(src["origin_rpy"]))
        extra_joints.append(
            dict(
                joint=f"CAMERA_HEAD_{side}_mount_joint",
                type="fixed",
                parent_link=src["parent_link"],
                child_link=f"CAMERA_HEAD_{side}_mount",
                origin_xyz=src["origin_xyz"],
                origin_rpy=_fmt(rpy),
            )
        )
    for arm in ("LARM", "RARM"):
        extra_joints.append(
            dict(
                joint=f"{arm}_tool_tip_joint",
                type="fixed",
                parent_link=f"{arm}_JOINT5_Link",
                child_link=f"{arm}_tool_tip",
                origin_xyz=_fmt([TOOL_TIP_X, 0, 0]),
                origin_rpy="0 0 0",
            )
        )

    link_names = ["WAIST"] + [j["child_link"] for j in revolute]
    frame_names = [j["child_link"] for j in extra_joints]

    out = [
        '<?xml version="1.0"?>',
        "<!-- GENERATED by ddpp_bench/assets/nextage/build_urdf.py from nextage_joints.csv and nextage_links.csv.",
        "     Do not edit by hand. Primitive-only NEXTAGE OPEN model: kinematics, limits, masses and",
        "     inertias from the vendor URDF (BSD); box/cylinder geometry measured from the vendor",
        "     meshes, no vendor mesh or model file is reused. Root link WAIST (waist-yaw axis, 0.97 m",
        "     above the floor when placed by the ManiSkill agent). Tool axis: -x of *ARM_JOINT5_Link;",
        "     *ARM_tool_tip sits at the chuck-hand tip. CAMERA_HEAD_*_mount: x = view direction. -->",
        f'<robot name="{ROBOT_NAME}">',
    ]
    for name in link_names:
        row = links[name]
        out.append(link_xml(name, row, primitives_for(name, row)))
    for name in frame_names:
        out.append(link_xml(name, None, []))
    for j in revolute + extra_joints:
        out.append(joint_xml(j))
    out.append("</robot>")
    return "\n".join(out) + "\n"


@dataclass
class BuildUrdfConfig:
    check: bool = False
    """Fail if the URDF differs from a fresh build (write nothing)."""
    output: Annotated[Path, tyro.conf.arg(aliases=["-o"])] = URDF_OUT


def main(args: BuildUrdfConfig) -> int:
    text = build()
    if args.check:
        current = args.output.read_text() if args.output.exists() else ""
        if current != text:
            print(f"{args.output} is stale: run python {Path(__file__).name}", file=sys.stderr)
            return 1
        print(f"{args.output} is up to date")
        return 0
    args.output.write_text(text)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main(tyro.cli(BuildUrdfConfig, description=__doc__.splitlines()[0])))
