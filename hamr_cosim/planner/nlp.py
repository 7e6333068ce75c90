"""The NLP of paper eq. 15: a direct transcription of the variational contact-implicit dynamics.

Decision variables (NLP units, see `contact.py`): h (ms), q_k (mm, rad), u_k (normalised drive
ũ = (u - Vb/2)/(Vb/2) ∈ [-1, 1], i.e. 0..225 V), λ_k, γ_k, β_k (mN), ψ_k, η_k (mm/ms), s_k.
Constraints per knot: the DEL equations with the midpoint rule (eq. 9, flexure damping and
actuator forces included), the loop constraints at q_{k+1} (eq. 10), φ ≥ 0 and the normal
complementarity (eqs. 11-12), the maximum-dissipation friction conditions (eq. 13), each
complementarity relaxed to product ≤ s_k with one slack per knot; the cost adds α·Σ s_k (exact
penalty).  Bounds: 0..225 V, flexure angles ±π/4, actuator deflections ±0.3 mm (the URDF's limits).

Three layouts:
- periodic: free q_0 … q_{N-1} and the per-cycle advance dx; q_N = q_0 + dx·e_x and
  q_{N+1} = q_1 + dx·e_x, inputs cyclic (u_N = u_0), DEL at knots 1 … N.  So every position and
  velocity, and the inputs, are periodic except the chassis x, which advances by dx per cycle.
- periodic with the trot's symmetry (a glide reflection, `model.symmetry`): half a period later
  the other diagonal pair does what the first did, mirrored in the sagittal plane, and the chassis
  has advanced dx/2.  Free q_0 … q_{M-1} (M = N/2) and dx; q_M = S q_0 + dx/2·e_x,
  q_{M+1} = S q_1 + dx/2·e_x, u_M = P u_0, DEL at knots 1 … M: half the problem.  The other half
  of the cycle is the mirror image (`unfold`), so the cost and the slack penalty are those of the
  whole cycle.  Every half-cycle of the plan then carries the same chassis y, roll and yaw with the
  opposite sign: the plan cannot turn or drift sideways.
- aperiodic: q_0 = q_1 fixed (the robot at rest), free q_2 … q_N, DEL at knots 1 … N-1.

The constraints are assembled from two kinds of element (`contact.py`): one per interval (its
shares of the DEL rows of its two knots) and one per knot (its contact share of the DEL rows and
its other rows).  Their exact Jacobians and Lagrangian Hessians are compiled C, cached on disk and
assembled by `assembly.SeparableNLP`; only the small cost is differentiated by CasADi at build time.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import casadi as ca
import numpy as np

from hamr_cosim.planner.assembly import ElementGroup, SeparableNLP, compiled_elements
from hamr_cosim.planner.contact import FORCE_SCALE, KnotLayout, contact_element, interval_element, lift_element

LAYOUT = KnotLayout()
# "trot": the half-cycle layout; "trot_inputs": the whole cycle with the second half's inputs the
# mirror of the first's (the polish of a trot plan, `build_and_solve`)
SYMMETRIES = ("none", "trot", "trot_inputs")

# MUMPS' BLAS (CasADi's OpenBLAS, loaded with the IPOPT plugin) reads this when it loads: threaded
# BLAS reductions make IPOPT's path, and so the plan, differ run to run (measured: 456 vs 547
# iterations on the same gait) for no gain in speed on this problem size
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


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
    symmetry: str = "none"  # "trot": the glide-reflection layout (periodic only, N even)
    clearance_mm: float = 0.0  # swing clearance d (contact.py); <= 0: off
    clearance_load_mN: float = 1.0  # gamma_min: the load above which a foot may stay on the ground
    friction_margin: float = 1.0  # the plan uses friction up to this fraction of mu
    lift_mm: float = 0.0  # each foot's mean height over the cycle at least this (contact.py); 0: off
    slide_weight: float = 0.0  # cost per mm of foot sliding over the cycle (summed over the feet)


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
    mu: float  # the surface's friction coefficient the plan was made for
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
    stages: dict = field(default_factory=dict)  # trot symmetry: the half-cycle solve and the polish


class _Blocks:
    """Decision-variable bookkeeping: named blocks with bounds and initial values."""

    def __init__(self):
        self.syms, self.lb, self.ub, self.x0, self.slices, self.matrices = [], [], [], [], {}, {}
        self.n = 0

    def add(self, name: str, shape: tuple[int, int], lb, ub, x0) -> ca.SX:
        sym = ca.SX.sym(name, *shape)
        size = shape[0] * shape[1]
        # column-major vec, like CasADi's
        as_mat = lambda a: np.broadcast_to(np.asarray(a, float), shape).reshape(-1, order="F")  # noqa: E731
        self.syms.append(ca.vec(sym))
        self.lb.append(as_mat(lb))
        self.ub.append(as_mat(ub))
        self.x0.append(as_mat(x0))
        self.slices[name] = (slice(self.n, self.n + size), shape)
        self.matrices[name] = sym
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
    low, high = model.description.signal_range
    return 0.5 * (low + high), 0.5 * (high - low)


# Built solvers, keyed by what their graph depends on: the surface, the cost's numbers and α are
# NLP parameters, so all gaits with the same knot count share one solver
_SOLVERS: dict = {}


def planner_elements(model, verbose: bool = False):
    """The interval and contact elements' compiled derivatives (built once per robot and source)."""
    return compiled_elements({"interval": interval_element(model), "contact": contact_element(model),
                              "lift": lift_element(model)}, verbose=verbose)


