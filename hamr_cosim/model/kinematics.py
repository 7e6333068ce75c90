"""Symbolic (CasADi) kinematics of HAMR-VI, generated from the robot description.

Generalized coordinates q (38): chassis x, y, z (mm), roll, pitch, yaw (rad, R = Rz Ry Rx), then per
leg (FL, RL, FR, RR) the 8 coordinates of the sidecar's legs.coordinate_order: two actuator tip
deflections (prismatic, mm) and six flexure angles (pseudo-rigid-body pin joints, rad).

The leg links are first placed in the chassis frame (they depend on the leg coordinates only),
then in the world by the chassis pose.  The loop-closure constraints c(q) therefore depend on the
leg coordinates alone, which the consistent-configuration solver exploits.
"""

from __future__ import annotations

from functools import cached_property

import casadi as ca
import numpy as np

from hamr_cosim.model.description import RobotDescription


def _skew(a) -> ca.SX:
    return ca.vertcat(
        ca.horzcat(0, -a[2], a[1]),
        ca.horzcat(a[2], 0, -a[0]),
        ca.horzcat(-a[1], a[0], 0),
    )


def axis_rotation(axis: np.ndarray, angle) -> ca.SX:
    """Rotation by `angle` about the unit `axis` (Rodrigues)."""
    k = ca.DM(_skew(ca.DM(axis)))
    return ca.DM.eye(3) + ca.sin(angle) * k + (1 - ca.cos(angle)) * (k @ k)


def rpy_rotation(roll, pitch, yaw) -> ca.SX:
    """R = Rz(yaw) Ry(pitch) Rx(roll): the chassis orientation convention (URDF rpy)."""
    return (
        axis_rotation(np.array([0.0, 0.0, 1.0]), yaw)
        @ axis_rotation(np.array([0.0, 1.0, 0.0]), pitch)
        @ axis_rotation(np.array([1.0, 0.0, 0.0]), roll)
    )


