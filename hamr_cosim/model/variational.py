"""Discrete mechanics: the midpoint discrete Lagrangian and the forced, constrained discrete
Euler-Lagrange (DEL) equations of paper eq. 9, plus a step-by-step variational integrator.

    Ld(q0, q1)   = h L((q0 + q1)/2, (q1 - q0)/h)
    F_d(q0,q1,u) = h F_ext((q0 + q1)/2, (q1 - q0)/h, u)            (midpoint quadrature)
    r_k = D2Ld(q_{k-1}, q_k) + D1Ld(q_k, q_{k+1})
          + 1/2 F_d(q_{k-1}, q_k, u_{k-1}) + 1/2 F_d(q_k, q_{k+1}, u_k)
          + h/2 (C(q_{k-1/2}) + C(q_{k+1/2}))^T lambda_k
          + h N(q_{k+1})^T gamma_k + h D(q_{k+1})^T b_k          = 0
    c(q_{k+1}) = 0                                                   (eq. 10 at the knots)

Unlike the paper's notation the multipliers are scaled by h so that lambda, gamma (normal foot
forces, >= 0) and b (tangential foot forces, world x/y per foot) are forces in N, not impulses;
this keeps their magnitudes independent of the time step, which helps the NLP's scaling.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from hamr_cosim.model.dynamics import Dynamics


class Variational:
    def __init__(self, dynamics: Dynamics):
        self.dyn = dyn = dynamics
        self.kin = kin = dyn.kin
        n = kin.n_q
        q, qd, u = kin.q, kin.qd, dyn.u
        L = dyn.lagrangian
        self._L_grad = ca.Function("L_grad", [q, qd], [ca.gradient(L, q), ca.gradient(L, qd)])
        self._F_ext = ca.Function("F_ext", [q, qd, u], [dyn.external_force])
        self._C = ca.Function("C", [q], [ca.jacobian(kin.constraints, q)])
        self._contact_jacobian = ca.Function("NDt", [q], [ca.jacobian(kin.contact_distance, q).T, kin.tangential_jacobian.T])
        self.n_q = n
        self.n_lambda = kin.n_constraints
        self.n_contacts = len(kin.description.leg_names)
        self.n_u = u.numel()

    # ----- building blocks (symbolic in their arguments) -----
    def discrete_lagrangian_slots(self, q0, q1, h):
        """(D1Ld, D2Ld) of the midpoint discrete Lagrangian."""
        l_q, l_qd = self._L_grad(0.5 * (q0 + q1), (q1 - q0) / h)
        return 0.5 * h * l_q - l_qd, 0.5 * h * l_q + l_qd

    def discrete_force(self, q0, q1, u, h):
        return h * self._F_ext(0.5 * (q0 + q1), (q1 - q0) / h, u)

    def interval_terms(self, q0, q1, u, h, lam0, lam1, external_forces: bool = True, lagrangian: bool = True):
        """The interval q0 -> q1's two shares of the DEL residual: to the knot at q0,
        D1Ld + 1/2 F_d + h/2 C(q_mid)^T lam0, and to the knot at q1, D2Ld + 1/2 F_d + h/2 C(q_mid)^T lam1
        (lam0, lam1: the loop forces of those knots).  A knot's residual is the sum of the shares
        of its two intervals plus its contact forces; the planner differentiates interval by interval.
        Without `lagrangian` the D1Ld, D2Ld terms are left out (see `lagrangian_slot_jacobian`)."""
        c_mid = self._C(0.5 * (q0 + q1)).T
        to_first, to_second = 0.5 * h * (c_mid @ lam0), 0.5 * h * (c_mid @ lam1)
        if lagrangian:
            d1, d2 = self.discrete_lagrangian_slots(q0, q1, h)
            to_first, to_second = to_first + d1, to_second + d2
        if external_forces:
            forcing = 0.5 * self.discrete_force(q0, q1, u, h)
            to_first, to_second = to_first + forcing, to_second + forcing
        return to_first, to_second

    def lagrangian_slot_jacobian(self, q0, q1, h):
        """d D1Ld(q0, q1) / d q1 without its velocity-dependent terms: -M(q_mid)/h - h/4 V_qq(q_mid).

        The exact derivative adds dM/dq-times-velocity terms, which are |v| h / (the links' length)
        of M/h, well under 1 % at the robot's speeds and 0.2 ms steps, and cost three times the rest
        of the Jacobian to evaluate.  For a Newton iteration (the residual stays exact, so does its
        solution) the difference is invisible: the mechanics FMU needed 0.6 % more iterations."""
        q_mid = 0.5 * (q0 + q1)
        mass = ca.substitute(self.dyn.mass_matrix, self.kin.q, q_mid)
        stiffness = ca.substitute(ca.hessian(self.dyn.potential_energy, self.kin.q)[0], self.kin.q, q_mid)
        return -mass / h - 0.25 * h * stiffness

    def contact_term(self, q, gamma, b, h):
        """h (N(q)^T gamma + D(q)^T b): the contact forces of a knot, acting at its next configuration q."""
        n_t, d_t = self._contact_jacobian(q)
        return h * (n_t @ gamma) + h * (d_t @ b)

    def del_residual_expr(self, q0, q1, q2, u0, u1, lam, gamma, b, h, external_forces: bool = True,
                          from_previous=None, lagrangian: bool = True):
        """r_k; `from_previous`, the share of the interval q0 -> q1, may be given (a time stepper
        computes it once per step: it is fixed by the step's start but for lambda, see
        `previous_interval_share`); without `lagrangian` the next interval's D1Ld is left out."""
        if from_previous is None:
            _, from_previous = self.interval_terms(q0, q1, u0, h, lam, lam, external_forces)
        from_next, _ = self.interval_terms(q1, q2, u1, h, lam, lam, external_forces, lagrangian)
        return from_previous + from_next + self.contact_term(q2, gamma, b, h)

    def previous_interval_share(self, q0, q1, u0, h):
        """The interval q0 -> q1's share of r_k as (a, B) with share = a + B lambda_k: a stepper
        that knows q0 and q1 evaluates them once per step instead of at every Newton iteration
        (half the residual's cost: the Lagrangian's gradient at the first midpoint)."""
        lam = ca.SX.sym("lam", self.n_lambda)
        _, share = self.interval_terms(q0, q1, u0, h, lam, lam)
        coupling = ca.jacobian(share, lam)  # h/2 C(q_mid)^T, sparse
        return ca.substitute(share, lam, ca.SX.zeros(self.n_lambda)), coupling

    @cached_property
    def del_residual(self) -> ca.Function:
        """r(q0, q1, q2, u0, u1, lambda, gamma, b, h) of eq. 9 (38 rows)."""
        s = ca.SX.sym
        n, m, nc = self.n_q, self.n_lambda, self.n_contacts
        args = [s("q0", n), s("q1", n), s("q2", n), s("u0", self.n_u), s("u1", self.n_u),
                s("lam", m), s("gamma", nc), s("b", 2 * nc), s("h")]
        return ca.Function(
            "del_residual", args, [self.del_residual_expr(*args)],
            ["q0", "q1", "q2", "u0", "u1", "lam", "gamma", "b", "h"], ["r"],
        )

    @cached_property
    def discrete_energy(self) -> ca.Function:
        """E(q0, q1, h) = T + V at the midpoint of a step, with the step's mean velocity."""
        q0, q1, h = ca.SX.sym("q0", self.n_q), ca.SX.sym("q1", self.n_q), ca.SX.sym("h")
        energy = ca.Function("E_cont", [self.kin.q, self.kin.qd], [self.dyn.kinetic_energy + self.dyn.potential_energy])
        return ca.Function("E", [q0, q1, h], [energy(0.5 * (q0 + q1), (q1 - q0) / h)], ["q0", "q1", "h"], ["E"])


@dataclass
class StepperResult:
    q: np.ndarray  # (steps + 2, n_q) knot configurations
    lam: np.ndarray  # (steps, n_lambda)
    energy: np.ndarray  # (steps + 1,) discrete energy of each interval


class VariationalStepper:
    """Solve the DEL equations step by step (no contact): given q_{k-1}, q_k find q_{k+1}, lambda_k.

    With `fixed_base` the chassis coordinates are held at their given values and their DEL rows
    (the reaction on the mount) are dropped.  With `conservative` the damping and actuator forces
    are left out (springs and gravity only), the setting in which the energy must be conserved.
    """

    def __init__(self, variational: Variational, h: float, fixed_base: bool = False, conservative: bool = False,
                 tol: float = 1e-11):
        self.var = v = variational
        n, m = v.n_q, v.n_lambda
        self.h = h
        self.free = np.arange(6, n) if fixed_base else np.arange(n)
        nf = len(self.free)
        q0, q1, u0, u1 = ca.SX.sym("q0", n), ca.SX.sym("q1", n), ca.SX.sym("u0", v.n_u), ca.SX.sym("u1", v.n_u)
        x = ca.SX.sym("x", nf + m)
        q2 = ca.SX(q1)
        q2[self.free.tolist()] = x[:nf]
        lam = x[nf:]
        r = v.del_residual_expr(q0, q1, q2, u0, u1, lam, ca.SX.zeros(v.n_contacts), ca.SX.zeros(2 * v.n_contacts), h,
                               external_forces=not conservative)
        residual = ca.vertcat(r[self.free.tolist()], v.kin.functions["c"](q2))
        g = ca.Function("g", [x, ca.vertcat(q0, q1, u0, u1)], [residual])
        self.solver = ca.rootfinder("del_step", "newton", g, {"abstol": tol, "max_iter": 50, "error_on_fail": True})
        self._x = np.zeros(nf + m)

    def step(self, q0: np.ndarray, q1: np.ndarray, u0: np.ndarray, u1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        guess = self._x.copy()
        nf = len(self.free)
        guess[:nf] = (2 * q1 - q0)[self.free]  # constant-velocity predictor
        x = np.asarray(self.solver(guess, np.concatenate([q0, q1, u0, u1]))).ravel()
        self._x = x
        q2 = q1.copy()
        q2[self.free] = x[:nf]
        return q2, x[nf:]

    def simulate(self, q0: np.ndarray, q1: np.ndarray, steps: int, u: np.ndarray | None = None) -> StepperResult:
        u = np.full(self.var.n_u, self.var.kin.description.neutral_voltage) if u is None else np.asarray(u, float)
        qs = [np.asarray(q0, float), np.asarray(q1, float)]
        lams = []
        for _ in range(steps):
            q2, lam = self.step(qs[-2], qs[-1], u, u)
            qs.append(q2)
            lams.append(lam)
        qs = np.asarray(qs)
        energy_fn = self.var.discrete_energy.map(len(qs) - 1)
        energy = np.asarray(energy_fn(qs[:-1].T, qs[1:].T, self.h)).ravel()
        return StepperResult(qs, np.asarray(lams), energy)