def _element_groups(model, Q, u_of_interval, h, lam, gam, beta, psi, eta, s, contact_p, knots: list[int],
                    verbose: bool = False):
    """The NLP's constraints as element instances.  Row layout of g: for each DEL knot its [DEL 38,
    loops 24, g1 16] rows, then each knot's [phi 4, g2 4, clearance 4], then each knot's 24
    complementarities.  u_of_interval(a): the input (V) of interval q_a -> q_a+1; contact_p: the
    contact element's parameters [mu, d, κ]."""
    lay, n = LAYOUT, LAYOUT.n_q
    n_in = lay.n_inequalities + lay.n_clearance
    K = len(knots)
    slot = {k: i for i, k in enumerate(knots)}  # DEL knot k -> its column in lam, gamma, ...
    elements = planner_elements(model, verbose)
    eq_rows = lambda i, a, b: np.arange(i * lay.n_equalities + a, i * lay.n_equalities + b)  # noqa: E731
    dropped = np.full(n, -1)

    # interval q_a -> q_a+1 feeds knots a and a+1
    intervals = [a for a in range(Q.shape[1] - 1) if a in slot or a + 1 in slot]
    zero_lam = ca.SX.zeros(lay.n_lambda)
    z_int, rows_int = [], []
    for a in intervals:
        lam_a = lam[:, slot[a]] if a in slot else zero_lam
        lam_b = lam[:, slot[a + 1]] if a + 1 in slot else zero_lam
        z_int.append(ca.vertcat(Q[:, a], Q[:, a + 1], u_of_interval(a), h, lam_a, lam_b))
        rows_int.append(np.concatenate([eq_rows(slot[a], 0, n) if a in slot else dropped,
                                        eq_rows(slot[a + 1], 0, n) if a + 1 in slot else dropped]))

    # contact of knot k (acting at q_k+1): DEL share, loops, g1; phi, g2, clearance; complementarities
    z_con, rows_con = [], []
    for i, k in enumerate(knots):
        z_con.append(ca.vertcat(Q[:, k], Q[:, k + 1], gam[:, i], beta[:, i], psi[:, i], eta[:, i], s[:, i], h))
        ineq = K * lay.n_equalities + i * n_in + np.arange(n_in)
        comp = K * (lay.n_equalities + n_in) + i * lay.n_complementarities + np.arange(lay.n_complementarities)
        rows_con.append(np.concatenate([eq_rows(i, 0, lay.n_equalities), ineq, comp]))
    groups = [ElementGroup(elements["interval"], ca.horzcat(*z_int), np.stack(rows_int, axis=1)),
              ElementGroup(elements["contact"], ca.horzcat(*z_con), np.stack(rows_con, axis=1),
                           p=ca.repmat(contact_p, 1, K))]
    return groups, K * (lay.n_equalities + n_in + lay.n_complementarities)


