"""Write hamr_vi.urdf from the published HAMR-VI figures.

The URDF is the robot description every other part reads (the symbolic model, the FMUs, the 3-D
view); this script is how it was written, kept so that a corrected figure is changed in one place
and the four legs stay exact mirror images.  Run it from the repository root:

    .venv/bin/python mechanical/hamr_vi/make_urdf.py

Figures are those of shared/reference/hamr_parameters.md (source keys as there: [U] the
HAMR_scaledV2 URDF, [UT] its TYM variant, [P] the paper).  Units are the model's mm, g, ms
(inertia g*mm^2), NOT the SI units URDF nominally uses: the original HAMR URDF is scaled the same
way.  The front-left leg is given; the other legs are mirrored with the factors of the sidecar
hamr_vi.toml ([legs] mirror), and the rear legs take their own lift-chain figures.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

HERE = Path(__file__).resolve().parent
FLEXURE_LIMIT = math.pi / 4  # [UT] and the paper's NLP bounds (the variant used in experiments)
ACTUATOR_LIMIT = 0.3  # mm, [U] prismatic limits
ACTUATOR_EFFORT = 0.324  # N, blocked force K*delta_f of the swing bender (parameter sheet, DERIVED)

# Chassis inertial, [U].
CHASSIS = dict(
    mass=1.2066,
    com=(0.0, 0.0, -0.3797),
    inertia=(49.0722, 68.1039, 99.7537, 8.7e-4, 0.2372, -0.0032),  # ixx iyy izz ixy ixz iyz
    source="[U] chassis link",
)


def _rod(mass: float, length: float, axis: int) -> tuple[float, ...]:
    """Inertia of a slender rod (m L^2 / 12 about the two transverse axes) along `axis`."""
    transverse = mass * length**2 / 12.0
    diag = [transverse] * 3
    diag[axis] = transverse * 1e-2
    return (*diag, 0.0, 0.0, 0.0)


# Front-left leg links: mass (g), COM in the link frame (mm), inertia (g*mm^2: ixx iyy izz ixy ixz iyz).
FL_LINKS = {
    "S1": dict(mass=8.985e-4, com=(0.0, 0.0, 0.0), inertia=(4.05e-4, 1.86e-4, 2.28e-4, 0, 0, 0), source="[U] FLS1"),
    "S2": dict(mass=7.265e-3, com=(0.0, 3.818, 1.395), inertia=(3.89e-2, 8.90e-3, 3.01e-2, 0, 0, 0), source="[U] FLS2"),
    "S3": dict(mass=3.889e-3, com=(0.703, -0.086, 0.102), inertia=(2.62e-3, 4.78e-3, 3.19e-3, 0, 0, 0), source="[U] FLS3"),
    "S4": dict(mass=1.4269e-2, com=(1.461, 1.837, 3.088), inertia=(0.121, 0.084, 0.099, 0, 0, 0), source="[U] FLS4"),
    "L1": dict(
        mass=4.517e-3,
        com=(-0.210, 2.551, -0.057),
        inertia=_rod(4.517e-3, 4.57, axis=1),
        source="[U] FLL1 mass and COM; inertia estimate: slender rod along y of the 4.57 mm link length",
    ),
    "L2": dict(
        mass=1.621e-3,
        com=(0.0, 0.959, 0.0),
        inertia=_rod(1.621e-3, 1.945, axis=1),
        source="[U] FLL2 mass and COM; inertia estimate: slender rod along y of the 1.945 mm link length",
    ),
    "L3": dict(
        mass=4.231e-3,
        com=(0.117, -0.072, -0.565),
        inertia=_rod(4.231e-3, 2.3, axis=2),
        source="[U] FLL3 mass and COM; inertia estimate: slender rod along z of about 2.3 mm",
    ),
    "L4": dict(
        mass=3.0948e-2,
        com=(-1.089, 3.221, -3.592),
        inertia=(0.454, 0.326, 0.343, 0.072, -0.039, -0.145),
        source="[U] FLL4 (leg link)",
    ),
}

# Rear-leg figures that are not mirror images of the front ones, given as the rear-LEFT values ([U]).
RL_LINK_OVERRIDES = {
    "L1": dict(
        mass=3.436e-3,
        com=(0.276, 1.552, 0.013),
        inertia=_rod(3.436e-3, 2.93, axis=1),
        source="[U] RLL1 mass and COM; inertia estimate: slender rod along y of the 2.93 mm link length",
    ),
}

# Front-left joints: name suffix, parent, child, type, origin in parent (mm), axis, source.
FL_JOINTS = [
    ("qsact", "chassis", "S1", "prismatic", (13.2847, 1.4567, -0.4783), (0, 1, 0), "[U] FLqsact swing actuator output"),
    ("qs1", "S1", "S2", "revolute", (0.0, 0.7712, 0.1265), (0, 0, 1), "[U] FLqs1"),
    ("qs2", "S2", "S3", "revolute", (0.0, 7.4421, 2.0618), (0, 0, 1), "[U] FLqs2"),
    ("qfb1", "S3", "S4", "revolute", (1.5224, 0.12, -1.25), (1, 0, 0), "[U] FLqfb1"),
    ("qlact", "chassis", "L1", "prismatic", (10.5047, 3.1518, -0.5017), (0, 1, 0), "[U] FLqlact lift actuator output"),
    ("ql1", "L1", "L2", "revolute", (0.0, 4.5732, 0.3817), (1, 0, 0), "[U] FLql1"),
    ("ql2", "L2", "L3", "revolute", (0.0, 1.945, 0.0), (1, 0, 0), "[U] FLql2"),
    ("qfb3", "L3", "L4", "revolute", (2.25, 0.12, -1.07), (0, 0, 1), "[U] FLqfb3"),
]
RL_JOINT_ORIGIN_OVERRIDES = {
    "qlact": ((-10.5047, 4.7918, -0.5017), "[U] RLqlact lift actuator output"),
    "ql1": ((0.0, 2.9332, 0.3817), "[U] RLql1 (rear lift chain is shorter)"),
}


def mirror_polar(vector, mirror):
    """Mirror a position or a prismatic axis (a polar vector)."""
    return tuple(float(m * v) for m, v in zip(mirror, vector))


def mirror_axial(vector, mirror):
    """Mirror a rotation axis (an axial vector): det(M) M a, so a mirrored leg's joint angles equal
    the front-left leg's for the mirror-image pose."""
    det = float(np.prod(mirror))
    return tuple(float(det * m * v) + 0.0 for m, v in zip(mirror, vector))


