"""The per-knot constraints of the variational contact-implicit dynamics (paper eqs. 9-14): as the
interval and contact elements the trajectory optimiser differentiates one by one, and as the knot
Function they sum to, which the contact time-stepper solves one step at a time.

Knot k links q_{k-1}, q_k, q_{k+1}; its contact forces act at q_{k+1} (Manchester & Kuindersma).
Friction is the polyhedral cone with the 4 directions d = +x, +y, -x, -y per foot, so the world
tangential force is b = [β1 - β3, β2 - β4], and the maximum-dissipation conditions read

    g1 = d_i · v_j + ψ_j - η_ji = 0       v_j = D_j (q_{k+1} - q_k) / h, the foot's world x/y velocity
    g2 = μ γ_j - Σ_i β_ji ≥ 0
    0 ≤ γ ⊥ φ(q_{k+1}) ≥ 0,  0 ≤ ψ ⊥ g2 ≥ 0,  0 ≤ β ⊥ η ≥ 0   each relaxed to  product ≤ s_k

(ψ_j is the foot's sliding speed, η the slack of each direction).  With the complementarities
exact, β is non-zero only in the direction most opposed to the sliding velocity and then
Σβ = μγ: Coulomb friction with maximum dissipation.

Swing clearance (a planning requirement, not physics: the planner's elements carry it, the
contact time-stepper does not).  Rigid contact lets a foot skim the ground at zero load, a motion
no compliant ground, and no real robot, can follow: it loads and drags the foot.  So every foot,
at every knot, is either carrying at least γ_min or at least d above the ground:

    clearance = φ_j + κ γ_j - d ≥ 0,   κ = d / γ_min

(φ in mm, γ in mN).  With the normal complementarity γ φ ≈ 0 this leaves the two ends, a loaded
foot on the ground or an unloaded one d above it; which foot is where, and when, is still the
optimiser's choice (contact-implicit: nothing is scheduled).  d = 0 (or a negative d) switches it
off.  A foot that stays loaded all cycle also meets it: the shuffle of all four feet that the
optimiser finds on Teflon at 30 Hz.  So each foot also lifts, on average over the cycle, by at
least `lift` (the planner's lift rows: Σ_k φ_j(q_k) >= N lift; with the trot symmetry the two feet
of a front or rear pair share a row, as the mirror makes one foot's second half the other's first).

Scaling (what the NLP sees; the planner converts back to model units): forces in mN (the robot
weighs 14.5 mN), velocities in mm/ms, the DEL rows divided by h and in mN, so every row and
variable is of order one.  Complementarity products are therefore in mN·mm and mN·mm/ms.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

FORCE_SCALE = 1e3  # NLP force unit per model force unit: mN per N
DIRECTIONS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])  # d_i, world x/y


@dataclass(frozen=True)
class KnotLayout:
    """Sizes of one knot's blocks."""

    n_q: int = 38
    n_u: int = 8
    n_lambda: int = 24
    n_contacts: int = 4
    n_directions: int = 4

    @property
    def n_beta(self) -> int:
        return self.n_contacts * self.n_directions

    @property
    def n_equalities(self) -> int:  # DEL, loop constraints at q_{k+1}, g1
        return self.n_q + self.n_lambda + self.n_beta

    @property
    def n_inequalities(self) -> int:  # phi >= 0, g2 >= 0
        return 2 * self.n_contacts

    @property
    def n_clearance(self) -> int:  # the planner's swing clearance, one row per foot
        return self.n_contacts

    @property
    def n_complementarities(self) -> int:  # gamma.phi, psi.g2, beta.eta  (each <= s)
        return 2 * self.n_contacts + self.n_beta


def tangential_force(beta) -> ca.SX:
    """b (8: world x, y per foot) from β (16: 4 directions per foot, foot-major)."""
    rows = []
    for j in range(4):
        bj = beta[4 * j: 4 * j + 4]
        rows += [bj[0] - bj[2], bj[1] - bj[3]]
    return ca.vertcat(*rows)


# The knot's equations, split into the two kinds of element the planner differentiates one by one
# (`assembly.py`): an interval element per step q_a -> q_b (its shares of the DEL rows of knots a
# and b) and a contact element per knot (its contact forces' share of the DEL rows, and every other
# row of the knot).  A knot's DEL row = interval(k-1)'s second share + interval(k)'s first share +
# contact(k)'s share.


def interval_element(model) -> ca.Function:
    """I(z) -> [share of knot a's DEL rows (38); share of knot b's (38)], z = [q_a; q_b; u_a; h; lam_a; lam_b]
    (mN, V, ms): eq. 9's Lagrangian, damping, actuator and loop-force terms of one step, in the
    knots' scaled DEL units (the rows of `knot_function`)."""
    v, lay, S = model.variational, KnotLayout(), ca.SX.sym
    qa, qb, u, h = S("q_a", lay.n_q), S("q_b", lay.n_q), S("u_a", lay.n_u), S("h")
    lam_a, lam_b = S("lam_a", lay.n_lambda), S("lam_b", lay.n_lambda)
    to_a, to_b = v.interval_terms(qa, qb, u, h, lam_a / FORCE_SCALE, lam_b / FORCE_SCALE)
    z = ca.vertcat(qa, qb, u, h, lam_a, lam_b)
    return ca.Function("interval", [z], [ca.vertcat(to_a, to_b) * (FORCE_SCALE / h)], ["z"], ["y"])