def _lift_group(model, Q, knots, first_row: int, trot: bool, total_mm: float, verbose: bool):
    """The lift rows: each foot's heights summed over one cycle's configurations, >= total_mm.
    Periodic layouts: the configurations the DEL knots' contacts act at (q_2 … q_K+1, which wrap
    to the cycle's); with the trot symmetry a pair's two feet share a row (foot FL's second half
    is FR's first)."""
    configurations = [k + 1 for k in knots]
    per_foot = np.array([0, 1, 0, 1]) if trot else np.arange(4)  # FL, RL, FR, RR -> row
    n_rows = int(per_foot.max()) + 1
    rows = np.tile((first_row + per_foot)[:, None], (1, len(configurations)))
    group = ElementGroup(planner_elements(model, verbose)["lift"], ca.horzcat(*[Q[:, k] for k in configurations]), rows)
    return group, np.full(n_rows, total_mm)


@dataclass
class Transcription:
    """The NLP of a setup, symbolic in x (SX) and p: what the solver is built from (and what the
    tests differentiate independently)."""

    x: ca.SX
    p: ca.SX
    objective: ca.SX
    groups: list
    n_g: int
    lbg: np.ndarray
    ubg: np.ndarray
    blocks: _Blocks
    Q: ca.SX  # the knot configurations the DEL knots see (38 x M), affine in x
    U: ca.SX  # normalised inputs of the free intervals (8 x N, or N/2 with the trot symmetry)
    u_intervals: list  # input (V) of each interval q_a -> q_a+1 that the elements see, a = 0 … M-2
    knots: list[int]
    p_value: np.ndarray
    Q_cycle: ca.SX  # the whole plan's configurations (periodic: q_0 … q_N+1), unfolded by symmetry
    U_cycle: ca.SX  # the whole plan's normalised inputs (8 x N)
    mirror: object | None = None  # model.symmetry.Mirror of the trot layout


def _layout(model, setup: ProblemSetup, var: _Blocks, q_lb, q_ub, centre: float, half: float):
    """Decision variables of the configurations and inputs: (Q, U, u_intervals, knots, dx,
    Q_cycle, U_cycle, mirror) of the setup's layout (module docstring)."""
    n, N, g = LAYOUT.n_q, setup.n_intervals, setup.guess
    e_x = lambda value: ca.vertcat(value, ca.SX.zeros(n - 1, 1))  # noqa: E731
    if not setup.periodic:
        if setup.q_start is None:
            raise PlannerError("an aperiodic plan needs q_start (the configuration at rest)")
        q_lb_all, q_ub_all = np.tile(q_lb[:, None], (1, N + 1)), np.tile(q_ub[:, None], (1, N + 1))
        q_lb_all[:, :2] = q_ub_all[:, :2] = setup.q_start[:, None]
        Q = var.add("q", (n, N + 1), q_lb_all, q_ub_all, g.q[: N + 1].T)
        U = var.add("u", (LAYOUT.n_u, N), -1.0, 1.0, (np.asarray(g.u) - centre).T / half)
        u_volts = centre + half * U
        return Q, U, [u_volts[:, a] for a in range(N)], list(range(1, N)), ca.SX(0), Q, U, None
    if setup.symmetry not in SYMMETRIES:
        raise PlannerError(f"unknown symmetry {setup.symmetry!r}: use one of {SYMMETRIES}")
    trot = setup.symmetry == "trot"
    if setup.symmetry != "none" and N % 2:
        raise PlannerError(f"the trot symmetry needs an even number of knots per cycle, got {N}")
    n_free = N // 2 if trot else N
    q_lb_free, q_ub_free = np.tile(q_lb[:, None], (1, n_free)), np.tile(q_ub[:, None], (1, n_free))
    q_lb_free[0, 0] = q_ub_free[0, 0] = 0.0  # translation gauge: the cycle starts at x = 0
    if setup.symmetry == "trot_inputs":
        # the lateral gauge: the dynamics do not care where in y the robot walks; the half-cycle
        # solution's place (the gait centred on y = 0) is kept
        q_lb_free[1, 0] = q_ub_free[1, 0] = g.q[0, 1]
    Qf = var.add("q", (n, n_free), q_lb_free, q_ub_free, g.q[:n_free].T)
    dx = var.add("dx", (1, 1), -np.inf, np.inf, g.dx)
    n_u = N if setup.symmetry == "none" else N // 2
    U = var.add("u", (LAYOUT.n_u, n_u), -1.0, 1.0, (np.asarray(g.u[:n_u]) - centre).T / half)
    if setup.symmetry == "none":
        Q = ca.horzcat(Qf, Qf[:, 0] + e_x(dx), Qf[:, 1] + e_x(dx))
        u_volts = centre + half * U
        return Q, U, [u_volts[:, a % N] for a in range(N + 1)], list(range(1, N + 1)), dx, Q, U, None
    from hamr_cosim.model.symmetry import mirror

    m = mirror(model)
    P = ca.DM(m.matrix(m.u_perm))
    U_mirrored = P @ U
    if setup.symmetry == "trot_inputs":
        # the whole cycle's configurations, the inputs of its second half mirrored from the first
        Q = ca.horzcat(Qf, Qf[:, 0] + e_x(dx), Qf[:, 1] + e_x(dx))
        U_cycle = ca.horzcat(U, U_mirrored)
        u_volts = centre + half * U_cycle
        return Q, U, [u_volts[:, a % N] for a in range(N + 1)], list(range(1, N + 1)), dx, Q, U_cycle, None
    S = ca.DM(m.matrix(m.q_perm, m.q_sign))
    M = n_free
    Q = ca.horzcat(Qf, S @ Qf[:, 0] + e_x(dx / 2), S @ Qf[:, 1] + e_x(dx / 2))
    u_volts = centre + half * U
    u_intervals = [u_volts[:, a] for a in range(M)] + [centre + half * U_mirrored[:, 0]]
    Q_cycle = ca.horzcat(Qf, S @ Qf + ca.repmat(e_x(dx / 2), 1, M), Qf[:, 0] + e_x(dx), Qf[:, 1] + e_x(dx))
    return Q, U, u_intervals, list(range(1, M + 1)), dx, Q_cycle, ca.horzcat(U, U_mirrored), m


