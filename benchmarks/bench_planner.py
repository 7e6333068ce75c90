"""Planner benchmark: wall time per plan (median of repeated solves), IPOPT iterations and the
problem size (variables, constraints) for each gait and the jump.

    .venv/bin/python benchmarks/bench_planner.py [--repeats N] [--scenarios gait-10hz-cardstock ...]
    .venv/bin/python benchmarks/bench_planner.py --table    # the committed plans' figures, no solving

The element derivatives are compiled once per robot and model source (about 80 s, cached in
build/planner/; a first run reports it in the build column); the solver for a given knot count is
built once and reused: the surface and the cost numbers are NLP parameters.  Each repeat solves
from the same heuristic initial guess (IPOPT's path is deterministic: the iterations repeat).  The
machine is shared: medians, not single runs.  (The paper's MATLAB/SNOPT implementation needs
several minutes per plan.)
"""

from __future__ import annotations

import argparse
import statistics
import time

from hamr_cosim.paths import SCENARIO_DIR

DEFAULT = [f"gait-{f}hz-{s}" for f in (2, 10, 30) for s in ("teflon", "cardstock", "sandpaper")] + ["jump-cardstock"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scenarios", nargs="*", default=DEFAULT)
    parser.add_argument("--table", action="store_true",
                        help="print the committed plans' table (velocity, slip, solve figures, re-simulation error)")
    parser.add_argument("--cycles", type=int, default=3, help="--table: cycles to re-simulate each gait")
    args = parser.parse_args()
    if args.table:
        table(args.scenarios, args.cycles)
        return

    from hamr_cosim.model import load_model
    from hamr_cosim.planner.api import setup_for
    from hamr_cosim.planner.nlp import build_and_solve
    from hamr_cosim.planner.spec import load_scenario

    model = load_model()
    print(f"{'scenario':24s} {'median s':>9s} {'min s':>7s} {'build s':>8s} {'iter':>5s} {'vars':>6s} {'cons':>6s}  status")
    for name in args.scenarios:
        scenario = load_scenario(SCENARIO_DIR / f"{name}.toml")
        times, builds, sol = [], [], None
        for _ in range(args.repeats):
            setup = setup_for(model, scenario)
            t0 = time.perf_counter()
            sol = build_and_solve(model, setup)
            times.append(time.perf_counter() - t0 - sol.build_time_s)
            builds.append(sol.build_time_s)
        print(f"{name:24s} {statistics.median(times):9.1f} {min(times):7.1f} {max(builds):8.1f} {sol.iterations:5d} "
              f"{sol.n_variables:6d} {sol.n_constraints:6d}  {sol.status}", flush=True)


def table(names, cycles: int) -> None:
    """Gait table of the committed plans (scenarios/plans/), with the contact time-stepper's
    re-simulation error of the chassis position (first cycle, and the last of `cycles`)."""
    from hamr_cosim.model import load_model
    from hamr_cosim.planner.plan import Plan
    from hamr_cosim.planner.resimulate import ContactStepper, resimulate_plan

    model = load_model()
    stepper = ContactStepper(model)
    print(f"{'plan':22s} {'mm/cycle':>8s} {'slip':>6s} {'solve s':>7s} {'iter':>5s} {'vars':>6s} {'cons':>6s} "
          f"{'resim 1st':>9s} {'resim last':>10s}  status")
    for name in names:
        path = SCENARIO_DIR / "plans" / f"{name}.plan.json"
        if not path.is_file():
            print(f"{name:22s} (no committed plan)")
            continue
        plan = Plan.read(path)
        sim = resimulate_plan(model, plan, cycles=cycles if plan.periodic else 1, stepper=stepper)
        s, m = plan.solver, plan.metrics
        if plan.periodic:
            figures = f"{m['mean_velocity_mm_per_cycle']:8.2f} {m['slip']:6.3f}"
            errors = f"{sim['per_cycle_position_error_mm'][0]:9.2e} {sim['per_cycle_position_error_mm'][-1]:10.2e}"
        else:
            figures = f"apex {m['apex_com_mm']:.2f} mm ({m['apex_ratio']:.2f}x)"
            errors = f"{sim['max_position_error_mm']:9.2e} {'':10s}"
        print(f"{name:22s} {figures} {s['solve_time_s']:7.0f} {s['iterations']:5d} {s['n_variables']:6d} "
              f"{s['n_constraints']:6d} {errors}  {s['status']}", flush=True)


if __name__ == "__main__":
    main()