def _contact_rows(model, q, q_next, gam, beta, psi, eta, s, h, mu):
    """(DEL share, loops c(q_next), g1, phi, g2, complementarities - s) of a knot."""
    kin, lay = model.kinematics.functions, KnotLayout()
    b = tangential_force(beta)
    del_share = model.variational.contact_term(q_next, gam / FORCE_SCALE, b / FORCE_SCALE, h) * (FORCE_SCALE / h)
    foot_velocity = kin["D"](q_next) @ (q_next - q) / h  # world x/y per foot (mm/ms)
    g1, g2 = [], []
    for j in range(lay.n_contacts):
        vj = foot_velocity[2 * j: 2 * j + 2]
        for i in range(lay.n_directions):
            g1.append(ca.dot(ca.DM(DIRECTIONS[i]), vj) + psi[j] - eta[4 * j + i])
        g2.append(mu * gam[j] - ca.sum1(beta[4 * j: 4 * j + 4]))
    g1, g2 = ca.vertcat(*g1), ca.vertcat(*g2)
    phi = kin["phi"](q_next)
    comp = ca.vertcat(gam * phi, psi * g2, beta * eta) - s
    return del_share, kin["c"](q_next), g1, phi, g2, comp


def contact_element(model) -> ca.Function:
    """C(z, p) -> [DEL share (38); c (24); g1 (16); phi (4); g2 (4); clearance (4); comp (24)] of
    knot k, z = [q_k; q_k+1; gamma; beta; psi; eta; s; h] (the knot's contact acts at q_k+1),
    p = [mu; d (mm); κ (mm/mN)] (the swing clearance, module docstring)."""
    lay, S = KnotLayout(), ca.SX.sym
    q, q_next = S("q", lay.n_q), S("q_next", lay.n_q)
    gam, beta, psi, eta = S("gamma", lay.n_contacts), S("beta", lay.n_beta), S("psi", lay.n_contacts), S("eta", lay.n_beta)
    s, h, p = S("s"), S("h"), S("p", 3)
    mu, clearance, slope = p[0], p[1], p[2]
    del_share, loops, g1, phi, g2, comp = _contact_rows(model, q, q_next, gam, beta, psi, eta, s, h, mu)
    clear = phi + slope * gam - clearance
    z = ca.vertcat(q, q_next, gam, beta, psi, eta, s, h)
    return ca.Function("contact", [z, p], [ca.vertcat(del_share, loops, g1, phi, g2, clear, comp)], ["z", "p"], ["y"])


def lift_element(model) -> ca.Function:
    """F(q) -> φ(q) (4): the feet's heights, summed over a cycle's knots into the lift rows."""
    q = ca.SX.sym("q", KnotLayout().n_q)
    return ca.Function("lift", [q], [model.kinematics.functions["phi"](q)], ["z"], ["y"])


def knot_function(model) -> ca.Function:
    """K(q_prev, q, q_next, u_prev, u, lam, gamma, beta, psi, eta, s, h, mu) -> (eq, ineq, comp), the
    sum of the knot's elements.

    Forces (lam, gamma, beta) in mN, voltages in V, h in ms.  eq = 0, ineq >= 0, comp <= 0.
    """
    lay = KnotLayout()
    S = ca.SX.sym
    q0, q1, q2 = S("q_prev", lay.n_q), S("q", lay.n_q), S("q_next", lay.n_q)
    u0, u1 = S("u_prev", lay.n_u), S("u", lay.n_u)
    lam, gam = S("lam", lay.n_lambda), S("gamma", lay.n_contacts)
    beta, psi, eta = S("beta", lay.n_beta), S("psi", lay.n_contacts), S("eta", lay.n_beta)
    s, h, mu = S("s"), S("h"), S("mu")
    interval, n = interval_element(model), lay.n_q
    from_previous = interval(ca.vertcat(q0, q1, u0, h, lam, lam))[n:]
    from_next = interval(ca.vertcat(q1, q2, u1, h, lam, lam))[:n]
    del_share, loops, g1, phi, g2, comp = _contact_rows(model, q1, q2, gam, beta, psi, eta, s, h, mu)
    eq = ca.vertcat(from_previous + from_next + del_share, loops, g1)
    ineq = ca.vertcat(phi, g2)
    return ca.Function(
        "knot", [q0, q1, q2, u0, u1, lam, gam, beta, psi, eta, s, h, mu], [eq, ineq, comp],
        ["q_prev", "q", "q_next", "u_prev", "u", "lam", "gamma", "beta", "psi", "eta", "s", "h", "mu"],
        ["eq", "ineq", "comp"],
    )


def friction_guess(model, q, q_next, h: float, gamma: np.ndarray, mu: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Consistent (β, ψ, η) for a step: sliding feet get kinetic friction opposing their velocity
    (split over the two directions nearest the opposite of v), sticking feet none; ψ = max(-d·v)."""
    v = (np.asarray(model.kinematics.functions["D"](q_next)) @ (np.asarray(q_next) - np.asarray(q))) / h
    beta = np.zeros(16)
    psi = np.zeros(4)
    eta = np.zeros(16)
    for j in range(4):
        vj = v[2 * j: 2 * j + 2]
        proj = DIRECTIONS @ vj
        psi[j] = max(0.0, float(-proj.min()))
        eta[4 * j: 4 * j + 4] = proj + psi[j]
        speed = np.linalg.norm(vj)
        if speed > 1e-6 and gamma[j] > 0:
            beta[4 * j + int(np.argmin(proj))] = mu * gamma[j]
    return beta, psi, eta
