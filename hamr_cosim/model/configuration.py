"""Static problems on the model: consistent configurations, the standing equilibrium, the stride.

- consistent configuration: given the 8 actuator deflections (and a chassis pose), solve the 24
  loop constraints c(q) = 0 for the 24 flexure angles (Newton, CasADi rootfinder), one frame or
  many at once;
- inverse leg map: given the 4 legs' x and z, solve c(q) = 0 and the leg map for the actuator
  deflections and flexure angles (Newton), for the recording's 3-D legs and the encoder's table;
- standing equilibrium: the robot at rest on flat ground under gravity with neutral drive
  (Fs = 0, u = Vb/2): the minimum of the potential energy subject to c(q) = 0 and the feet on the
  ground (IPOPT), with the feet sliding freely (default) or pinned at touchdown;
- quasi-static stride: with the chassis held, the foot's fore/aft travel between the two ends of
  the swing drive (u_swing = 0 V and 225 V, lift neutral): the minimum of V - Fs . q_act.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from hamr_cosim.model.dynamics import Dynamics

_IPOPT_QUIET = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12}


class ConfigurationError(RuntimeError):
    """A static solve did not converge; the message says which and with what inputs."""


@dataclass(frozen=True)
class Equilibrium:
    q: np.ndarray
    com: np.ndarray  # world, mm
    feet: np.ndarray  # 3 x 4 world, mm
    normal_forces: np.ndarray  # 4, N (multipliers of the foot-height constraints)
    constraint_residual: float


class Statics:
    def __init__(self, dynamics: Dynamics):
        self.dyn = dyn = dynamics
        self.kin = kin = dyn.kin
        self.description = d = kin.description
        self.n_q = d.n_q
        self.actuator_index = np.array(dyn.actuator_index)
        self.dependent_index = np.array([d.index[n] for n in d.dependent_coordinates])
        self._c = kin.functions["c"]
        self._C = kin.functions["C"]

    @cached_property
    def _consistent_solver(self) -> ca.Function:
        x = ca.SX.sym("qd", len(self.dependent_index))
        p = ca.SX.sym("p", self.n_q)  # a full q whose dependent entries are ignored
        q = ca.SX(p)
        q[self.dependent_index.tolist()] = x
        g = ca.Function("g", [x, p], [self._c(q)])
        return ca.rootfinder("consistent", "newton", g, {"abstol": 1e-14, "max_iter": 50, "error_on_fail": False})

    def consistent_configuration(self, actuator_deflections, chassis_pose=None, guess=None) -> np.ndarray:
        """q with the given actuator deflections (mm, actuator order) and c(q) = 0."""
        q = np.zeros(self.n_q) if guess is None else np.array(guess, float)
        if chassis_pose is not None:
            q[:6] = chassis_pose
        q[self.actuator_index] = actuator_deflections
        x = np.asarray(self._consistent_solver(q[self.dependent_index], q)).ravel()
        q[self.dependent_index] = x
        residual = float(np.abs(np.asarray(self._c(q))).max())
        if not np.isfinite(residual) or residual > 1e-10:
            raise ConfigurationError(
                f"loop closure did not converge for actuator deflections {np.round(actuator_deflections, 4).tolist()} mm "
                f"(|c| = {residual:.2e}); deflections must lie within the actuators' +-0.3 mm range"
            )
        return q

    def consistent_configurations(self, actuator_deflections, chassis_poses, guess=None) -> tuple[np.ndarray, np.ndarray]:
        """Many frames at once: (Q (n, 38), closed (n,) bool).  One mapped Newton solve (in C),
        each frame started from `guess` (default q = 0); a frame whose loops did not close
        (|c| > 1e-10: outside the actuators' range, or too far from the guess) is returned as
        solved but marked not closed, for the caller to solve again or skip."""
        poses = np.atleast_2d(np.asarray(chassis_poses, float))
        n = len(poses)
        P = np.tile(np.zeros(self.n_q) if guess is None else np.asarray(guess, float), (n, 1))
        P[:, :6] = poses
        P[:, self.actuator_index] = actuator_deflections
        Q = P.copy()
        Q[:, self.dependent_index] = np.asarray(self._consistent_solver.map(n)(P[:, self.dependent_index].T, P.T)).T
        residual = np.abs(np.asarray(self._c.map(n)(Q.T))).max(axis=0)
        return Q, np.isfinite(residual) & (residual <= 1e-10)

    @cached_property
    def _from_legs_solver(self) -> tuple[ca.Function, np.ndarray]:
        """Newton on (8 actuator deflections, 24 flexure angles): c(q) = 0 and the 4 legs' x and z
        (the leg map f, body frame) at their targets; the chassis pose is a parameter."""
        kin = self.kin
        idx = np.concatenate([self.actuator_index, self.dependent_index])
        x = ca.SX.sym("x", len(idx))
        p = ca.SX.sym("p", self.n_q + 8)  # a full q (its leg entries ignored), then the targets x (4), z (4)
        q = ca.SX(p[: self.n_q])
        q[idx.tolist()] = x
        legs = ca.substitute(kin.leg_position, kin.q, q)
        target = p[self.n_q:]
        g = ca.vertcat(ca.substitute(kin.constraints, kin.q, q), legs[0, :].T - target[0:4], legs[2, :].T - target[4:8])
        solver = ca.rootfinder("from_legs", "newton", ca.Function("g", [x, p], [g]),
                               {"abstol": 1e-14, "max_iter": 50, "error_on_fail": False})
        return solver, idx

    def configuration_from_legs(self, leg_x, leg_z, chassis_pose=None, guess=None) -> np.ndarray:
        """The inverse leg map: q whose loops close and whose legs (leg x, z of each leg in legs
        order, mm, body frame; leg y follows) are at leg_x, leg_z.  Newton from `guess` (default
        q = 0), so a continuation over nearby targets stays on one branch; raises
        ConfigurationError where it does not converge (a target outside the legs' workspace)."""
        solver, idx = self._from_legs_solver
        q = np.zeros(self.n_q) if guess is None else np.array(guess, float)
        if chassis_pose is not None:
            q[:6] = chassis_pose
        targets = np.concatenate([np.asarray(leg_x, float).ravel(), np.asarray(leg_z, float).ravel()])
        x = np.asarray(solver(q[idx], np.concatenate([q, targets]))).ravel()
        q[idx] = x
        legs = np.asarray(self.kin.functions["leg_position"](q))
        residual = max(float(np.abs(np.asarray(self._c(q))).max()),
                       float(np.abs(np.concatenate([legs[0], legs[2]]) - targets).max()))
        if not np.isfinite(residual) or residual > 1e-10:
            raise ConfigurationError(
                f"no loop-closed configuration puts the legs at x = {np.round(leg_x, 4).tolist()} mm, "
                f"z = {np.round(leg_z, 4).tolist()} mm (residual {residual:.2e}); the targets lie outside the legs' "
                "workspace, or too far from the guess")
        return q

    @cached_property
    def _from_legs_chain(self) -> ca.Function:
        """One frame of a continuation: the inverse leg map's solve started from the last frame's."""
        solver, idx = self._from_legs_solver
        x = ca.MX.sym("x", len(idx))
        p = ca.MX.sym("p", self.n_q + 8)
        return ca.Function("from_legs_step", [x, p], [solver(x, p)])

    def _chain_of(self, n: int) -> ca.Function:
        """The continuation over n frames (made once per n: making one costs more than a call)."""
        chains = self.__dict__.setdefault("_chains", {})
        if n not in chains:
            chains[n] = self._from_legs_chain.mapaccum(n)
        return chains[n]

    def configurations_from_legs(self, leg_x, leg_z, chassis_poses, guess=None) -> tuple[np.ndarray, np.ndarray]:
        """The inverse leg map of many frames at once (leg_x, leg_z (n, 4), chassis_poses (n, 6)):
        (Q (n, 38), closed (n,) bool).  One Newton solve per frame in one call (in C), each started
        from the frame before (the first from `guess`, default q = 0; frame by frame in Python cost
        3x more); a frame it did not solve (residual > 1e-10) is marked not closed, for the caller
        to solve again or skip."""
        _, idx = self._from_legs_solver
        poses = np.atleast_2d(np.asarray(chassis_poses, float))
        n = len(poses)
        P = np.tile(np.zeros(self.n_q) if guess is None else np.asarray(guess, float), (n, 1))
        P[:, :6] = poses
        targets = np.concatenate([np.asarray(leg_x, float).reshape(n, -1), np.asarray(leg_z, float).reshape(n, -1)], axis=1)
        Q = P.copy()
        Q[:, idx] = np.asarray(self._chain_of(n)(P[0, idx], np.concatenate([P, targets], axis=1).T)).T
        legs = np.asarray(self.kin.functions["leg_position"].map(n)(Q.T)).reshape(3, n, -1)  # (3, n, legs)
        residual = np.maximum(np.abs(np.asarray(self._c.map(n)(Q.T))).max(axis=0),
                              np.abs(np.concatenate([legs[0], legs[2]], axis=1) - targets).max(axis=1))
        return Q, np.isfinite(residual) & (residual <= 1e-10)

    def touchdown_configuration(self) -> np.ndarray:
        """Zero joint configuration with the chassis lowered until the feet touch the ground."""
        q = np.zeros(self.n_q)
        q[2] = -float(np.min(np.asarray(self.kin.functions["feet"](q))[2]))
        return q

    @cached_property
    def standing_equilibrium(self) -> Equilibrium:
        """At rest on frictionless flat ground (the unique, history-free equilibrium); see `equilibrium`."""
        return self.equilibrium(feet="slide")

    def equilibrium(self, feet: str = "slide") -> Equilibrium:
        """Static equilibrium on flat ground under gravity with neutral drive.

        feet="slide": frictionless ground, feet free to slide (chassis x, y, yaw held at 0, the
        directions the ground does not fix).  feet="stick": the feet pinned where they touched down
        from the zero configuration.  Pinned feet push outward with 0.56 x their normal force, more
        than card-stock or Teflon friction holds, so on real surfaces the feet slide part of the way
        and the COM ends between the two results (about 0.3 mm apart).
        """
        q = self.kin.q
        start = self.touchdown_configuration()
        if feet == "slide":
            contact = self.kin.contact_distance
            g = ca.vertcat(self.kin.constraints, contact, q[0], q[1], q[5])
        elif feet == "stick":
            feet0 = np.asarray(self.kin.functions["feet"](start))
            g = ca.vertcat(self.kin.constraints, ca.vec((self.kin.feet_world - ca.DM(feet0)).T))
        else:
            raise ValueError(f"feet must be 'slide' or 'stick', not {feet!r}")
        solver = ca.nlpsol("standing", "ipopt", {"x": q, "f": self.dyn.potential_energy, "g": g}, _IPOPT_QUIET)
        sol = solver(x0=start, lbg=0, ubg=0)
        if not solver.stats()["success"]:
            raise ConfigurationError(f"standing equilibrium ({feet}): IPOPT returned '{solver.stats()['return_status']}'")
        q_eq = np.asarray(sol["x"]).ravel()
        multipliers = np.asarray(sol["lam_g"]).ravel()[self.kin.n_constraints:]
        # IPOPT's multipliers enter L = f + lam^T g: the ground pushes with -lam on phi (or on foot z)
        normal = -(multipliers[:4] if feet == "slide" else multipliers[:12].reshape(3, 4)[2])
        return Equilibrium(
            q=q_eq,
            com=np.asarray(self.kin.functions["com"](q_eq)).ravel(),
            feet=np.asarray(self.kin.functions["feet"](q_eq)),
            normal_forces=normal,
            constraint_residual=float(np.abs(np.asarray(self._c(q_eq))).max()),
        )

    def quasi_static_configuration(self, u: np.ndarray) -> np.ndarray:
        """Chassis held at the origin: the leg configuration that balances the drive u (V) in air."""
        q = self.kin.q
        legs = q[6:]
        q_full = ca.vertcat(ca.DM.zeros(6), legs)
        fs = self.dyn.functions["Fs"](u)
        energy = ca.substitute(self.dyn.potential_energy, q, q_full) - ca.dot(fs, q_full[self.actuator_index.tolist()])
        nlp = {"x": legs, "f": energy, "g": ca.substitute(self.kin.constraints, q, q_full)}
        solver = ca.nlpsol("quasi_static", "ipopt", nlp, _IPOPT_QUIET)
        sol = solver(x0=np.zeros(self.n_q - 6), lbg=0, ubg=0)
        if not solver.stats()["success"]:
            raise ConfigurationError(f"quasi-static configuration for u = {np.round(u, 1).tolist()} V: {solver.stats()['return_status']}")
        return np.concatenate([np.zeros(6), np.asarray(sol["x"]).ravel()])

    def stride(self) -> dict[str, float]:
        """Fore/aft foot travel (mm) of each leg between u_swing = umin and umax, lift neutral."""
        travel = {}
        positions = []
        for swing_voltage in self.description.signal_range:
            u = np.full(8, self.description.neutral_voltage)
            u[0::2] = swing_voltage
            positions.append(np.asarray(self.kin.functions["leg_position"](self.quasi_static_configuration(u))))
        for k, leg in enumerate(self.description.leg_names):
            travel[leg] = float(abs(positions[1][0, k] - positions[0][0, k]))
        return travel