def transcribe(model, setup: ProblemSetup, verbose: bool = False) -> Transcription:
    lay = LAYOUT
    g = setup.guess
    centre, half = _u_normalisation(model)
    q_lb, q_ub = _q_bounds(model)
    var = _Blocks()

    h = var.add("h", (1, 1), setup.h_bounds[0], setup.h_bounds[1], g.h)
    Q, U, u_intervals, knots, dx, Q_cycle, U_cycle, sym = _layout(model, setup, var, q_lb, q_ub, centre, half)
    K = len(knots)
    lam = var.add("lam", (lay.n_lambda, K), -np.inf, np.inf, g.lam[:K].T * FORCE_SCALE)
    gam = var.add("gamma", (lay.n_contacts, K), 0.0, np.inf, g.gamma[:K].T * FORCE_SCALE)
    beta = var.add("beta", (lay.n_beta, K), 0.0, np.inf, g.beta[:K].T * FORCE_SCALE)
    psi = var.add("psi", (lay.n_contacts, K), 0.0, np.inf, g.psi[:K].T)
    eta = var.add("eta", (lay.n_beta, K), 0.0, np.inf, g.eta[:K].T)
    s = var.add("s", (1, K), setup.s_min, np.inf, np.maximum(g.s[:K], setup.s_min)[None, :])

    n_cost = len(setup.cost_parameters)
    # the contact's mu (the surface's times the friction margin), alpha, clearance d, clearance
    # slope κ, the sliding weight, the cost's parameters
    p = ca.SX.sym("p", 5 + n_cost)
    alpha_p, contact_p, slide_p, cost_p = p[1], ca.vertcat(p[0], p[2], p[3]), p[4], p[5:]
    groups, n_g = _element_groups(model, Q, lambda a: u_intervals[a], h, lam, gam, beta, psi, eta, s, contact_p,
                                  knots, verbose)
    lift_bounds = np.zeros(0)
    if setup.periodic and setup.lift_mm > 0:
        group, lift_bounds = _lift_group(model, Q, knots, n_g, sym is not None, setup.n_intervals * setup.lift_mm, verbose)
        groups.append(group)
        n_g += len(lift_bounds)
    # the paper's cost of the whole cycle; with the trot symmetry the mirrored half's slacks equal
    # the planned half's
    slack_share = 2.0 if sym is not None else 1.0
    # the feet's sliding distance over the cycle, Σ ψ h (ψ: each foot's sliding speed, eq. 13), mm
    sliding = slack_share * h * ca.sum1(ca.sum2(psi))
    objective = (setup.cost(Q_cycle, centre + half * U_cycle, U_cycle, h, dx, cost_p)
                 + slack_share * alpha_p * ca.sum2(s) + slide_p * sliding)
    x = ca.vertcat(*var.syms)
    K_eq, K_in, K_comp = lay.n_equalities * K, (lay.n_inequalities + lay.n_clearance) * K, lay.n_complementarities * K
    lbg = np.concatenate([np.zeros(K_eq), np.zeros(K_in), np.full(K_comp, -np.inf), lift_bounds])
    ubg = np.concatenate([np.zeros(K_eq), np.full(K_in, np.inf), np.zeros(K_comp), np.full(len(lift_bounds), np.inf)])
    p_value = np.concatenate([[setup.mu * setup.friction_margin, setup.alpha], clearance_parameters(setup),
                              [setup.slide_weight], setup.cost_parameters])
    return Transcription(x=x, p=p, objective=objective, groups=groups, n_g=n_g, lbg=lbg, ubg=ubg, blocks=var, Q=Q, U=U,
                         u_intervals=u_intervals, knots=knots, p_value=p_value, Q_cycle=Q_cycle, U_cycle=U_cycle,
                         mirror=sym)