class Kinematics:
    """Forward kinematics, loop constraints, feet and leg maps as CasADi expressions and Functions."""

    def __init__(self, description: RobotDescription):
        self.description = d = description
        self.n_q = d.n_q
        self.q = ca.SX.sym("q", self.n_q)
        self.qd = ca.SX.sym("qd", self.n_q)
        q, qd = self.q, self.qd

        # chassis pose and angular velocity (world frame) of the ZYX Euler angles
        roll, pitch, yaw = q[3], q[4], q[5]
        self.base_rotation = rpy_rotation(roll, pitch, yaw)
        self.base_position = q[0:3]
        rz = axis_rotation(np.array([0.0, 0.0, 1.0]), yaw)
        ry = axis_rotation(np.array([0.0, 1.0, 0.0]), pitch)
        self.base_angular_velocity = (
            ca.vertcat(0, 0, qd[5]) + rz @ ca.vertcat(0, qd[4], 0) + rz @ ry @ ca.vertcat(qd[3], 0, 0)
        )

        # link frames in the chassis frame, and link angular velocities (chassis frame)
        self.relative_pose: dict[str, tuple[ca.SX, ca.SX]] = {d.base_link: (ca.SX.eye(3), ca.SX.zeros(3))}
        self.relative_angular_velocity: dict[str, ca.SX] = {d.base_link: ca.SX.zeros(3)}
        children: dict[str, list] = {}
        for joint in d.joints.values():
            children.setdefault(joint.parent, []).append(joint)
        stack = [d.base_link]
        while stack:
            parent = stack.pop()
            r_parent, p_parent = self.relative_pose[parent]
            for joint in children.get(parent, []):
                i = d.index[joint.name]
                r_joint = r_parent @ ca.DM(joint.origin[:3, :3])
                p_joint = p_parent + r_parent @ ca.DM(joint.origin[:3, 3])
                axis_chassis = r_joint @ ca.DM(joint.axis)
                if joint.kind == "revolute":
                    r_child = r_joint @ axis_rotation(joint.axis, q[i])
                    p_child = p_joint
                    omega = self.relative_angular_velocity[parent] + axis_chassis * qd[i]
                else:
                    r_child = r_joint
                    p_child = p_joint + axis_chassis * q[i]
                    omega = self.relative_angular_velocity[parent]
                self.relative_pose[joint.child] = (r_child, p_child)
                self.relative_angular_velocity[joint.child] = omega
                stack.append(joint.child)
        if set(self.relative_pose) != set(d.links):
            raise ValueError(f"{d.urdf_path}: links {set(d.links) - set(self.relative_pose)} are not reachable from the base")

        self._zero_pose = ca.Function(
            "zero_pose", [self.q], [ca.vertcat(*[ca.vec(ca.horzcat(*self.relative_pose[n])) for n in d.links])]
        )

    # ----- frames -----
    def world_pose(self, link: str) -> tuple[ca.SX, ca.SX]:
        r_rel, p_rel = self.relative_pose[link]
        return self.base_rotation @ r_rel, self.base_position + self.base_rotation @ p_rel

    def world_angular_velocity(self, link: str) -> ca.SX:
        return self.base_angular_velocity + self.base_rotation @ self.relative_angular_velocity[link]

    @cached_property
    def zero_configuration_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Each link's (R, p) in the chassis frame at q = 0."""
        flat = np.asarray(self._zero_pose(np.zeros(self.n_q))).ravel()
        poses = {}
        for k, name in enumerate(self.description.links):
            block = flat[12 * k: 12 * (k + 1)].reshape(4, 3).T  # columns: R (3) then p
            poses[name] = (block[:, :3], block[:, 3])
        return poses

    def point_in_link(self, link: str, point_chassis_zero: np.ndarray) -> np.ndarray:
        """Express a point given in the chassis frame at q = 0 in `link`'s frame."""
        r0, p0 = self.zero_configuration_poses[link]
        return r0.T @ (np.asarray(point_chassis_zero) - p0)

    # ----- loop-closure constraints -----
    @cached_property
    def constraints(self) -> ca.SX:
        """c(q): 6 rows per leg; link a's loop point minus link b's, in link b's frame."""
        rows = []
        for loop in self.description.loop_joints:
            ra, pa = self.relative_pose[loop.link_a]
            rb, pb = self.relative_pose[loop.link_b]
            point_a = pa + ra @ ca.DM(self.point_in_link(loop.link_a, loop.point_chassis))
            point_b = pb + rb @ ca.DM(self.point_in_link(loop.link_b, loop.point_chassis))
            gap = rb.T @ (point_a - point_b)
            rows += [gap[r] for r in loop.rows]
        return ca.vertcat(*rows)

    @property
    def n_constraints(self) -> int:
        return self.constraints.numel()

    # ----- feet and legs -----
    def foot_point(self, leg: str) -> np.ndarray:
        """The leg's contact point in its foot link's frame (mm; the sidecar's point, mirrored)."""
        return self.description.mirror(leg) * self.description.sidecar.legs.foot_point.array()

    def foot_link(self, leg: str) -> str:
        """The name of the leg's foot link."""
        return f"{leg}_{self.description.sidecar.legs.foot_link}"

    @cached_property
    def feet_relative(self) -> ca.SX:
        """Foot points in the chassis frame, 3 x 4 (legs in order)."""
        cols = []
        for leg in self.description.leg_names:
            r, p = self.relative_pose[self.foot_link(leg)]
            cols.append(p + r @ ca.DM(self.foot_point(leg)))
        return ca.horzcat(*cols)

    @cached_property
    def feet_world(self) -> ca.SX:
        return self.base_position + self.base_rotation @ self.feet_relative

    @cached_property
    def markers_world(self) -> ca.SX:
        """The motion-capture marker of each leg (`[legs] marker_point` in the foot link, mirrored
        per leg), world frame, 3 x 4: the point whose motion the paper's slip (eq. 23) measured."""
        marker = self.description.sidecar.legs.marker_point.array()
        cols = []
        for leg in self.description.leg_names:
            r, p = self.relative_pose[self.foot_link(leg)]
            cols.append(p + r @ ca.DM(self.description.mirror(leg) * marker))
        return self.base_position + self.base_rotation @ ca.horzcat(*cols)

    @cached_property
    def neutral_feet(self) -> np.ndarray:
        """Foot points in the chassis frame at q = 0, 3 x 4."""
        return np.asarray(ca.Function("f", [self.q], [self.feet_relative])(np.zeros(self.n_q)))

    @cached_property
    def leg_position(self) -> ca.SX:
        """Leg positions (paper's leg x/y/z): foot in the chassis frame relative to its q = 0 place, 3 x 4."""
        return self.feet_relative - ca.DM(self.neutral_feet)

    @cached_property
    def contact_distance(self) -> ca.SX:
        """phi(q): signed height of each foot above the ground (world z = 0), 4."""
        return self.feet_world[2, :].T

    @cached_property
    def tangential_jacobian(self) -> ca.SX:
        """D(q): Jacobian of each foot's world x and y, rows (foot0 x, foot0 y, foot1 x, ...), 8 x 38."""
        rows = []
        for k in range(len(self.description.leg_names)):
            rows += [self.feet_world[0, k], self.feet_world[1, k]]
        return ca.jacobian(ca.vertcat(*rows), self.q)

    def leg_indices(self, leg: str) -> tuple[list[int], list[int]]:
        """Indices in q of a leg's independent (actuator) and dependent (flexure) coordinates."""
        d = self.description
        ind = [d.index[f"{leg}_{s}"] for s in d.sidecar.legs.independent]
        dep = [d.index[f"{leg}_{s}"] for s in d.sidecar.legs.dependent]
        return ind, dep

    def constraint_rows(self, leg: str) -> list[int]:
        """Rows of c(q) that close `leg`'s loops."""
        rows, start = [], 0
        for loop in self.description.loop_joints:
            if loop.name.startswith(f"{leg}_"):
                rows += list(range(start, start + len(loop.rows)))
            start += len(loop.rows)
        return rows

    @cached_property
    def leg_velocity_maps(self) -> list[ca.SX]:
        """H of paper eq. 19 per leg (3 x 2): leg velocity per actuator (swing, lift) velocity on c(q) = 0."""
        c = self.constraints
        maps = []
        for k, leg in enumerate(self.description.leg_names):
            ind, dep = self.leg_indices(leg)
            f = self.leg_position[:, k]
            q_i, q_d = self.q[ind], self.q[dep]
            rows = self.constraint_rows(leg)
            dc_dqd = ca.jacobian(c[rows], q_d)
            dc_dqi = ca.jacobian(c[rows], q_i)
            maps.append(ca.jacobian(f, q_i) - ca.jacobian(f, q_d) @ ca.solve(dc_dqd, dc_dqi))
        return maps

    @cached_property
    def com(self) -> ca.SX:
        total = ca.SX.zeros(3)
        for name, link in self.description.links.items():
            r, p = self.world_pose(name)
            total += link.mass * (p + r @ ca.DM(link.com))
        return total / self.description.total_mass

    # ----- compiled functions -----
    @cached_property
    def functions(self) -> dict[str, ca.Function]:
        q = self.q
        leg_maps = ca.vertcat(*self.leg_velocity_maps)
        return {
            "c": ca.Function("c", [q], [self.constraints], ["q"], ["c"]),
            "C": ca.Function("C", [q], [ca.jacobian(self.constraints, q)], ["q"], ["C"]),
            "feet": ca.Function("feet", [q], [self.feet_world], ["q"], ["feet"]),
            "markers": ca.Function("markers", [q], [self.markers_world], ["q"], ["markers"]),
            "phi": ca.Function("phi", [q], [self.contact_distance], ["q"], ["phi"]),
            "N": ca.Function("N", [q], [ca.jacobian(self.contact_distance, q)], ["q"], ["N"]),
            "D": ca.Function("D", [q], [self.tangential_jacobian], ["q"], ["D"]),
            "leg_position": ca.Function("leg_position", [q], [self.leg_position], ["q"], ["leg"]),
            "H": ca.Function("H", [q], [leg_maps], ["q"], ["H"]),
            "com": ca.Function("com", [q], [self.com], ["q"], ["com"]),
        }
