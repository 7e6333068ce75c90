"""The planner's library entry points: plan a scenario (cached), or make a plan from a spec.  They
take the parsed problem (`hamr_cosim.scenario.PlanScenario`: `LoadedScenario.planning_problem()`);
reading and checking the scenario file is the scenario package's."""

from __future__ import annotations

import time
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

import casadi as ca
import numpy as np

from hamr_cosim.planner import checks
from hamr_cosim.planner.cache import cached_plan_path, code_hash, model_hash, plan_key
from hamr_cosim.planner.nlp import PlannerError, build_and_solve
from hamr_cosim.planner.plan import Plan
from hamr_cosim.scenario.schema import PlanScenario


def _model(model):
    if model is None:
        from hamr_cosim.model import load_model

        model = load_model()
    return model


def setup_for(model, scenario: PlanScenario, warm_plan: Plan | None = None):
    """The NLP's setup of a scenario; warm_plan: a plan of the same layout (a neighbour's, [plan]
    warm_start) to start from instead of the heuristic.  The cost stays the scenario's own: its
    goal state x_p is the heuristic's either way, so the problem solved is the same, only the
    start differs."""
    spec, w = scenario.plan, scenario.plan.weights
    ipopt = {"max_iter": spec.solver.max_iter, "tol": spec.solver.tol, **spec.solver.ipopt_options}
    if spec.behaviour == "gait":
        from hamr_cosim.planner.periodic import gait_setup

        setup = gait_setup(model, spec.frequency_hz, scenario.surface.mu, n_intervals=spec.knots, goal_mm=spec.goal_mm,
                           Q11=w.Q11, c1=w.c1, alpha=w.alpha, ipopt=ipopt, symmetry=spec.gait_symmetry)
    else:
        from hamr_cosim.planner.jump import jump_setup

        setup = jump_setup(model, scenario.surface.mu, n_intervals=spec.knots, duration_s=spec.duration_s,
                           apex_mm=spec.apex_mm, apex_weight=w.apex, swing_input_weight=w.swing_input, alpha=w.alpha,
                           ipopt=ipopt)
    setup.clearance_mm, setup.clearance_load_mN = spec.swing_clearance_mm, spec.clearance_load_mN
    setup.friction_margin, setup.slide_weight, setup.lift_mm = spec.friction_margin, w.slide, spec.mean_lift_mm
    if warm_plan is not None:
        setup.guess = warm_guess(setup, warm_plan)
    return setup


def warm_guess(setup, plan: Plan):
    """The plan as the setup's initial guess, after checking that it has the setup's layout (the
    loader checks a scenario's neighbour; this catches a programmatic PlanScenario or a stale
    cache).  A gait keeps its own time step (fixed by frequency and knots, equal here)."""
    from hamr_cosim.planner.guess import plan_guess

    N = setup.n_intervals
    n_q = len(setup.guess.q)
    problems = []
    if plan.periodic != setup.periodic:
        problems.append(f"it is {'periodic' if plan.periodic else 'aperiodic'}, this problem is not")
    if len(plan.u) != N or len(plan.q) != n_q:
        problems.append(f"{len(plan.u)} intervals and {len(plan.q)} configurations, this problem {N} and {n_q}")
    if setup.periodic and abs(plan.h_ms - setup.h) > 1e-9 * setup.h:
        problems.append(f"time step {plan.h_ms:g} ms, this problem's {setup.h:g} ms")
    if problems:
        raise PlannerError(f"plan '{plan.name}' cannot start this problem: {'; '.join(problems)}")
    return plan_guess(plan, h=setup.h if setup.periodic else None)