# the clearance row of a setup without one: phi + 0 gamma + 1 mm >= 0, never active (phi >= 0)
_NO_CLEARANCE = (-1.0, 0.0)


def clearance_parameters(setup: ProblemSetup) -> tuple[float, float]:
    """(d mm, κ mm/mN) of the contact element's clearance row (contact.py)."""
    if setup.clearance_mm <= 0:
        return _NO_CLEARANCE
    if not setup.clearance_load_mN > 0:
        raise PlannerError(f"clearance_load_mN must be positive, got {setup.clearance_load_mN}")
    return setup.clearance_mm, setup.clearance_mm / setup.clearance_load_mN


# The polish of a trot-symmetric plan starts at the unfolded half-cycle solution, so IPOPT starts
# close to its barrier's end and keeps the point (bounds not pushed away, a small barrier parameter)
POLISH_IPOPT = {"mu_init": 1e-6, "bound_push": 1e-10, "bound_frac": 1e-10, "slack_bound_push": 1e-10,
                "slack_bound_frac": 1e-10}


def projection_cost(n_q: int, n_knots: int, n_u: int, n_intervals: int):
    """The polish's cost: the squared distance of the configurations (mm, rad) and normalised
    inputs from the unfolded half-cycle solution's, which are its parameters."""
    def cost(Q, u_volts, u_norm, h, dx, p):
        q0 = ca.reshape(p[: n_q * n_knots], n_q, n_knots)
        u0 = ca.reshape(p[n_q * n_knots:], n_u, n_intervals)
        return ca.sumsqr(Q - q0) + ca.sumsqr(u_norm - u0)
    return cost


def build_and_solve(model, setup: ProblemSetup, verbose: bool = False) -> Solution:
    """Solve a setup.  With the trot symmetry the half-cycle problem finds the gait; the whole
    cycle is its mirror image, which the robot's dynamics satisfy to the chassis' products of
    inertia only (they break the mirror symmetry by ~1e-5 of its kinetic energy, `model.symmetry`,
    and leave the mirrored half's DEL rows at ~1e-5 N ms).  A polish then projects it onto the
    exact dynamics: the nearest whole-cycle trajectory that satisfies every constraint, with the
    slack penalty kept and the inputs of the second half still the mirror of the first's (the
    configurations move by ~1e-5 mm).  Free inputs let the projection wander (2 Hz sandpaper: 0.27
    mm and 40 V away, 184 iterations, against 7e-6 mm in 67); and minimising eq. 16 again over the
    whole cycle leaves the symmetric gait, a saddle of the whole-cycle problem, for a lopsided one
    (16 % lower cost, 28 deg of turning in closed loop, measured at 10 Hz on card-stock)."""
    sol = _solve_lifting(model, setup, verbose)
    if setup.symmetry != "trot" or not sol.success:
        return sol
    centre, half = _u_normalisation(model)
    N = setup.n_intervals
    guess = Guess(q=sol.q, u=sol.u, lam=sol.lam, gamma=sol.gamma, beta=sol.beta, psi=sol.psi, eta=sol.eta,
                  s=np.maximum(sol.s, setup.s_min), h=sol.h, dx=sol.dx)
    target = np.concatenate([sol.q.T.reshape(-1, order="F"), ((sol.u - centre) / half).T.reshape(-1, order="F")])
    polish = replace(setup, symmetry="trot_inputs", guess=guess, ipopt={**setup.ipopt, **POLISH_IPOPT},
                     lift_mm=setup.lift_mm if sol.stages.get("lift") == "added" else 0.0,
                     cost=projection_cost(LAYOUT.n_q, len(sol.q), LAYOUT.n_u, N), cost_key="projection",
                     cost_parameters=target)
    polished = _solve(model, polish, verbose)
    if not polished.success:
        sol.status = f"{sol.status}; polish: {polished.status}"
        sol.success = False
        return sol
    polished.stages = {
        "lift": sol.stages.get("lift", "off"),
        "half_cycle": {"iterations": sol.iterations, "status": sol.status, "objective": sol.objective},
        "polish": {"iterations": polished.iterations, "status": polished.status,
                   "distance": float(np.sqrt(max(polished.objective - setup.alpha * np.sum(polished.s), 0.0))),
                   "max_configuration_change": float(np.abs(polished.q - sol.q).max())},
    }
    polished.objective = sol.objective  # eq. 16 of the gait (the polish moves it by ~1e-5)
    polished.iterations += sol.iterations
    polished.solve_time_s += sol.solve_time_s
    polished.build_time_s += sol.build_time_s
    return polished


