"""Independent checks of a solved plan, in model units, recomputed from the model's own functions
(not from the NLP's rows): DEL residual, loop constraints, complementarity, bounds; and the
paper's plan metrics (advance per cycle, normalised slip of eq. 23, jump apex)."""

from __future__ import annotations

import numpy as np

from hamr_cosim.metrics import normalised_slip
from hamr_cosim.planner.contact import DIRECTIONS, FORCE_SCALE


def residuals(model, sol) -> dict:
    """Max residuals of a `Solution` (see nlp.py) in model units.

    del_residual: max |r| of eq. 9 (model.variational.del_residual, N·ms per row... i.e. momentum
    units g·mm/ms); loop_constraint: max |c(q_k)| (mm); complementarity: max over knots of γ·φ,
    ψ·g2 and β·η in the NLP's scaled units (mN·mm, mN·mm/ms) and in model units (N·mm, N·mm/ms);
    friction_cone: max of Σβ - μγ (N); bounds: max violation of the voltage and joint limits.
    """
    v = model.variational
    kin = model.kinematics.functions
    N = len(sol.u)
    r_max = 0.0
    comp_scaled = 0.0
    g1_max = 0.0
    cone = 0.0
    phi_min = np.inf
    for j, k in enumerate(sol.knots):
        u_next = sol.u[k % N]
        r = np.asarray(v.del_residual(sol.q[k - 1], sol.q[k], sol.q[k + 1], sol.u[k - 1], u_next, sol.lam[j],
                                      sol.gamma[j], sol.b[j], sol.h)).ravel()
        r_max = max(r_max, float(np.abs(r).max()))
        phi = np.asarray(kin["phi"](sol.q[k + 1])).ravel()
        phi_min = min(phi_min, float(phi.min()))
        vel = (np.asarray(kin["D"](sol.q[k + 1])) @ (sol.q[k + 1] - sol.q[k])) / sol.h
        beta = sol.beta[j].reshape(4, 4)
        eta = sol.eta[j].reshape(4, 4)
        g2 = sol.mu * sol.gamma[j] - beta.sum(axis=1)
        for f in range(4):
            g1 = DIRECTIONS @ vel[2 * f: 2 * f + 2] + sol.psi[j, f] - eta[f]
            g1_max = max(g1_max, float(np.abs(g1).max()))
        products = [sol.gamma[j] * phi, sol.beta[j] * sol.eta[j], sol.psi[j] * g2]
        cone = max(cone, float((-g2).max()))
        comp_scaled = max(comp_scaled, float(np.max(np.abs(np.concatenate(products)))) * FORCE_SCALE)
    c = kin["c"]
    loop = max(float(np.abs(np.asarray(c(q))).max()) for q in sol.q)
    q_lb = np.array([j.lower for j in model.description.joints.values()])
    q_ub = np.array([j.upper for j in model.description.joints.values()])
    idx = [model.description.index[n] for n in model.description.joints]
    q_legs = sol.q[:, idx]
    u_low, u_high = model.description.drive_range
    bound = max(float(np.max(q_legs - q_ub)), float(np.max(q_lb - q_legs)), float(np.max(sol.u - u_high)),
                float(np.max(u_low - sol.u)), float(-sol.gamma.min()), float(-sol.beta.min()), float(-sol.psi.min()),
                float(-sol.eta.min()), 0.0)
    return {
        "del_residual": r_max,
        "loop_constraint_mm": loop,
        "complementarity_scaled": comp_scaled,
        "complementarity": comp_scaled / FORCE_SCALE,
        "friction_g1": g1_max,
        "friction_cone_violation_N": max(cone, 0.0),
        "min_foot_height_mm": phi_min,
        "bound_violation": bound,
        "max_slack": float(sol.s.max()),
    }


def slip(model, q: np.ndarray, h: float, point: str = "feet") -> float:
    """Normalised slip s̄ (eq. 23) over the knots q: the mean over the legs of the backward world-x
    travel of the foot ("feet", the contact point) or of the leg's motion-capture marker
    ("markers", what the paper measured), divided by the forward travel of the COM."""
    feet = np.asarray([np.asarray(model.kinematics.functions[point](qk))[0] for qk in q])  # (M, 4) world x
    com_x = com_trajectory(model, q)[:, 0]
    # the trials' own eq. 23 (metrics.normalised_slip): one implementation; NaN where the COM
    # does not advance (undefined)
    return normalised_slip(np.arange(len(q), dtype=float), feet, com_x)


def com_trajectory(model, q: np.ndarray) -> np.ndarray:
    return np.asarray([np.asarray(model.kinematics.functions["com"](qk)).ravel() for qk in q])


def swing_heights(model, q: np.ndarray) -> np.ndarray:
    """Each foot's highest point over the knots q (mm): a foot that never lifts shuffles."""
    phi = np.asarray([np.asarray(model.kinematics.functions["phi"](qk)).ravel() for qk in q])
    return phi.max(axis=0)
