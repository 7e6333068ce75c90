"""Planner benchmark: wall time per plan (median of repeated solves), IPOPT iterations and the
problem size (variables, constraints) for each gait and the jump.

    .venv/bin/python benchmarks/bench_planner.py [--repeats N] [--scenarios gait-10hz-cardstock ...]
    .venv/bin/python benchmarks/bench_planner.py --table    # the committed plans' figures, no solving
    .venv/bin/python benchmarks/bench_planner.py --variant planner: --variant metis:mumps_pivot_order=5
                                      # IPOPT option sets side by side, their repeats interleaved
    .venv/bin/python benchmarks/bench_planner.py --scenarios gait-10hz-teflon --warm-from gait-10hz-cardstock
                                      # cold beside warm: started from a neighbour's plan ([plan] warm_start)

The element derivatives are compiled once per robot and model source (cached in build/planner/; a
first run reports it in the build column, the compiler's own CPU time is not in the CPU column);
the solver for a given knot count is built once and reused: the surface and the cost numbers are
NLP parameters.  Each repeat solves from the same heuristic initial guess (IPOPT's path is
deterministic: the iterations repeat).  The machine is shared: medians, not single runs.  (The paper's MATLAB/SNOPT implementation needs
several minutes per plan.)
"""

from __future__ import annotations

import argparse
import dataclasses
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
    parser.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                        help="IPOPT options over the planner's own (NAME: alone is the planner's); the variants' "
                             "repeats are interleaved, so a shared machine's load falls on all alike")
    parser.add_argument("--warm-from", action="append", default=[], metavar="SCENARIO",
                        help="also solve each scenario from this neighbour's plan (committed or cached, as [plan] "
                             "warm_start uses it), with each variant's options, beside the cold start")
    parser.add_argument("--mu", type=float, default=None,
                        help="plan the scenarios on this friction instead of their own (a neighbour with no scenario "
                             "file, e.g. the jump on Teflon: --scenarios jump-cardstock --mu 0.29)")
    args = parser.parse_args()
    if args.table:
        table(args.scenarios, args.cycles)
        return

    from hamr_cosim.model import load_model
    from hamr_cosim.planner.api import plan_scenario, setup_for
    from hamr_cosim.planner.nlp import build_and_solve
    from hamr_cosim.scenario import load_scenario

    options_of = dict(_variant(text) for text in args.variant) or {"": {}}
    model = load_model()
    starts = {"": None}  # label -> the neighbour's plan (None: the heuristic)
    for neighbour in args.warm_from:
        starts[f"from {neighbour}"] = plan_scenario(load_scenario(SCENARIO_DIR / f"{neighbour}.toml").planning_problem(),
                                                    model)[0]
    variants = {f"{start} {label}".strip(): (options, start) for start in starts for label, options in options_of.items()}
    print(f"{'scenario':32s} {'median s':>9s} {'min s':>7s} {'CPU s':>6s} {'build s':>8s} {'iter':>5s} {'vars':>6s} {'cons':>6s}  status")
    for name in args.scenarios:
        scenario = load_scenario(SCENARIO_DIR / f"{name}.toml").planning_problem()
        if args.mu is not None:
            scenario = dataclasses.replace(scenario, name=f"{name}@mu{args.mu:g}",
                                           surface=scenario.surface.model_copy(update={"mu": args.mu}))
        runs = {variant: ([], [], [], None) for variant in variants}
        for _ in range(args.repeats):
            for variant, (options, start) in variants.items():
                times, cpu_times, builds, _ = runs[variant]
                setup = setup_for(model, scenario, warm_plan=starts[start] if start else None)
                setup.ipopt.update(options)
                t0, cpu0 = time.perf_counter(), time.process_time()
                sol = build_and_solve(model, setup)
                times.append(time.perf_counter() - t0 - sol.build_time_s)
                # this process' CPU time (the build included): on a shared machine the wall time
                # measures the other jobs as well
                cpu_times.append(time.process_time() - cpu0)
                builds.append(sol.build_time_s)
                runs[variant] = (times, cpu_times, builds, sol)
        for variant, (times, cpu_times, builds, sol) in runs.items():
            label = f"{scenario.name} {variant}".strip()  # with --mu: NAME@muX
            print(f"{label:32s} {statistics.median(times):9.1f} {min(times):7.1f} {statistics.median(cpu_times):6.1f} "
                  f"{max(builds):8.1f} {sol.iterations:5d} {sol.n_variables:6d} {sol.n_constraints:6d}  {sol.status} "
                  f"(objective {sol.objective:.9g}{f', advance {sol.dx:.3f} mm/cycle' if sol.dx else ''})", flush=True)


