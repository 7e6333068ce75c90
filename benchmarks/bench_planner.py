"""Planner benchmark: wall time per plan (median of repeated solves), IPOPT iterations and the
problem size (variables, constraints) for each gait and the jump.

    .venv/bin/python benchmarks/bench_planner.py [--repeats N] [--scenarios gait-10hz-cardstock ...]

The solver for a given knot count is built once (symbolic expansion and derivative generation,
reported separately as build time) and reused: the surface and the cost numbers are NLP
parameters.  Each repeat solves from the same heuristic initial guess.  The machine is shared:
medians, not single runs.  (The paper's MATLAB/SNOPT implementation needs several minutes per plan.)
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
    args = parser.parse_args()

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


if __name__ == "__main__":
    main()
