"""Initial trajectories for the NLP from a drive (voltages and deflections per knot): consistent
configurations from the model's statics, contact forces that carry the weight, loop forces by
least squares on the DEL rows, friction variables consistent with the guessed foot velocities."""

from __future__ import annotations

import numpy as np

from hamr_cosim.planner.contact import friction_guess


def ground_touching_configuration(model, deflections: np.ndarray, chassis_xy_yaw=(0.0, 0.0, 0.0), guess=None) -> np.ndarray:
    """Consistent configuration with the given actuator deflections, chassis level, lowered until the lowest foot touches z = 0."""
    x, y, yaw = chassis_xy_yaw
    q = model.statics.consistent_configuration(deflections, chassis_pose=[x, y, 0.0, 0.0, 0.0, yaw], guess=guess)
    q[2] = -float(np.min(np.asarray(model.kinematics.functions["phi"](q))))
    return q


def contact_guess(model, q_next_all: np.ndarray, weight_share_height_mm: float = 0.3) -> np.ndarray:
    """Normal forces (N) per knot: the weight shared by the feet within `weight_share_height_mm` of the ground."""
    phi = model.kinematics.functions["phi"]
    weight = model.description.total_mass * float(-model.description.gravity[2])
    out = []
    for q in q_next_all:
        heights = np.asarray(phi(q)).ravel()
        down = heights < heights.min() + weight_share_height_mm
        out.append(np.where(down, weight / down.sum(), 0.0))
    return np.asarray(out)


def loop_force_guess(model, q_prev, q, q_next, u_prev, u, gamma, b, h: float) -> np.ndarray:
    """λ (N) that best balances the DEL rows given everything else (least squares)."""
    v = model.variational
    C = model.kinematics.functions["C"]
    r0 = np.asarray(v.del_residual(q_prev, q, q_next, u_prev, u, np.zeros(24), gamma, b, h)).ravel()
    A = 0.5 * h * (np.asarray(C(0.5 * (q_prev + q))) + np.asarray(C(0.5 * (q + q_next)))).T
    return np.linalg.lstsq(A, -r0, rcond=None)[0]


def knot_guess(model, q_all: np.ndarray, u_all: np.ndarray, knots: list[int], u_next_cols: list[int], h: float,
               mu: float, gamma: np.ndarray | None = None):
    """(lam, gamma, beta, psi, eta, s) per DEL knot for configurations q_all and inputs u_all (V)."""
    q_next = np.asarray([q_all[k + 1] for k in knots])
    gamma = contact_guess(model, q_next) if gamma is None else gamma
    lam, beta, psi, eta, s = [], [], [], [], []
    phi = model.kinematics.functions["phi"]
    for j, k in enumerate(knots):
        bj, pj, ej = friction_guess(model, q_all[k], q_all[k + 1], h, gamma[j], mu)
        b = np.concatenate([[x[0] - x[2], x[1] - x[3]] for x in bj.reshape(4, 4)])
        lam.append(loop_force_guess(model, q_all[k - 1], q_all[k], q_all[k + 1], u_all[k - 1], u_all[u_next_cols[j]],
                                    gamma[j], b, h))
        beta.append(bj)
        psi.append(pj)
        eta.append(ej)
        heights = np.asarray(phi(q_all[k + 1])).ravel()
        g2 = mu * gamma[j] - bj.reshape(4, 4).sum(axis=1)
        products = np.concatenate([gamma[j] * 1e3 * heights, pj * g2 * 1e3, bj * 1e3 * ej])
        s.append(max(float(products.max()), 0.0) + 1e-3)
    return np.asarray(lam), gamma, np.asarray(beta), np.asarray(psi), np.asarray(eta), np.asarray(s)


def plan_guess(plan, h: float | None = None):
    """A made plan (`Plan`) as the initial trajectory of another problem with the same layout
    (knots, frequency, symmetry): a plan for a neighbouring surface or cost is feasible or nearly
    so there, so IPOPT starts near an optimum instead of from the heuristic.  The plan's arrays
    are the whole cycle (periodic: q_0 … q_N+1) in model units, which is what a `Guess` holds; the
    trot layout takes its first half.  h: the time step to start from (a gait's is fixed by its
    frequency and knots), else the plan's."""
    from hamr_cosim.planner.nlp import Guess

    dx = float(plan.metrics.get("advance_mm_per_cycle", 0.0)) if plan.periodic else 0.0
    return Guess(q=plan.array("q"), u=plan.array("u"), lam=plan.array("lam"), gamma=plan.array("gamma"),
                 beta=plan.array("beta"), psi=plan.array("psi"), eta=plan.array("eta"), s=plan.array("s"),
                 h=plan.h_ms if h is None else h, dx=dx)