def mean_foot_heights(model, q: np.ndarray, n_intervals: int) -> np.ndarray:
    """Each foot's height averaged over one cycle's configurations (mm)."""
    phi = model.kinematics.functions["phi"]
    return np.mean([np.asarray(phi(qk)).ravel() for qk in q[:n_intervals]], axis=0)


def _solve_lifting(model, setup: ProblemSetup, verbose: bool = False) -> Solution:
    """The lift requirement as an outer step: solved without the lift rows first; only if a foot
    then stays too low on average (a shuffle) solved again, from the same initial guess, with
    them.  A gait that lifts its feet anyway is the same solution either way, and IPOPT's path,
    which any added row changes, stays the one without (contact.py, "lift")."""
    if not setup.periodic or setup.lift_mm <= 0:
        return _solve(model, setup, verbose)
    sol = _solve(model, replace(setup, lift_mm=0.0), verbose)
    heights = mean_foot_heights(model, sol.q, setup.n_intervals)
    if heights.min() >= setup.lift_mm - 1e-9:
        sol.stages = {"lift": "not needed"}
        return sol
    lifted = _solve(model, setup, verbose)
    lifted.iterations += sol.iterations
    lifted.solve_time_s += sol.solve_time_s
    lifted.build_time_s += sol.build_time_s
    lifted.stages = {"lift": "added", "without_lift_mean_heights_mm": heights.tolist()}
    return lifted