def mirror_inertia(inertia, mirror):
    ixx, iyy, izz, ixy, ixz, iyz = inertia
    mx, my, mz = mirror
    return (ixx, iyy, izz, mx * my * ixy, mx * mz * ixz, my * mz * iyz)


def _fmt(values) -> str:
    return " ".join(f"{v:.10g}" for v in values)


def _inertial_xml(link: dict) -> list[str]:
    ixx, iyy, izz, ixy, ixz, iyz = link["inertia"]
    return [
        f"    <!-- {link['source']} -->",
        "    <inertial>",
        f'      <origin xyz="{_fmt(link["com"])}" rpy="0 0 0"/>',
        f'      <mass value="{link["mass"]:.10g}"/>',
        f'      <inertia ixx="{ixx:.10g}" iyy="{iyy:.10g}" izz="{izz:.10g}" ixy="{ixy:.10g}" ixz="{ixz:.10g}" iyz="{iyz:.10g}"/>',
        "    </inertial>",
    ]


# Visual geometry (the 3-D view only; no mass or collision meaning): every leg link is drawn as a thin
# rod from its frame origin to each point it connects to (its child joints' origins, its loop points,
# the foot). Colours: swing chain blue, lift chain orange, the leg link (S4/L4) dark grey.
ROD_RADIUS = {"S1": 0.25, "S2": 0.3, "S3": 0.25, "S4": 0.35, "L1": 0.3, "L2": 0.25, "L3": 0.25, "L4": 0.35}
LINK_MATERIAL = {"S1": "swing", "S2": "swing", "S3": "swing", "S4": "leg", "L1": "lift", "L2": "lift", "L3": "lift", "L4": "leg"}


def rod_targets(sidecar: dict, joints: dict) -> dict[str, list[tuple[float, float, float]]]:
    """Per front-left link (suffix), the points its rods reach, in the link frame. Link frames are
    not rotated at q = 0 (every joint origin has rpy 0), so a link's frame origin in the chassis
    frame is the sum of the joint origins along its chain."""
    origin = {"chassis": np.zeros(3)}
    pending = dict(joints)
    while pending:
        for name, (parent, child, _kind, joint_origin, _axis, _src) in list(pending.items()):
            if parent in origin:
                origin[child] = origin[parent] + np.asarray(joint_origin, float)
                del pending[name]
    targets: dict[str, list] = {child: [] for _, child, *_ in joints.values()}
    for parent, child, _kind, joint_origin, _axis, _src in joints.values():
        if parent != "chassis":
            targets[parent].append(tuple(joint_origin))
    for loop in sidecar["loop_joint"]:
        point = np.asarray(loop["point"]["value"], float)
        for link in (loop["link_a"], loop["link_b"]):
            if link != "chassis":
                targets[link].append(tuple(point - origin[link]))
    targets[sidecar["legs"]["foot_link"]].append(tuple(sidecar["legs"]["foot_point"]["value"]))
    return targets


def _rod_xml(target, radius: float, material: str) -> list[str]:
    """A cylinder from the link origin to `target` (URDF cylinders lie along their z axis)."""
    d = np.asarray(target, float)
    length = float(np.linalg.norm(d))
    if length < 1e-9:
        return []
    pitch = math.atan2(math.hypot(d[0], d[1]), d[2])
    yaw = math.atan2(d[1], d[0])
    return [
        "    <visual>",
        f'      <origin xyz="{_fmt(d / 2)}" rpy="0 {pitch:.10g} {yaw:.10g}"/>',
        f'      <geometry><cylinder radius="{radius:.10g}" length="{length:.10g}"/></geometry>',
        f'      <material name="{material}"/>',
        "    </visual>",
    ]