def make_plan(scenario: PlanScenario, model=None, verbose: bool = False, cache_dir: Path | None = None) -> Plan:
    """Solve the NLP for a scenario and package the result with its checks and metrics (a warm
    start's neighbour plan is looked up, or made, in `cache_dir`, the plan cache by default)."""
    model = _model(model)
    warm_plan = None
    if scenario.warm_start is not None:  # the neighbour's plan: committed, cached, or made now (and cached)
        warm_plan, _ = plan_scenario(scenario.warm_start, model, cache_dir=cache_dir, verbose=verbose)
        if not warm_plan.solver.get("success"):
            raise PlannerError(f"the warm start's plan '{warm_plan.name}' did not converge "
                               f"({warm_plan.solver.get('status')}): plan it alone first, or remove [plan] warm_start")
    t0 = time.perf_counter()
    setup = setup_for(model, scenario, warm_plan)
    setup_time = time.perf_counter() - t0
    sol = build_and_solve(model, setup, verbose=verbose)
    res = checks.residuals(model, sol)
    q = sol.q
    legs = [np.asarray(model.kinematics.functions["leg_position"](qk)) for qk in q]
    com = checks.com_trajectory(model, q)
    N = setup.n_intervals
    times = np.arange(len(q)) * sol.h * 1e-3
    metrics: dict = {}
    if setup.periodic:
        period_s = N * sol.h * 1e-3
        metrics["advance_mm_per_cycle"] = sol.dx
        metrics["com_advance_mm_per_cycle"] = float(com[N, 0] - com[0, 0])
        metrics["mean_velocity_mm_per_cycle"] = float(com[N, 0] - com[0, 0])  # periodic: the cycle's COM advance
        metrics["mean_velocity_mm_per_s"] = metrics["mean_velocity_mm_per_cycle"] / period_s
        metrics["slip"] = checks.slip(model, q[: N + 1], sol.h)
        metrics["slip_marker"] = checks.slip(model, q[: N + 1], sol.h, point="markers")
        heights = checks.swing_heights(model, q[:N])
        metrics["swing_height_mm"] = heights.tolist()  # per leg FL, RL, FR, RR
        metrics["min_swing_height_mm"] = float(heights.min())  # both diagonal pairs lift by at least this
    else:
        period_s = None
        standing = float(model.statics.standing_equilibrium.com[2])
        metrics["standing_com_mm"] = standing
        metrics["apex_com_mm"] = float(com[:, 2].max())
        metrics["apex_ratio"] = metrics["apex_com_mm"] / standing
        metrics["apex_time_s"] = float(times[int(np.argmax(com[:, 2]))])
        metrics["final_com_xy_mm"] = com[-1, :2].tolist()
    scenario_dump = {"name": scenario.name, "surface": scenario.surface.model_dump(mode="json", include={"mu", "name"}),
                     "plan": scenario.plan.model_dump(mode="json")}
    return Plan(
        name=scenario.name, behaviour=scenario.plan.behaviour, periodic=setup.periodic, period_s=period_s, mu=setup.mu,
        h_ms=sol.h, times_s=times.tolist(), q=q.tolist(), u=sol.u.tolist(), knots=sol.knots, lam=sol.lam.tolist(),
        gamma=sol.gamma.tolist(), friction=sol.b.tolist(), beta=sol.beta.tolist(), psi=sol.psi.tolist(),
        eta=sol.eta.tolist(), s=sol.s.tolist(), leg_x=[leg[0].tolist() for leg in legs],
        leg_z=[leg[2].tolist() for leg in legs], com=com.tolist(), metrics=metrics, residuals=res,
        solver={"name": "ipopt", "linear_solver": "mumps", "status": sol.status, "success": sol.success,
                "objective": sol.objective, "iterations": sol.iterations, "solve_time_s": sol.solve_time_s,
                "build_time_s": sol.build_time_s, "setup_time_s": setup_time, "n_variables": sol.n_variables,
                "n_constraints": sol.n_constraints, "stages": sol.stages, "symmetry": setup.symmetry,
                "initial_guess": ("heuristic" if warm_plan is None
                                  else {"plan": warm_plan.name, "cache_key": warm_plan.metadata.get("cache_key"),
                                        "objective": warm_plan.solver.get("objective")})},
        metadata={"model_hash": model_hash(model), "code_hash": code_hash(), "cache_key": plan_key(model, scenario),
                  "casadi": ca.__version__, "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                  "scenario": scenario_dump, "units": {"q": "mm, rad", "u": "V", "forces": "N", "h_ms": "ms",
                                                       "times_s": "s", "psi_eta": "mm/ms", "s": "mN*mm"}},
    )


def _without_none(value):
    """A [plan] document without its unset (None) keys: a key added to the schema later, with a
    None default, does not make a committed plan a different problem."""
    if isinstance(value, dict):
        return {k: _without_none(v) for k, v in value.items() if v is not None}
    return value


def committed_plan(scenario: PlanScenario, model) -> Plan | None:
    """The plan shipped in scenarios/plans/ for this scenario, if it was made for the same robot
    mechanics and the same [surface] and [plan] (its residuals are re-checked by the test suite),
    so that a change of the planner's code does not force re-planning the paper's gaits."""
    from hamr_cosim.paths import SCENARIO_DIR

    path = SCENARIO_DIR / "plans" / f"{scenario.name}.plan.json"
    if not path.is_file():
        return None
    plan = Plan.read(path)
    meta = plan.metadata
    same_problem = (_without_none(meta.get("scenario", {}).get("plan")) == _without_none(scenario.plan.model_dump(mode="json"))
                    and meta.get("scenario", {}).get("surface", {}).get("mu") == scenario.surface.mu)
    if meta.get("model_hash") == model_hash(model) and same_problem and plan.solver.get("success"):
        return plan
    return None


@contextmanager
def _planning(cached: Path):
    """An exclusive lock (flock) on the cache entry while its plan is made, so that the processes
    of a sweep that need the same plan wait for the first instead of solving it again each."""
    import fcntl

    cached.parent.mkdir(parents=True, exist_ok=True)
    with open(cached.with_name(f".{cached.name}.lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def plan_scenario(scenario: PlanScenario, model=None, out: Path | str | None = None, use_cache: bool = True,
                  cache_dir: Path | None = None, verbose: bool = False) -> tuple[Plan, Path]:
    """Plan a scenario, or reuse the cached plan with the same content hash.  Returns the plan and
    the path of its .plan.json (written to `out` if given, else to the cache)."""
    model = _model(model)
    key = plan_key(model, scenario)
    cached = cached_plan_path(key, scenario.name, cache_dir)
    shipped = committed_plan(scenario, model) if use_cache else None
    if shipped is not None:
        plan = shipped
    elif use_cache and cached.is_file():
        plan = Plan.read(cached)
    else:
        with _planning(cached):  # concurrent trials of a sweep that need the same plan make it once
            if use_cache and cached.is_file():  # made by another process while this one waited
                plan = Plan.read(cached)
            else:
                plan = make_plan(scenario, model, verbose=verbose, cache_dir=cache_dir)
                if not plan.solver["success"]:
                    # keep failed plans out of the cache, but still return them (callers decide)
                    plan.write(cached.with_name(cached.name.replace(".plan.json", ".failed.plan.json")))
                else:
                    plan.write(cached)  # atomically (Plan.write): readers never see half a plan
    if out is not None:
        out = Path(out)
        if not out.name.endswith(".plan.json"):
            out = out.with_name(out.name.removesuffix(".csv").removesuffix(".plan") + ".plan.json")
        plan.write(out)
        return plan, out
    return plan, cached


__all__ = ["PlannerError", "make_plan", "plan_scenario", "setup_for"]
