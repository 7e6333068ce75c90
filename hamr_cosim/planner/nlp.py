"""The NLP of paper eq. 15: a direct transcription of the variational contact-implicit dynamics.

Decision variables (NLP units, see `contact.py`): h (ms), q_k (mm, rad), u_k (normalised drive
ũ = (u - Vb/2)/(Vb/2) ∈ [-1, 1], i.e. 0..225 V), λ_k, γ_k, β_k (mN), ψ_k, η_k (mm/ms), s_k.
Constraints per knot: the DEL equations with the midpoint rule (eq. 9, flexure damping and
actuator forces included), the loop constraints at q_{k+1} (eq. 10), φ ≥ 0 and the normal
complementarity (eqs. 11-12), the maximum-dissipation friction conditions (eq. 13), each
complementarity relaxed to product ≤ s_k with one slack per knot; the cost adds α·Σ s_k (exact
penalty).  Bounds: 0..225 V, flexure angles ±π/4, actuator deflections ±0.3 mm (the URDF's limits).

Two layouts:
- periodic: free q_0 … q_{N-1} and the per-cycle advance dx; q_N = q_0 + dx·e_x and
  q_{N+1} = q_1 + dx·e_x, inputs cyclic (u_N = u_0), DEL at knots 1 … N.  So every position and
  velocity, and the inputs, are periodic except the chassis x, which advances by dx per cycle.
- aperiodic: q_0 = q_1 fixed (the robot at rest), free q_2 … q_N, DEL at knots 1 … N-1.

The DEL is one SX Function mapped over the knots inside an MX graph (small graph, exact Hessian).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import casadi as ca
import numpy as np

from hamr_cosim.planner.contact import FORCE_SCALE, KnotLayout, knot_function

LAYOUT = KnotLayout()


class PlannerError(RuntimeError):
    """The planner could not set up or solve a problem; the message says which and why."""


@dataclass
class Guess:
    """An initial trajectory in model units: q (M x 38) for all knots of the layout's free and fixed
    configurations, u (N x 8) in V, contact forces in N at each DEL knot."""

    q: np.ndarray
    u: np.ndarray
    lam: np.ndarray
    gamma: np.ndarray
    beta: np.ndarray
    psi: np.ndarray
    eta: np.ndarray
    s: np.ndarray
    h: float
    dx: float = 0.0


@dataclass
class ProblemSetup:
    """What distinguishes one plan: layout, size, surface, time step, cost, guess."""

    periodic: bool
    n_intervals: int
    mu: float
    h: float  # ms, initial (and, with h_bounds equal, fixed) time step
    h_bounds: tuple[float, float]
    alpha: float
    cost: Callable  # cost(q_all (38 x M), u_volts (8 x N), u_norm (8 x N), h, dx, p) -> MX, p: cost_parameters
    guess: Guess
    cost_key: str = "cost"  # names the cost's structure: setups with equal keys share one compiled solver
    cost_parameters: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q_start: np.ndarray | None = None  # aperiodic: q_0 = q_1 (rest)
    # lower bound of the slacks s_k (NLP units, mN·mm): products <= s_min > 0 leave the relaxed
    # complementarity set a strict interior, which IPOPT needs (at s = 0 the multipliers diverge);
    # 1e-5 mN·mm is far below the 1e-4 acceptance of a plan
    s_min: float = 1e-5
    ipopt: dict = field(default_factory=dict)


@dataclass
class Solution:
    q: np.ndarray  # (M, 38): all knot configurations, periodic: q_0 … q_{N+1}; aperiodic: q_0 … q_N
    u: np.ndarray  # (N, 8) V, u_k acts on the interval q_k -> q_{k+1}
    lam: np.ndarray  # (K, 24) N, K DEL knots
    gamma: np.ndarray  # (K, 4) N, acting at q_{k+1}
    beta: np.ndarray  # (K, 16) N
    b: np.ndarray  # (K, 8) N, world x/y tangential force per foot
    psi: np.ndarray  # (K, 4) mm/ms
    eta: np.ndarray  # (K, 16) mm/ms
    s: np.ndarray  # (K,)
    h: float  # ms
    dx: float  # mm per cycle (periodic)
    objective: float
    status: str
    success: bool
    iterations: int
    solve_time_s: float
    build_time_s: float
    n_variables: int
    n_constraints: int
    knots: list[int]  # DEL knot indices k (contact at q_{k+1})


class _Blocks:
    """Decision-variable bookkeeping: named blocks with bounds and initial values."""

    def __init__(self):
        self.syms, self.lb, self.ub, self.x0, self.slices = [], [], [], [], {}
        self.n = 0

    def add(self, name: str, shape: tuple[int, int], lb, ub, x0) -> ca.MX:
        sym = ca.MX.sym(name, *shape)
        size = shape[0] * shape[1]
        # column-major vec, like CasADi's
        as_mat = lambda a: np.broadcast_to(np.asarray(a, float), shape).reshape(-1, order="F")  # noqa: E731
        self.syms.append(ca.vec(sym))
        self.lb.append(as_mat(lb))
        self.ub.append(as_mat(ub))
        self.x0.append(as_mat(x0))
        self.slices[name] = (slice(self.n, self.n + size), shape)
        self.n += size
        return sym

    def get(self, x: np.ndarray, name: str) -> np.ndarray:
        sl, shape = self.slices[name]
        return np.asarray(x[sl]).reshape(shape, order="F")


def _q_bounds(model) -> tuple[np.ndarray, np.ndarray]:
    d = model.description
    lb, ub = np.full(d.n_q, -np.inf), np.full(d.n_q, np.inf)
    for name, joint in d.joints.items():
        lb[d.index[name]], ub[d.index[name]] = joint.lower, joint.upper
    lb[2] = 0.0  # chassis above the ground
    lb[3:5], ub[3:5] = -np.pi / 4, np.pi / 4  # roll, pitch: away from the Euler singularity
    return lb, ub


def _u_normalisation(model) -> tuple[float, float]:
    a = model.description.sidecar.actuator
    centre = 0.5 * (a.signal_min.value + a.signal_max.value)
    half = 0.5 * (a.signal_max.value - a.signal_min.value)
    return centre, half


# Built solvers, keyed by what their graph depends on: the surface, the cost's numbers and α are
# NLP parameters, so all gaits with the same knot count share one solver (building is ~half the time)
_SOLVERS: dict = {}


def build_and_solve(model, setup: ProblemSetup, verbose: bool = False) -> Solution:
    t_build = time.perf_counter()
    lay = LAYOUT
    n, N = lay.n_q, setup.n_intervals
    g = setup.guess
    centre, half = _u_normalisation(model)
    q_lb, q_ub = _q_bounds(model)
    var = _Blocks()

    h = var.add("h", (1, 1), setup.h_bounds[0], setup.h_bounds[1], g.h)
    if setup.periodic:
        n_free = N
        q_lb_free, q_ub_free = np.tile(q_lb[:, None], (1, n_free)), np.tile(q_ub[:, None], (1, n_free))
        q_lb_free[0, 0] = q_ub_free[0, 0] = 0.0  # translation gauge: the cycle starts at x = 0
        Qf = var.add("q", (n, n_free), q_lb_free, q_ub_free, g.q[:n_free].T)
        dx = var.add("dx", (1, 1), -np.inf, np.inf, g.dx)
        shift = ca.vertcat(dx, ca.MX.zeros(n - 1, 1))
        Q = ca.horzcat(Qf, Qf[:, 0] + shift, Qf[:, 1] + shift)
        knots = list(range(1, N + 1))
    else:
        if setup.q_start is None:
            raise PlannerError("an aperiodic plan needs q_start (the configuration at rest)")
        q_lb_all, q_ub_all = np.tile(q_lb[:, None], (1, N + 1)), np.tile(q_ub[:, None], (1, N + 1))
        q_lb_all[:, :2] = q_ub_all[:, :2] = setup.q_start[:, None]
        Q = var.add("q", (n, N + 1), q_lb_all, q_ub_all, g.q[: N + 1].T)
        dx = ca.MX(0)
        knots = list(range(1, N))
    K = len(knots)
    U = var.add("u", (lay.n_u, N), -1.0, 1.0, (np.asarray(g.u) - centre).T / half)
    lam = var.add("lam", (lay.n_lambda, K), -np.inf, np.inf, g.lam.T * FORCE_SCALE)
    gam = var.add("gamma", (lay.n_contacts, K), 0.0, np.inf, g.gamma.T * FORCE_SCALE)
    beta = var.add("beta", (lay.n_beta, K), 0.0, np.inf, g.beta.T * FORCE_SCALE)
    psi = var.add("psi", (lay.n_contacts, K), 0.0, np.inf, g.psi.T)
    eta = var.add("eta", (lay.n_beta, K), 0.0, np.inf, g.eta.T)
    s = var.add("s", (1, K), setup.s_min, np.inf, np.maximum(g.s, setup.s_min)[None, :])

    u_volts = centre + half * U
    u_next_cols = [(k % N) for k in knots]  # periodic: u_N = u_0
    q_prev = ca.horzcat(*[Q[:, k - 1] for k in knots])
    q_mid = ca.horzcat(*[Q[:, k] for k in knots])
    q_next = ca.horzcat(*[Q[:, k + 1] for k in knots])
    u_prev = ca.horzcat(*[u_volts[:, k - 1] for k in knots])
    u_this = ca.horzcat(*[u_volts[:, c] for c in u_next_cols])
    n_cost = len(setup.cost_parameters)
    p = ca.MX.sym("p", 2 + n_cost)  # mu, alpha, cost parameters
    mu_p, alpha_p, cost_p = p[0], p[1], p[2:]
    knot_map = knot_function(model).map(K)
    eq, ineq, comp = knot_map(q_prev, q_mid, q_next, u_prev, u_this, lam, gam, beta, psi, eta, s,
                              ca.repmat(h, 1, K), ca.repmat(mu_p, 1, K))
    constraints = [ca.vec(eq), ca.vec(ineq), ca.vec(comp)]
    lbg = [np.zeros(eq.numel()), np.zeros(ineq.numel()), np.full(comp.numel(), -np.inf)]
    ubg = [np.zeros(eq.numel()), np.full(ineq.numel(), np.inf), np.zeros(comp.numel())]

    objective = setup.cost(Q, u_volts, U, h, dx, cost_p) + alpha_p * ca.sum2(s)
    x = ca.vertcat(*var.syms)
    nlp = {"x": x, "p": p, "f": objective, "g": ca.vertcat(*constraints)}
    options = {
        "ipopt.linear_solver": "mumps",
        "ipopt.tol": 1e-8,
        "ipopt.constr_viol_tol": 1e-10,
        "ipopt.acceptable_tol": 1e-4,  # the plan checks below hold at this level; the MPCC dual stalls
        "ipopt.acceptable_constr_viol_tol": 1e-9,
        "ipopt.acceptable_iter": 10,
        "ipopt.max_iter": 1500,
        "ipopt.mu_strategy": "adaptive",
        "ipopt.bound_relax_factor": 0.0,  # bounds hold exactly (voltages, flexure limits, forces >= 0)
        "ipopt.print_level": 5 if verbose else 0,
        "ipopt.sb": "yes",
        "print_time": False,
        # expand the MX graph (the DEL mapped over the knots) to SX before IPOPT's derivatives are
        # generated: SX Hessians exploit the scalar sparsity of each knot and evaluate ~7x faster
        # than the MX Hessian of the mapped Function (measured: 0.11 s vs 0.72 s at 10 knots)
        "expand": True,
    }
    options.update({f"ipopt.{k}" if not k.startswith("ipopt.") else k: v for k, v in setup.ipopt.items()})
    key = (id(model), setup.periodic, N, setup.cost_key, n_cost, tuple(sorted((k, str(v)) for k, v in options.items())))
    if key not in _SOLVERS:
        _SOLVERS[key] = ca.nlpsol("contact_implicit_plan", "ipopt", nlp, options)
    solver = _SOLVERS[key]
    build_time = time.perf_counter() - t_build

    x0 = np.concatenate(var.x0)
    lbx, ubx = np.concatenate(var.lb), np.concatenate(var.ub)
    x0 = np.clip(x0, lbx, ubx)
    t0 = time.perf_counter()
    p_value = np.concatenate([[setup.mu, setup.alpha], setup.cost_parameters])
    sol = solver(x0=x0, p=p_value, lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
    solve_time = time.perf_counter() - t0
    stats = solver.stats()
    xs = np.asarray(sol["x"]).ravel()

    q_all = np.asarray(ca.Function("Q", [x], [Q])(xs)).T
    beta_n = var.get(xs, "beta").T / FORCE_SCALE
    b = np.stack([np.concatenate([[bj[0] - bj[2], bj[1] - bj[3]] for bj in row.reshape(4, 4)]) for row in beta_n])
    return Solution(
        q=q_all,
        u=(centre + half * var.get(xs, "u")).T,
        lam=var.get(xs, "lam").T / FORCE_SCALE,
        gamma=var.get(xs, "gamma").T / FORCE_SCALE,
        beta=beta_n,
        b=b,
        psi=var.get(xs, "psi").T,
        eta=var.get(xs, "eta").T,
        s=var.get(xs, "s").ravel(),
        h=float(var.get(xs, "h").ravel()[0]),
        dx=float(var.get(xs, "dx").ravel()[0]) if setup.periodic else 0.0,
        objective=float(sol["f"]),
        status=str(stats["return_status"]),
        success=bool(stats["success"]),
        iterations=int(stats["iter_count"]),
        solve_time_s=solve_time,
        build_time_s=build_time,
        n_variables=int(x.numel()),
        n_constraints=int(sum(c.numel() for c in constraints)),
        knots=knots,
    )