def build_urdf(sidecar: dict) -> str:
    legs = sidecar["legs"]
    lines = [
        '<?xml version="1.0"?>',
        "<!-- HAMR-VI quadrupedal microrobot. GENERATED by mechanical/hamr_vi/make_urdf.py: edit that, not this.",
        "     UNITS: mm, g, ms (inertia g*mm^2, effort N), not SI; the original HAMR URDF is scaled the same way.",
        "     Tree only: the 12 kinematic loop joints, flexure springs/dampers and the actuator model are in",
        "     hamr_vi.toml. The chassis is a floating base (no joint to the world). -->",
        '<robot name="hamr_vi">',
        '  <material name="carbon"><color rgba="0.15 0.15 0.15 1"/></material>',
        '  <material name="swing"><color rgba="0.2 0.45 0.85 1"/></material>',
        '  <material name="lift"><color rgba="0.95 0.55 0.1 1"/></material>',
        '  <material name="leg"><color rgba="0.3 0.3 0.3 1"/></material>',
        '  <link name="chassis">',
        *_inertial_xml(CHASSIS),
        "    <visual>",
        '      <origin xyz="0 0 0" rpy="0 0 0"/>',
        '      <geometry><box size="45.1 19.6 1.5"/></geometry>',
        '      <material name="carbon"/>',
        "    </visual>",
        "  </link>",
    ]
    for leg in legs["order"]:
        mirror = legs["mirror"][leg]
        rear = mirror[0] < 0
        links = {**FL_LINKS}
        joints = {name: (parent, child, kind, origin, axis, src) for name, parent, child, kind, origin, axis, src in FL_JOINTS}
        if rear:
            # rear-left figures are rear-left values: bring them to front-left form before mirroring
            to_front = (-1, 1, 1)
            for name, link in RL_LINK_OVERRIDES.items():
                links[name] = {**link, "com": mirror_polar(link["com"], to_front),
                               "inertia": mirror_inertia(link["inertia"], to_front)}
            for name, (origin, src) in RL_JOINT_ORIGIN_OVERRIDES.items():
                parent, child, kind, _, axis, _ = joints[name]
                joints[name] = (parent, child, kind, mirror_polar(origin, to_front), axis, src)
        lines.append(f"  <!-- ===== leg {leg}: front-left figures mirrored by {mirror} ===== -->")
        targets = rod_targets(sidecar, {k: v for k, v in joints.items()})
        for name, link in links.items():
            mirrored = {**link, "com": mirror_polar(link["com"], mirror), "inertia": mirror_inertia(link["inertia"], mirror)}
            lines.append(f'  <link name="{leg}_{name}">')
            lines.extend(_inertial_xml(mirrored))
            for target in targets[name]:
                lines.extend(_rod_xml(mirror_polar(target, mirror), ROD_RADIUS[name], LINK_MATERIAL[name]))
            if name == sidecar["legs"]["foot_link"]:
                foot = mirror_polar(sidecar["legs"]["foot_point"]["value"], mirror)
                lines += [
                    "    <visual>",
                    f'      <origin xyz="{_fmt(foot)}" rpy="0 0 0"/>',
                    '      <geometry><sphere radius="0.4"/></geometry>',
                    '      <material name="carbon"/>',
                    "    </visual>",
                ]
            lines.append("  </link>")
        for name, (parent, child, kind, origin, axis, src) in joints.items():
            parent_name = parent if parent == "chassis" else f"{leg}_{parent}"
            if kind == "prismatic":
                axis_m, limit, effort = mirror_polar(axis, mirror), ACTUATOR_LIMIT, ACTUATOR_EFFORT
            else:
                axis_m, limit, effort = mirror_axial(axis, mirror), FLEXURE_LIMIT, 0.0
            lines += [
                f"  <!-- {src} -->",
                f'  <joint name="{leg}_{name}" type="{kind}">',
                f'    <parent link="{parent_name}"/>',
                f'    <child link="{leg}_{child}"/>',
                f'    <origin xyz="{_fmt(mirror_polar(origin, mirror))}" rpy="0 0 0"/>',
                f'    <axis xyz="{_fmt(axis_m)}"/>',
                f'    <limit lower="{-limit:.10g}" upper="{limit:.10g}" effort="{effort:.10g}" velocity="1000"/>',
                "  </joint>",
            ]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> int:
    from hamr_cosim.model.description import read_sidecar

    # the checked sidecar, in the model's units (mm) whatever units the file is written in
    sidecar = read_sidecar(HERE / "hamr_vi.toml").model_dump()
    out = Path(argv[1]) if len(argv) > 1 else HERE / sidecar["model"]["urdf"]
    out.write_text(build_urdf(sidecar))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
