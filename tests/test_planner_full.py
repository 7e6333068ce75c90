"""Full plans: the paper's 9 gaits and the vertical jump, planned from scratch into an empty
cache, checked against the README's figures (goal advance, swing height), and re-simulated.  The 2 Hz and 10 Hz card-stock gaits
(about 25 s each) run in the default suite; the rest are marked slow (`./dev test -m slow`)."""

import pytest

from hamr_cosim.paths import SCENARIO_DIR
from hamr_cosim.planner import plan_scenario
from hamr_cosim.planner.cache import code_hash
from hamr_cosim.planner.checks import residuals
from hamr_cosim.planner.resimulate import resimulate_plan
from hamr_cosim.scenario import load_scenario

GAITS = [f"gait-{f}hz-{s}" for f in (2, 10, 30) for s in ("teflon", "cardstock", "sandpaper")]
EVERY_RUN = {"gait-2hz-cardstock", "gait-10hz-cardstock"}


def _check(model, plan):
    assert plan.solver["success"], plan.solver["status"]
    res = residuals(model, plan.solution_view())
    assert res["del_residual"] < 1e-6 and res["loop_constraint_mm"] < 1e-8
    assert res["complementarity_scaled"] < 1e-4 and res["bound_violation"] <= 0.0
    return res


@pytest.mark.parametrize("name", [pytest.param(n, marks=[] if n in EVERY_RUN else [pytest.mark.slow]) for n in GAITS])
def test_gait_converges_and_walks(name, model, tmp_path):
    plan, _ = plan_scenario(load_scenario(SCENARIO_DIR / f"{name}.toml").planning_problem(), model=model, cache_dir=tmp_path, use_cache=False)
    _check(model, plan)
    assert plan.metadata["code_hash"] == code_hash()  # solved by this code, not read from scenarios/plans/
    velocity = plan.metrics["mean_velocity_mm_per_cycle"]
    print(f"{name}: {velocity:.2f} mm/cycle, slip {plan.metrics['slip']:.3f}, "
          f"{plan.solver['iterations']} iterations, {plan.solver['solve_time_s']:.0f} s")
    assert velocity == pytest.approx(12.0, rel=0.02)  # goal_mm = 12: the paper's "twice the swing" rule
    assert plan.metrics["min_swing_height_mm"] >= 0.5 - 1e-6  # both diagonal pairs lift
    assert plan.solver["stages"]["polish"]["max_configuration_change"] < 1e-3


@pytest.mark.slow
def test_jump_reaches_the_apex(model, tmp_path):
    plan, _ = plan_scenario(load_scenario(SCENARIO_DIR / "jump-cardstock.toml").planning_problem(), model=model, cache_dir=tmp_path, use_cache=False)
    _check(model, plan)
    standing = model.statics.standing_equilibrium.com[2]
    assert plan.metrics["apex_com_mm"] >= 1.7 * standing


@pytest.mark.parametrize("name, tolerance_mm", [("gait-10hz-cardstock", 2.0), ("gait-30hz-teflon", 0.002),
                                                ("jump-cardstock", 0.005)])
def test_committed_plan_resimulates(name, tolerance_mm, model):
    """The contact time-stepper (the knot equations solved step by step, exact complementarity)
    driven by the plan's inputs follows the planned chassis through the first cycle (the jump:
    its whole horizon).  Measured: 1.0, 0.0004 and 0.0013 mm; the 10 Hz gait is the sensitive one
    (the stepper picks its own contact modes within the first cycle, README)."""
    from hamr_cosim.planner.plan import Plan

    plan = Plan.read(SCENARIO_DIR / "plans" / f"{name}.plan.json")
    result = resimulate_plan(model, plan, cycles=1)
    error = result["per_cycle_position_error_mm"][0] if plan.periodic else result["max_position_error_mm"]
    print(f"{name}: re-simulation error {error:.4f} mm")
    assert result["failed_steps"] == 0
    assert error < tolerance_mm


@pytest.mark.slow
def test_a_warm_started_gait_satisfies_the_same_checks(model, tmp_path):
    """10 Hz sandpaper started from the committed card-stock plan ([plan] warm_start): a plan like
    any other (residuals, the goal advance, both pairs lifting, the polish close), another local
    optimum than the cold start's (measured: 5.8137 against 4.7201, 163 iterations)."""
    import copy

    from hamr_cosim.scenario import load_scenario_data
    from hamr_cosim.scenario.loader import read_scenario_document

    path = SCENARIO_DIR / "gait-10hz-sandpaper.toml"
    doc = copy.deepcopy(read_scenario_document(path))
    doc["plan"]["warm_start"] = "gait-10hz-cardstock"
    problem = load_scenario_data(doc, path).planning_problem()
    plan, _ = plan_scenario(problem, model=model, cache_dir=tmp_path)
    _check(model, plan)
    assert plan.solver["initial_guess"]["plan"] == "gait-10hz-cardstock"
    assert plan.metrics["mean_velocity_mm_per_cycle"] == pytest.approx(12.0, rel=0.02)
    assert plan.metrics["min_swing_height_mm"] >= 0.5 - 1e-6
    assert plan.solver["stages"]["polish"]["max_configuration_change"] < 1e-3
