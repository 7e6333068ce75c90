"""The vertical jump (paper Sec. III-B): cost eq. 17, initialised from the heuristic jump.

The robot starts at rest in the standing equilibrium (q_0 = q_1).  The horizon ends at the apex:
the terminal cost asks for the COM at `apex_mm` with no vertical velocity, no chassis rotation or
horizontal motion, the legs back at their zero configuration; the time step h is a decision
variable (within ±50 % of duration/N), so the optimiser chooses when the apex is.

Terminal weights ([CT]): COM height and vertical velocity `weights.apex` (10), roll/pitch/yaw
(10/π)², everything else 1.  Input cost: R on the swing actuators only (normalised drive), as
fore/aft forces do not help a vertical jump.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from hamr_cosim.gaits.heuristic import heuristic_jump
from hamr_cosim.planner.guess import ground_touching_configuration, knot_guess
from hamr_cosim.planner.nlp import Guess, ProblemSetup


# IPOPT's gradient scaling, which the gaits go without (nlp.py): without it the jump plan pumps
# the lift actuators with every foot off the ground before take-off, a motion the compliant-contact
# mechanics FMU cannot follow in closed loop (its step fails at 21 ms); with it the solve takes
# fewer iterations (347 vs 428) and the closed-loop trial reaches a 23.1 mm apex (measured)
JUMP_IPOPT = {"nlp_scaling_method": "gradient-based"}


def jump_setup(model, mu: float, n_intervals: int = 40, duration_s: float = 0.09, apex_mm: float = 24.0,
               apex_weight: float = 10.0, swing_input_weight: float = 1.0, alpha: float = 100.0,
               ipopt: dict | None = None) -> ProblemSetup:
    h = duration_s * 1e3 / n_intervals
    jump = heuristic_jump(duration_s=duration_s, knots=n_intervals + 1, model=model)
    rest = model.statics.standing_equilibrium.q
    gravity = float(-model.description.gravity[2])
    t_ms = jump.times_s * 1e3
    takeoff = 45.0  # ms: the heuristic's push ends here
    q_all = [rest, rest]
    flight = max(t_ms[-1] - takeoff, 1e-6)
    v0 = gravity * flight  # ballistic rise that peaks at the end of the horizon
    z_takeoff = None
    for k in range(2, n_intervals + 1):
        q = ground_touching_configuration(model, jump.deflections[k], guess=q_all[-1])
        if t_ms[k] > takeoff:
            if z_takeoff is None:
                z_takeoff = q_all[-1][2]
            dt = t_ms[k] - takeoff
            q[2] = z_takeoff + v0 * dt - 0.5 * gravity * dt**2
        q_all.append(q)
    q_all = np.asarray(q_all)
    knots = list(range(1, n_intervals))
    u_cols = knots
    weight = model.description.total_mass * gravity
    gamma = np.array([[weight / 4] * 4 if t_ms[k + 1] <= takeoff else [0.0] * 4 for k in knots])
    lam, gamma, beta, psi, eta, s = knot_guess(model, q_all, jump.u, knots, u_cols, h, mu, gamma=gamma)
    guess = Guess(q=q_all, u=jump.u[:n_intervals], lam=lam, gamma=gamma, beta=beta, psi=psi, eta=eta, s=s, h=h)

    n_q = model.description.n_q
    com_sym = model.kinematics.com
    com_f = ca.Function("com", [model.kinematics.q], [com_sym])
    q_weights = np.ones(n_q)
    q_weights[3:6] = (10 / np.pi) ** 2
    q_weights[2] = 0.0  # the chassis height is free: the COM height is what the goal asks
    qd_weights = np.ones(n_q)
    qd_weights[2] = 0.0  # the COM vertical velocity carries the apex condition
    qd_weights[3:6] = (10 / np.pi) ** 2
    swing = np.zeros(8)
    swing[0::2] = 1.0

    def cost(Q, u_volts, u_norm, h_sym, dx, p):
        apex, w_apex, w_swing = p[0], p[1], p[2]
        qN, qN1 = Q[:, n_intervals], Q[:, n_intervals - 1]
        qdN = (qN - qN1) / h_sym
        comN = com_f(qN)
        com_vz = (comN[2] - com_f(qN1)[2]) / h_sym
        position = qN - ca.DM(np.zeros(n_q))
        terminal = (ca.dot(ca.DM(q_weights) * position, position) + ca.dot(ca.DM(qd_weights) * qdN, qdN)
                    + w_apex * (comN[2] - apex) ** 2 + w_apex * com_vz**2)
        inputs = 0.5 * w_swing * ca.sum2(ca.sum1(ca.DM(swing) * u_norm**2))
        return terminal + inputs

    return ProblemSetup(periodic=False, n_intervals=n_intervals, mu=mu, h=h, h_bounds=(0.5 * h, 1.5 * h),
                        alpha=alpha, cost=cost, guess=guess, q_start=rest, ipopt={**JUMP_IPOPT, **(ipopt or {})}, cost_key="jump-eq17",
                        cost_parameters=np.array([apex_mm, apex_weight, swing_input_weight]))
