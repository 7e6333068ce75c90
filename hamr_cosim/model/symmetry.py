"""The robot's left-right mirror symmetry (reflection y -> -y) as signed permutations.

HAMR-VI is built as four mirror images of one leg (`[legs] mirror` in the sidecar; mirrored legs
use mirrored joint axes, so equal coordinates give mirror-image poses).  Reflecting the robot in
its sagittal plane therefore maps

    q: chassis (x, y, z, roll, pitch, yaw) -> (x, -y, z, -roll, pitch, -yaw), and each leg's eight
       coordinates onto its mirror partner's (FL <-> FR, RL <-> RR) unchanged;
    u: each actuator's voltage onto its partner's (the benders of mirrored legs are mounted mirrored);
    c: each loop row onto the partner leg's row, with the sign `constraint_signs` finds;
    contact: foot j onto its partner, world y components negated.

This is what makes the paper's trot a glide reflection: half a period later the other diagonal
pair does what the first did, mirrored, and the chassis has advanced half a stride
(`hamr_cosim.planner.nlp`, symmetry = "trot").  The symmetry is exact for the kinematics, the
forces and the contact; the chassis link's products of inertia Ixy = 8.7e-4 and Iyz = -3.2e-3
g mm^2 ([U]) break it in the kinetic energy by ~1e-5 of T (`symmetry_defect` measures it).
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np


class SymmetryError(ValueError):
    """The description is not mirror-symmetric where the symmetry needs it."""


@dataclass(frozen=True)
class Mirror:
    """Index maps and signs: mirrored[i] = sign[i] * original[perm[i]] for each quantity."""

    q_perm: np.ndarray
    q_sign: np.ndarray
    u_perm: np.ndarray
    c_perm: np.ndarray
    c_sign: np.ndarray
    foot_perm: np.ndarray

    # ----- vectors (the last axis) -----
    def q(self, q):
        return self.q_sign * np.asarray(q)[..., self.q_perm]

    def u(self, u):
        return np.asarray(u)[..., self.u_perm]

    def lam(self, lam):
        return self.c_sign * np.asarray(lam)[..., self.c_perm]

    def feet(self, values):
        """A per-foot quantity (gamma, psi)."""
        return np.asarray(values)[..., self.foot_perm]

    def tangential(self, b):
        """b: (x, y) per foot, 8."""
        b = np.asarray(b)
        pairs = b.reshape(*b.shape[:-1], 4, 2)[..., self.foot_perm, :] * np.array([1.0, -1.0])
        return pairs.reshape(b.shape)

    def directions(self, beta):
        """beta, eta: 4 directions (+x, +y, -x, -y) per foot, 16: +y and -y swap."""
        beta = np.asarray(beta)
        per_foot = beta.reshape(*beta.shape[:-1], 4, 4)[..., self.foot_perm, :]
        return per_foot[..., [0, 3, 2, 1]].reshape(beta.shape)

    # ----- the same maps as matrices (for symbolic use: M @ x) -----
    @staticmethod
    def matrix(perm: np.ndarray, sign: np.ndarray | None = None) -> np.ndarray:
        n = len(perm)
        m = np.zeros((n, n))
        m[np.arange(n), perm] = 1.0 if sign is None else sign
        return m


def _partner_legs(description) -> np.ndarray:
    """For each leg (in order) the index of its mirror image across the sagittal plane."""
    names = description.leg_names
    factors = {leg: np.asarray(description.mirror(leg)) for leg in names}
    out = []
    for leg in names:
        target = factors[leg] * np.array([1.0, -1.0, 1.0])
        match = [k for k, other in enumerate(names) if np.allclose(factors[other], target)]
        if len(match) != 1:
            raise SymmetryError(f"leg {leg}: no unique mirror partner among {names} ([legs] mirror)")
        out.append(match[0])
    return np.asarray(out)


def _build_mirror(model) -> Mirror:
    d = model.description
    kin = model.kinematics
    n = d.n_q
    partner = _partner_legs(d)
    q_perm, q_sign = np.arange(n), np.ones(n)
    q_sign[[d.index["y"], d.index["roll"], d.index["yaw"]]] = -1.0
    coords = d.sidecar.legs.coordinate_order
    for k, leg in enumerate(d.leg_names):
        other = d.leg_names[partner[k]]
        for name in coords:
            q_perm[d.index[f"{leg}_{name}"]] = d.index[f"{other}_{name}"]
    n_act = len(d.sidecar.legs.independent)
    u_perm = np.concatenate([partner[k] * n_act + np.arange(n_act) for k in range(len(d.leg_names))])

    # the loop rows: each leg's rows onto its partner's, signs read off c at a generic configuration
    rng = np.random.default_rng(7)
    q_test = 0.05 * rng.standard_normal(n)
    c_fn = kin.functions["c"]
    c_q = np.asarray(c_fn(q_test)).ravel()
    c_m = np.asarray(c_fn(q_sign * q_test[q_perm])).ravel()
    c_perm = np.zeros(len(c_q), int)
    for k, leg in enumerate(d.leg_names):
        mine, theirs = kin.constraint_rows(leg), kin.constraint_rows(d.leg_names[partner[k]])
        c_perm[mine] = theirs
    ratio = c_m / c_q[c_perm]
    c_sign = np.sign(ratio)
    if not np.allclose(np.abs(ratio), 1.0, rtol=1e-9, atol=0.0):
        raise SymmetryError("the loop constraints are not mirror images of each other (c(S q) != R c(q))")
    return Mirror(q_perm=q_perm, q_sign=q_sign, u_perm=u_perm, c_perm=c_perm, c_sign=c_sign, foot_perm=partner)


_MIRRORS: dict[int, Mirror] = {}


def mirror(model) -> Mirror:
    """The sagittal mirror of `model` (cached per model: models are cached singletons, `load_model`)."""
    if id(model) not in _MIRRORS:
        _MIRRORS[id(model)] = _build_mirror(model)
    return _MIRRORS[id(model)]


def symmetry_defect(model, samples: int = 4, seed: int = 0) -> dict:
    """How exactly the model is mirror-symmetric, at random states: relative differences of the
    Lagrangian, the external (actuator and damping) forces and the foot heights."""
    import casadi as ca

    m = mirror(model)
    kin, dyn = model.kinematics, model.dynamics
    L = ca.Function("L", [kin.q, kin.qd], [dyn.lagrangian])
    F = ca.Function("F", [kin.q, kin.qd, dyn.u], [dyn.external_force])
    phi = kin.functions["phi"]
    rng = np.random.default_rng(seed)
    q0 = model.statics.standing_equilibrium.q
    worst = {"lagrangian": 0.0, "external_force": 0.0, "foot_height": 0.0}
    for _ in range(samples):
        q = q0 + 0.05 * rng.standard_normal(len(q0))
        qd = 0.1 * rng.standard_normal(len(q0))
        u = rng.uniform(*model.description.drive_range, len(model.description.actuator_names))
        l0, l1 = float(L(q, qd)), float(L(m.q(q), m.q(qd)))
        f0, f1 = np.asarray(F(q, qd, u)).ravel(), np.asarray(F(m.q(q), m.q(qd), m.u(u))).ravel()
        p0, p1 = np.asarray(phi(q)).ravel(), np.asarray(phi(m.q(q))).ravel()
        worst["lagrangian"] = max(worst["lagrangian"], abs(l1 - l0) / abs(l0))
        worst["external_force"] = max(worst["external_force"], float(np.abs(m.q(f0) - f1).max() / np.abs(f0).max()))
        worst["foot_height"] = max(worst["foot_height"], float(np.abs(m.feet(p0) - p1).max()))
    return worst
