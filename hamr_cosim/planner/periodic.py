"""Periodic gaits (paper Sec. III-A): cost eq. 16, initialised from the heuristic trot.

Time step: the period fixes N·h, so h = period / N.  The paper lists h among the decision
variables; it is one here too, with both bounds at period / N (IPOPT treats it as a parameter), so
a gait has exactly the frequency asked for.

Cost (eq. 16): (x_N - x_g)ᵀ Q (x_N - x_g) + Σ_i c1/2 ‖Δq̇_i‖² + 1/2 ‖Δũ_i‖², with x = [q; q̇]
(mm, rad; mm/ms, rad/ms), x_g = [dx_goal, x_p] where x_p is the periodic part of the initial
trajectory's final state, Q = diag(Q11, 1, …, 1).  The differences run over the whole cycle
(cyclically, as the plan is periodic).  The inputs enter the difference penalty normalised to the
drive range, ũ = (u - 112.5 V)/112.5 V: in volts the penalty would outweigh everything else by
four orders of magnitude and flatten the gait (the paper does not state its input units).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from hamr_cosim.gaits.heuristic import heuristic_trot
from hamr_cosim.planner.guess import ground_touching_configuration, knot_guess
from hamr_cosim.planner.nlp import Guess, ProblemSetup


def gait_setup(model, frequency_hz: float, mu: float, n_intervals: int = 30, goal_mm: float = 10.0,
               Q11: float = 20.0, c1: float = 20.0, alpha: float = 100.0, guess_advance_mm: float | None = None,
               ipopt: dict | None = None, symmetry: str = "trot") -> ProblemSetup:
    period_ms = 1e3 / frequency_hz
    h = period_ms / n_intervals
    trot = heuristic_trot(frequency_hz, knots_per_cycle=n_intervals, model=model)
    # no-slip trot: each diagonal pair strokes once per cycle, so the body advances by about two strokes
    stroke = float(np.mean(np.ptp(trot.leg_x, axis=0)))
    advance = 2 * stroke if guess_advance_mm is None else guess_advance_mm
    q_free = []
    q_prev = None
    for k in range(n_intervals):
        q_prev = ground_touching_configuration(model, trot.deflections[k], (advance * k / n_intervals, 0.0, 0.0), q_prev)
        q_free.append(q_prev)
    q_free = np.asarray(q_free)
    shift = np.zeros(model.description.n_q)
    shift[0] = advance
    q_all = np.vstack([q_free, q_free[0] + shift, q_free[1] + shift])
    knots = list(range(1, n_intervals + 1))
    u_cols = [k % n_intervals for k in knots]
    lam, gamma, beta, psi, eta, s = knot_guess(model, q_all, trot.u, knots, u_cols, h, mu)
    guess = Guess(q=q_all, u=trot.u, lam=lam, gamma=gamma, beta=beta, psi=psi, eta=eta, s=s, h=h, dx=advance)

    # x_p: the periodic part of the initial trajectory's final state (positions without x, and velocities)
    final_q = q_all[n_intervals]
    final_qd = (q_all[n_intervals] - q_all[n_intervals - 1]) / h
    n_q = model.description.n_q

    def cost(Q, u_volts, u_norm, h_sym, dx, p):
        goal, q11, c1_p, final_q_p, final_qd_p = p[0], p[1], p[2], p[3:3 + n_q], p[3 + n_q:]
        weights = ca.vertcat(q11, ca.DM.ones(n_q - 1))
        qN = Q[:, n_intervals]
        qdN = (Q[:, n_intervals] - Q[:, n_intervals - 1]) / h_sym
        position_error = ca.vertcat(dx - goal, qN[1:] - final_q_p[1:])  # q_0 x = 0, so x_N = dx
        terminal = ca.dot(weights * position_error, position_error) + ca.sumsqr(qdN - final_qd_p)
        velocities = (Q[:, 1: n_intervals + 2] - Q[:, 0: n_intervals + 1]) / h_sym  # q̇_0 … q̇_N
        dqd = velocities[:, 1: n_intervals + 1] - velocities[:, 0:n_intervals]
        du = u_norm - ca.horzcat(u_norm[:, n_intervals - 1], u_norm[:, : n_intervals - 1])
        return terminal + 0.5 * c1_p * ca.sumsqr(dqd) + 0.5 * ca.sumsqr(du)

    parameters = np.concatenate([[goal_mm, Q11, c1], final_q, final_qd])
    return ProblemSetup(periodic=True, n_intervals=n_intervals, mu=mu, h=h, h_bounds=(h, h), alpha=alpha,
                        cost=cost, guess=guess, ipopt=ipopt or {}, cost_key="gait-eq16", cost_parameters=parameters,
                        symmetry=symmetry)
