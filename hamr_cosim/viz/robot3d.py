"""The robot in 3-D: geometry from the URDF the model is built from, animated by the model's
forward kinematics.

Geometry: each URDF link's <visual> boxes, cylinders and spheres (parsed with yourdfpy) are logged
once, static, under `world/robot/<link>/...` in the link's own frame. Animation: every pose frame
logs one `Transform3D` per link (`world/robot/<link>`, the link's world pose), in columnar batches.
The hierarchy is flat (every link carries its world pose), because the joint values of a closed
loop come from the model, not from the URDF tree alone.

Joint values: the mechanics FMU outputs the chassis pose and the 8 actuator tip deflections; the
24 flexure angles follow from the loop closure (`Statics.consistent_configuration`, warm-started
from the previous frame). Without tip deflections the legs are drawn at their zero configuration.

Units: the 3-D view is in **mm** (the URDF's and the model's unit; the world frame is z-up).

The planned pose ("ghost", `world/plan/...`) is drawn translucent from a plan's knot
configurations q (NAME.plan.json of the planner) when one is given; otherwise only the planned feet
(from the controller's desired leg positions) are drawn as translucent points.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import rerun as rr
import yourdfpy

from hamr_cosim.model.description import DEFAULT_SIDECAR

GHOST_ALPHA = 70
GHOST_COLOUR = (60, 200, 120)


def quaternions_xyzw(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) in x, y, z, w order."""
    R = np.asarray(R, float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    w = np.sqrt(np.maximum(0.0, 1 + m00 + m11 + m22)) / 2
    x = np.sqrt(np.maximum(0.0, 1 + m00 - m11 - m22)) / 2
    y = np.sqrt(np.maximum(0.0, 1 - m00 + m11 - m22)) / 2
    z = np.sqrt(np.maximum(0.0, 1 - m00 - m11 + m22)) / 2
    x = np.copysign(x, R[..., 2, 1] - R[..., 1, 2])
    y = np.copysign(y, R[..., 0, 2] - R[..., 2, 0])
    z = np.copysign(z, R[..., 1, 0] - R[..., 0, 1])
    q = np.stack([x, y, z, w], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


@dataclass
class LinkVisuals:
    boxes: list  # (half_sizes, centre, quat, rgba)
    cylinders: list  # (length, radius, centre, quat, rgba)
    spheres: list  # (radius, centre, rgba)


def urdf_visuals(urdf_path: Path) -> dict[str, LinkVisuals]:
    """Per link, its visual geometry in the link frame (boxes, cylinders along their z axis, spheres)."""
    robot = yourdfpy.URDF.load(str(urdf_path), build_scene_graph=False, load_meshes=False)
    materials = {m.name: m for m in robot.robot.materials}
    out = {}
    for name, link in robot.link_map.items():
        lv = LinkVisuals([], [], [])
        for vis in link.visuals:
            origin = np.eye(4) if vis.origin is None else np.asarray(vis.origin)
            centre, quat = origin[:3, 3], quaternions_xyzw(origin[:3, :3])
            rgba = (0.5, 0.5, 0.5, 1.0)
            mat = vis.material
            if mat is not None:
                if mat.color is None and mat.name in materials:
                    mat = materials[mat.name]
                if mat.color is not None:
                    rgba = tuple(float(c) for c in mat.color.rgba)
            rgba8 = tuple(int(round(255 * c)) for c in rgba)
            g = vis.geometry
            if g.box is not None:
                lv.boxes.append((np.asarray(g.box.size, float) / 2, centre, quat, rgba8))
            elif g.cylinder is not None:
                lv.cylinders.append((float(g.cylinder.length), float(g.cylinder.radius), centre, quat, rgba8))
            elif g.sphere is not None:
                lv.spheres.append((float(g.sphere.radius), centre, rgba8))
        out[name] = lv
    return out


def log_link_geometry(rec: rr.RecordingStream, root: str, visuals: dict[str, LinkVisuals],
                      colour: tuple[int, int, int, int] | None = None) -> None:
    """Static geometry of every link under `root/<link>` (colour: override every visual's colour)."""
    for name, lv in visuals.items():
        base = f"{root}/{name}"
        if lv.boxes:
            rec.log(f"{base}/boxes", rr.Boxes3D(
                half_sizes=[b[0] for b in lv.boxes], centers=[b[1] for b in lv.boxes],
                quaternions=[rr.Quaternion(xyzw=b[2]) for b in lv.boxes],
                colors=[colour or b[3] for b in lv.boxes], fill_mode="solid"), static=True)
        if lv.cylinders:
            rec.log(f"{base}/rods", rr.Cylinders3D(
                lengths=[c[0] for c in lv.cylinders], radii=[c[1] for c in lv.cylinders],
                centers=[c[2] for c in lv.cylinders], quaternions=[rr.Quaternion(xyzw=c[3]) for c in lv.cylinders],
                colors=[colour or c[4] for c in lv.cylinders], fill_mode="solid"), static=True)
        if lv.spheres:
            rec.log(f"{base}/spheres", rr.Ellipsoids3D(
                half_sizes=[[s[0]] * 3 for s in lv.spheres], centers=[s[1] for s in lv.spheres],
                colors=[colour or s[2] for s in lv.spheres], fill_mode="solid"), static=True)


class RobotKinematics:
    """q (38) -> world pose of every link, and the loop-closed q from actuator deflections."""

    def __init__(self, sidecar: Path | str = DEFAULT_SIDECAR):
        from hamr_cosim.model import load_model

        self.model = load_model(sidecar)
        d = self.model.description
        self.urdf_path = Path(d.urdf_path)
        self.links = list(d.links)
        kin = self.model.kinematics
        cols = []
        for name in self.links:
            R, p = kin.world_pose(name)
            cols.append(ca.vertcat(ca.vec(R), p))  # R column-major (9), then p (3)
        self._fk = ca.Function("link_poses", [kin.q], [ca.horzcat(*cols)])
        self._feet = kin.functions["feet"]
        legs = d.leg_names
        self._foot_links = np.array([self.links.index(kin.foot_link(leg)) for leg in legs])
        self._foot_local = np.stack([kin.foot_point(leg) for leg in legs])  # (4, 3)
        self.n_q = kin.n_q
        self.neutral_feet = np.asarray(kin.neutral_feet)  # 3 x 4, chassis frame
        self.touchdown_z = float(self.model.statics.touchdown_configuration()[2])
        self.actuator_index = np.asarray(self.model.statics.actuator_index)
        self._guess: np.ndarray | None = None

    def configuration_from_legs(self, leg_x: np.ndarray, leg_z: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Loop-closed q whose leg positions (mm, body frame, PORTS.md legs order) are leg_x, leg_z:
        the 3-D legs when the actuator deflections were not recorded but the leg positions were."""
        from hamr_cosim.model.configuration import ConfigurationError

        guess = np.zeros(self.n_q) if self._guess is None else self._guess
        try:
            q = self.model.statics.configuration_from_legs(leg_x, leg_z, pose, guess=guess)
        except ConfigurationError:  # not reached (outside the workspace): keep the last closed pose
            q = guess.copy()
            q[:6] = pose
            return q
        self._guess = q
        return q

    def configurations_from_legs(self, leg_x: np.ndarray, leg_z: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """`configuration_from_legs` of many frames ((n, 4), (n, 4), (n, 6)) at once: one mapped
        Newton solve (in C) from the last solved pose (3x cheaper than frame by frame); frames it
        does not solve are solved one by one."""
        guess = np.zeros(self.n_q) if self._guess is None else self._guess
        Q, solved = self.model.statics.configurations_from_legs(leg_x, leg_z, poses, guess=guess)
        for i in np.flatnonzero(~solved):
            Q[i] = self.configuration_from_legs(leg_x[i], leg_z[i], poses[i])
        if len(Q) and solved[-1]:
            self._guess = Q[-1].copy()
        return Q

    def configuration(self, deflections: np.ndarray | None, pose: np.ndarray) -> np.ndarray:
        """Loop-closed q for one frame (deflections mm in actuator order; pose x,y,z,roll,pitch,yaw)."""
        from hamr_cosim.model.configuration import ConfigurationError

        if deflections is None:
            q = np.zeros(self.n_q)
            q[:6] = pose
            return q
        try:
            q = self.model.statics.consistent_configuration(deflections, pose, guess=self._guess)
        except ConfigurationError:  # out of the actuators' range: keep the last closed pose
            q = np.zeros(self.n_q) if self._guess is None else self._guess.copy()
            q[:6] = pose
            return q
        self._guess = q
        return q

    def configurations(self, deflections: np.ndarray | None, poses: np.ndarray) -> np.ndarray:
        """Loop-closed q of many frames at once: one mapped Newton solve (in C) from the last closed
        pose; frames it does not close are solved one by one."""
        n = len(poses)
        if deflections is None:
            Q = np.zeros((n, self.n_q))
            Q[:, :6] = poses
            return Q
        Q, closed = self.model.statics.consistent_configurations(deflections, poses, guess=self._guess)
        for i in np.flatnonzero(~closed):
            Q[i] = self.configuration(deflections[i], poses[i])
        self._guess = Q[-1].copy()
        return Q

    def poses(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, 38) -> rotations (n, links, 3, 3) and positions (n, links, 3)."""
        n = len(Q)
        maps = self.__dict__.setdefault("_fk_maps", {})  # made once per n: making one costs more than a call
        if n not in maps:
            maps[n] = self._fk.map(n)
        flat = np.asarray(maps[n](Q.T)).reshape(12, n, len(self.links))
        flat = np.moveaxis(flat, 0, -1)  # (n, links, 12)
        R = flat[..., :9].reshape(n, len(self.links), 3, 3).swapaxes(-1, -2)
        return R, flat[..., 9:]

    def feet_from_poses(self, R: np.ndarray, P: np.ndarray) -> np.ndarray:
        """World foot points (n, 4, 3) from the link poses of `poses` (no second FK call)."""
        return np.einsum("nlij,lj->nli", R[:, self._foot_links], self._foot_local) + P[:, self._foot_links]

    def feet(self, Q: np.ndarray) -> np.ndarray:
        """(n, 38) -> world foot points (n, 4, 3)."""
        n = len(Q)
        out = np.asarray(self._feet.map(n)(Q.T))  # 3 x (4 n)
        return out.reshape(3, n, 4).transpose(1, 2, 0)


def rpy_matrix(roll, pitch, yaw) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), vectorised: (n,) -> (n, 3, 3)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
        np.stack([-sp, cp * sr, cp * cr], -1),
    ], -2)


