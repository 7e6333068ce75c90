"""Contact time-stepper: re-simulate planned inputs with the variational integrator, the contact
solved per step (the same per-knot equations as the planner, `contact.knot_function`).

Each step, given q_{k-1}, q_k, u_{k-1}, u_k, finds q_{k+1} and the loop, normal and friction forces
by a small NLP: the knot's equalities and inequalities, every complementarity product ≤ s, and
minimise s (s ≥ 1e-7 mN·mm).  At s → 0 this is the exact complementarity problem of eq. 14, so
the step is the variational contact dynamics, not the planner's relaxed problem.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from hamr_cosim.planner.contact import FORCE_SCALE, KnotLayout, knot_function

LAYOUT = KnotLayout()


@dataclass
class Resimulation:
    q: np.ndarray  # (steps + 2, 38)
    gamma: np.ndarray  # (steps, 4) N
    slack: np.ndarray  # (steps,) final s per step (mN·mm)
    failures: int


class ContactStepper:
    def __init__(self, model, s_min: float = 1e-7):
        self.model = model
        lay = LAYOUT
        K = knot_function(model)
        S = ca.SX.sym
        q_next, lam, gam = S("q_next", lay.n_q), S("lam", lay.n_lambda), S("gamma", lay.n_contacts)
        beta, psi, eta, s = S("beta", lay.n_beta), S("psi", lay.n_contacts), S("eta", lay.n_beta), S("s")
        q_prev, q, u_prev, u, h, mu = S("q_prev", lay.n_q), S("q", lay.n_q), S("u_prev", 8), S("u", 8), S("h"), S("mu")
        eq, ineq, comp = K(q_prev, q, q_next, u_prev, u, lam, gam, beta, psi, eta, s, h, mu)
        x = ca.vertcat(q_next, lam, gam, beta, psi, eta, s)
        p = ca.vertcat(q_prev, q, u_prev, u, h, mu)
        self._sizes = [lay.n_q, lay.n_lambda, lay.n_contacts, lay.n_beta, lay.n_contacts, lay.n_beta, 1]
        self._n_eq, self._n_in, self._n_c = eq.numel(), ineq.numel(), comp.numel()
        nlp = {"x": x, "p": p, "f": s, "g": ca.vertcat(eq, ineq, comp)}
        self.solver = ca.nlpsol("contact_step", "ipopt", nlp, {
            "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
            "ipopt.constr_viol_tol": 1e-11, "ipopt.max_iter": 300, "ipopt.mu_strategy": "adaptive",
            "ipopt.bound_relax_factor": 0.0,
        })
        inf = np.inf
        n = x.numel()
        self.lbx = np.full(n, -inf)
        self.ubx = np.full(n, inf)
        offs = np.cumsum([0] + self._sizes)
        for block in (2, 3, 4, 5):  # gamma, beta, psi, eta >= 0
            self.lbx[offs[block]: offs[block + 1]] = 0.0
        self.lbx[-1] = s_min
        self.lbg = np.concatenate([np.zeros(self._n_eq), np.zeros(self._n_in), np.full(self._n_c, -inf)])
        self.ubg = np.concatenate([np.zeros(self._n_eq), np.full(self._n_in, inf), np.zeros(self._n_c)])
        self._offs = offs

    def step(self, q_prev, q, u_prev, u, h, mu, guess=None):
        if guess is None:
            guess = np.zeros(self.lbx.size)
            guess[: LAYOUT.n_q] = 2 * q - q_prev
            guess[-1] = 1e-3
        guess = guess.copy()
        guess[-1] = max(guess[-1], 1e-3)
        p = np.concatenate([q_prev, q, u_prev, u, [h, mu]])
        sol = self.solver(x0=guess, p=p, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        x = np.asarray(sol["x"]).ravel()
        return x, bool(self.solver.stats()["success"])

    def simulate(self, q0, q1, u: np.ndarray, h: float, mu: float, guesses=None) -> Resimulation:
        """Step through the inputs u (steps+1 rows: u_k on the interval k -> k+1), from q0, q1."""
        qs = [np.asarray(q0, float), np.asarray(q1, float)]
        gammas, slacks, failures = [], [], 0
        previous = None
        o = self._offs
        for k in range(1, len(u)):
            guess = guesses[k - 1] if guesses is not None else previous
            x, ok = self.step(qs[-2], qs[-1], u[k - 1], u[k], h, mu, guess)
            # a step whose slack stays above the plan acceptance did not find an exact contact solution
            failures += (not ok) or x[-1] > 1e-4
            previous = x
            qs.append(x[: LAYOUT.n_q])
            gammas.append(x[o[2]: o[3]] / FORCE_SCALE)
            slacks.append(x[-1])
        return Resimulation(np.asarray(qs), np.asarray(gammas), np.asarray(slacks), failures)


def plan_step_guesses(plan, steps: int) -> np.ndarray:
    """Each step's unknowns (q_k+1, λ, γ, β, ψ, η in the NLP's mN, s) as the plan has them: a
    starting point for the stepper at each step (it still solves the exact complementarity step;
    a plan whose feet jump between knots, as the swing clearance makes them, is not found from a
    constant-velocity guess)."""
    q, n = plan.array("q"), len(plan.u)
    blocks = [plan.array(k) * (FORCE_SCALE if k in ("lam", "gamma", "beta") else 1.0)
              for k in ("lam", "gamma", "beta", "psi", "eta")]
    slacks = plan.array("s")
    dx = q[n, 0] - q[0, 0] if plan.periodic else 0.0
    out = []
    for k in range(1, steps + 1):
        j = (k - 1) % len(blocks[0])  # DEL knot k (1-based) is row k-1; periodic plans wrap
        cycle = (k + 1) // n if plan.periodic else 0
        q_next = q[(k + 1) % n if plan.periodic else min(k + 1, len(q) - 1)].copy()
        q_next[0] += dx * cycle
        out.append(np.concatenate([q_next, *[b[j] for b in blocks], [max(slacks[j], 1e-3)]]))
    return np.asarray(out)


def resimulate_plan(model, plan, cycles: int = 1, stepper: ContactStepper | None = None,
                    guess_from_plan: bool = False) -> dict:
    """Re-simulate a plan's inputs from its first two knots; compare the chassis with the plan.

    Periodic plans repeat their inputs for `cycles` cycles (the planned chassis shifted by the
    planned advance per cycle); jumps run their horizon once.  Each step starts from the previous
    step's solution, or with `guess_from_plan` from the plan's own knot (`plan_step_guesses`).
    Returns the errors and the trajectory.
    """
    stepper = stepper or ContactStepper(model)
    q_plan = plan.array("q")
    u = plan.array("u")
    n = len(u)
    if plan.periodic:
        dx = q_plan[n, 0] - q_plan[0, 0]
        steps = n * cycles
        u_seq = np.vstack([u] * cycles + [u[:1]])
        reference = [q_plan[k % n] + np.r_[dx * (k // n), np.zeros(37)] for k in range(steps + 2)]
    else:
        steps = n - 1
        u_seq = u
        reference = list(q_plan[: n + 1])
    guesses = plan_step_guesses(plan, len(u_seq) - 1) if guess_from_plan else None
    sim = stepper.simulate(q_plan[0], q_plan[1], u_seq, plan.h_ms, plan.mu, guesses)
    reference = np.asarray(reference)[: len(sim.q)]
    err = sim.q[:, :6] - reference[:, :6]
    per_cycle = []
    if plan.periodic:
        for c in range(cycles):
            block = slice(c * n, (c + 1) * n + 1)
            per_cycle.append(float(np.abs(err[block, :3]).max()))
    com_sim = np.asarray([np.asarray(model.kinematics.functions["com"](q)).ravel() for q in sim.q])
    return {
        "max_position_error_mm": float(np.abs(err[:, :3]).max()),
        "max_orientation_error_rad": float(np.abs(err[:, 3:6]).max()),
        "final_x_error_mm": float(err[-1, 0]),
        "per_cycle_position_error_mm": per_cycle,
        "failed_steps": sim.failures,
        "max_step_slack": float(sim.slack.max()) if len(sim.slack) else 0.0,
        "advance_mm": float(sim.q[-1, 0] - sim.q[0, 0]),
        "apex_com_mm": float(com_sim[:, 2].max()),
        "q": sim.q,
    }