def _variant(text: str) -> tuple[str, dict]:
    """'amd:mumps_pivot_order=0,mu_init=0.1' -> ('amd', {'mumps_pivot_order': 0, 'mu_init': 0.1})."""
    name, _, assignments = text.partition(":")
    options = {}
    for assignment in filter(None, assignments.split(",")):
        key, _, value = assignment.partition("=")
        for convert in (int, float, str):
            try:
                options[key.strip()] = convert(value.strip())
                break
            except ValueError:
                continue
    return name, options


def table(names, cycles: int) -> None:
    """Markdown table of the committed plans (scenarios/plans/): advance, slip at the foot tip and
    at the marker, the lowest foot's swing height, solve figures, the contact time-stepper's
    re-simulation error of the chassis (first cycle and the last of `cycles`, each step started at
    the plan's knot), and one cycle replayed open loop in the mechanics FMU (advance ratio,
    largest chassis error)."""
    from hamr_cosim.cosim.replay import replay_plan
    from hamr_cosim.fmu.build import DEFAULT_BUILD_DIR
    from hamr_cosim.model import load_model
    from hamr_cosim.planner.plan import Plan
    from hamr_cosim.planner.resimulate import ContactStepper, resimulate_plan

    model = load_model()
    stepper = ContactStepper(model)
    mechanics = DEFAULT_BUILD_DIR / "sfb_mechanics.fmu"
    print("| plan | knots (h ms) | mm/cycle | slip tip / marker | min swing mm | solve s | iterations | variables / constraints "
          "| re-sim 1st / last cycle (mm) | FMU replay, 1 cycle: advance, chassis mm |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        path = SCENARIO_DIR / "plans" / f"{name}.plan.json"
        if not path.is_file():
            print(f"| {name} | (no committed plan) |")
            continue
        plan = Plan.read(path)
        sim = resimulate_plan(model, plan, cycles=cycles if plan.periodic else 1, stepper=stepper, guess_from_plan=True)
        replay = replay_plan(plan, mechanics, cycles=1.0, input_mode="midpoint").summary()
        s, m = plan.solver, plan.metrics
        knots = f"{len(plan.u)} ({plan.h_ms:.3g})"
        if plan.periodic:
            figures = (f"{m['mean_velocity_mm_per_cycle']:.2f} | {m['slip']:.3f} / {m['slip_marker']:.3f} | "
                       f"{m['min_swing_height_mm']:.2f}")
            errors = f"{sim['per_cycle_position_error_mm'][0]:.2g} / {sim['per_cycle_position_error_mm'][-1]:.2g}"
            fmu = f"{replay['advance_ratio']:.2f}, {replay['chassis_mm']:.2f}"
        else:
            figures = f"COM apex {m['apex_com_mm']:.2f} mm ({m['apex_ratio']:.2f} x standing) | | "
            errors = f"{sim['max_position_error_mm']:.2g}"
            fmu = f"chassis {replay['chassis_mm']:.2f}"
        print(f"| {name} | {knots} | {figures} | {s['solve_time_s']:.0f} | {s['iterations']} | "
              f"{s['n_variables']} / {s['n_constraints']} | {errors} | {fmu} |", flush=True)


if __name__ == "__main__":
    main()