class PlanConfigurations:
    """The plan's q(t) (NAME.plan.json: `times_s`, `q`, `periodic`, `period_s`), linearly
    interpolated; a periodic plan repeats, its chassis x/y advancing by one period's travel."""

    def __init__(self, path: Path):
        data = json.loads(Path(path).read_text())
        self.path = Path(path)
        self.t = np.asarray(data["times_s"], float)
        self.q = np.asarray(data["q"], float)
        if self.q.ndim != 2 or len(self.t) != len(self.q):
            raise ValueError(f"{path}: times_s and q do not match ({len(self.t)} vs {self.q.shape})")
        self.periodic = bool(data.get("periodic")) and data.get("period_s")
        self.period = float(data["period_s"]) if self.periodic else None

    def at(self, times: np.ndarray) -> np.ndarray:
        times = np.asarray(times, float)
        if self.periodic:
            k = np.floor(times / self.period)
            tau = times - k * self.period
            q = np.stack([np.interp(tau, self.t, self.q[:, j]) for j in range(self.q.shape[1])], -1)
            q0 = self.q[0]
            q1 = np.array([np.interp(self.period, self.t, self.q[:, j]) for j in range(self.q.shape[1])])
            q[:, 0:2] += k[:, None] * (q1[0:2] - q0[0:2])
            return q
        return np.stack([np.interp(times, self.t, self.q[:, j]) for j in range(self.q.shape[1])], -1)


def find_plan_json(plan_file: Path | str | None) -> Path | None:
    """NAME.plan.json beside a NAME.plan.csv playback file, if it exists."""
    if not plan_file:
        return None
    p = Path(plan_file)
    if p.name.endswith(".plan.json"):
        return p if p.is_file() else None
    if p.name.endswith(".plan.csv"):
        j = p.with_name(p.name[: -len(".plan.csv")] + ".plan.json")
        return j if j.is_file() else None
    return None