def _solve(model, setup: ProblemSetup, verbose: bool = False) -> Solution:
    t_build = time.perf_counter()
    N = setup.n_intervals
    centre, half = _u_normalisation(model)
    nlp = transcribe(model, setup, verbose)
    var, knots, x, lbg, ubg = nlp.blocks, nlp.knots, nlp.x, nlp.lbg, nlp.ubg
    options = {
        "ipopt.linear_solver": "mumps",
        "ipopt.tol": 1e-8,
        "ipopt.constr_viol_tol": 1e-10,
        # the MPCC's dual infeasibility keeps moving for ~100 iterations after the objective and
        # the constraints have settled: stop there (objective change < 1e-7 for 10 iterations,
        # constraints to 1e-9; the plan checks hold far below their limits at that point)
        "ipopt.acceptable_tol": 1e-2,
        "ipopt.acceptable_obj_change_tol": 1e-7,
        "ipopt.acceptable_constr_viol_tol": 1e-9,
        "ipopt.acceptable_iter": 10,
        "ipopt.max_iter": 1500,
        "ipopt.mu_strategy": "adaptive",
        "ipopt.bound_relax_factor": 0.0,  # bounds hold exactly (voltages, flexure limits, forces >= 0)
        # the NLP is scaled by hand (mN, mm/ms, DEL rows / h, inputs in [-1, 1]); IPOPT's gradient
        # scaling on top of it costs iterations overall (measured: 10 Hz card-stock 337 vs 425,
        # 30 Hz Teflon 500 vs 751, but 2 Hz sandpaper 443 vs 385 and the jump 428 vs 347)
        "ipopt.nlp_scaling_method": "none",
        # AMD ordering: the KKT factorisation, IPOPT's main cost once the derivatives are compiled
        # (~70 % of its CPU time), ~25 % faster per iteration than MUMPS' automatic choice here.
        # The ordering changes the rounding and so IPOPT's path on this non-convex problem, and
        # with it which local optimum a gait ends in: METIS is 37 % faster on 10 Hz card-stock (the
        # same plan), but ends 10 Hz sandpaper in another gait (objective 0.7 % higher, swing 7 %
        # higher) and 2 Hz sandpaper with 18x the slip; so the gait stage keeps AMD (the
        # polish's choice is POLISH_IPOPT's)
        "ipopt.mumps_pivot_order": 0,
        "ipopt.print_level": 5 if verbose else 0,
        "ipopt.sb": "yes",
        "print_time": False,
    }
    options.update({f"ipopt.{k}" if not k.startswith("ipopt.") else k: v for k, v in setup.ipopt.items()})
    key = (id(model), setup.periodic, setup.symmetry, N, setup.cost_key, len(nlp.p_value), nlp.n_g,
           tuple(sorted((k, str(v)) for k, v in options.items())))
    if key not in _SOLVERS:
        problem = SeparableNLP(x, nlp.p, nlp.objective, nlp.groups, nlp.n_g)
        _SOLVERS[key] = (ca.nlpsol("contact_implicit_plan", "ipopt", problem.nlp(), {**options, **problem.solver_options()}),
                         ca.Function("cycle", [x], [nlp.Q_cycle, nlp.U_cycle]))
    solver, cycle_of_x = _SOLVERS[key]
    build_time = time.perf_counter() - t_build

    x0 = np.concatenate(var.x0)
    lbx, ubx = np.concatenate(var.lb), np.concatenate(var.ub)
    x0 = np.clip(x0, lbx, ubx)
    t0 = time.perf_counter()
    sol = solver(x0=x0, p=nlp.p_value, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    solve_time = time.perf_counter() - t0
    stats = solver.stats()
    xs = np.asarray(sol["x"]).ravel()

    q_cycle, u_cycle = (np.asarray(a).T for a in cycle_of_x(xs))
    knot_values = {
        "lam": var.get(xs, "lam").T / FORCE_SCALE, "gamma": var.get(xs, "gamma").T / FORCE_SCALE,
        "beta": var.get(xs, "beta").T / FORCE_SCALE, "psi": var.get(xs, "psi").T, "eta": var.get(xs, "eta").T,
        "s": var.get(xs, "s").reshape(-1, 1),
    }
    if nlp.mirror is not None:
        knot_values = unfold_knots(nlp.mirror, knot_values)
        knots = list(range(1, N + 1))
    beta_n = knot_values["beta"]
    b = np.stack([np.concatenate([[bj[0] - bj[2], bj[1] - bj[3]] for bj in row.reshape(4, 4)]) for row in beta_n])
    return Solution(
        q=q_cycle,
        u=centre + half * u_cycle,
        lam=knot_values["lam"],
        gamma=knot_values["gamma"],
        beta=beta_n,
        b=b,
        psi=knot_values["psi"],
        eta=knot_values["eta"],
        s=knot_values["s"].ravel(),
        h=float(var.get(xs, "h").ravel()[0]),
        mu=setup.mu,
        dx=float(var.get(xs, "dx").ravel()[0]) if setup.periodic else 0.0,
        objective=float(sol["f"]),
        status=str(stats["return_status"]),
        success=bool(stats["success"]),
        iterations=int(stats["iter_count"]),
        solve_time_s=solve_time,
        build_time_s=build_time,
        n_variables=int(x.numel()),
        n_constraints=len(lbg),
        knots=knots,
    )


def unfold_knots(mirror, values: dict) -> dict:
    """The trot layout's knot values (knots 1 … M, rows) completed to the whole cycle: knot M + j
    is the mirror image of knot j (loop forces by the loop rows' signs, contact per foot with the
    y directions swapped)."""
    maps = {"lam": mirror.lam, "gamma": mirror.feet, "psi": mirror.feet, "beta": mirror.directions,
            "eta": mirror.directions, "s": lambda v: v}
    return {name: np.vstack([rows, maps[name](rows)]) for name, rows in values.items()}
