"""End to end on a short, coarse problem (CI): plan a 6-knot 10 Hz gait on card-stock, check the
solution against the model's own equations, write and read the plan files, hit the cache, and
re-simulate the planned inputs with the contact time-stepper."""

import json

import numpy as np
import pytest

from test_planner_plans import check_playback_rows

from hamr_cosim.planfile import read_plan_csv
from hamr_cosim.planner import plan_scenario
from hamr_cosim.planner.checks import residuals
from hamr_cosim.planner.plan import Plan
from hamr_cosim.planner.resimulate import resimulate_plan
from hamr_cosim.scenario import PlanScenario, PlanSpec
from hamr_cosim.scenario.schema import Surface

# the planner takes the parsed problem: no file
COARSE = PlanScenario("coarse-10hz-cardstock", Surface(mu=0.51), PlanSpec(behaviour="gait", frequency_hz=10, knots=6))


@pytest.fixture(scope="module")
def coarse(tmp_path_factory, model):
    folder = tmp_path_factory.mktemp("plans")
    scenario = COARSE
    plan, path = plan_scenario(scenario, model=model, out=folder / "coarse.plan.json", cache_dir=folder / "cache")
    return scenario, plan, path, folder


def test_coarse_gait_converges_and_satisfies_the_dynamics(coarse, model):
    _, plan, _, _ = coarse
    assert plan.solver["success"], plan.solver["status"]
    # recomputed from the model's functions, not taken from the solver
    res = residuals(model, plan.solution_view())
    assert res["del_residual"] < 1e-6
    assert res["loop_constraint_mm"] < 1e-8
    assert res["complementarity_scaled"] < 1e-4  # mN·mm: γ·φ, ψ·g2, β·η
    assert res["friction_g1"] < 1e-8 and res["friction_cone_violation_N"] < 1e-9
    assert res["min_foot_height_mm"] > -1e-8
    u = plan.array("u")
    assert u.min() >= 0.0 and u.max() <= 225.0
    flexures = [model.description.index[n] for n in model.description.flexure_coordinates]
    assert np.abs(plan.array("q")[:, flexures]).max() <= np.pi / 4
    assert plan.array("gamma").min() >= 0 and plan.array("beta").min() >= 0
    # the robot is carried by the ground: mean normal force equals the weight
    weight = model.description.total_mass * -model.description.gravity[2]
    assert plan.array("gamma").sum(axis=1).mean() == pytest.approx(weight, rel=0.05)


def test_coarse_gait_walks_forward(coarse):
    _, plan, _, _ = coarse
    assert plan.metrics["mean_velocity_mm_per_cycle"] > 5.0
    assert 0.0 <= plan.metrics["slip"] < 1.0


def test_plan_files_follow_the_playback_contract(coarse):
    _, plan, path, _ = coarse
    data = json.loads(path.read_text())
    for key in ("times_s", "q", "u", "lam", "gamma", "friction", "s", "leg_x", "leg_z"):
        assert key in data
    for key in ("model_hash", "code_hash", "cache_key"):
        assert len(data["metadata"][key]) >= 16
    for key in ("status", "objective", "iterations", "solve_time_s", "n_variables", "n_constraints"):
        assert key in data["solver"]
    csv = read_plan_csv(path.with_name("coarse.plan.csv"))
    assert csv["periodic"] and csv["period_s"] == pytest.approx(0.1)
    assert len(csv["times_s"]) == 12 and csv["times_s"][-1] < csv["period_s"]  # knots and interval midpoints
    check_playback_rows(plan, csv)
    assert Plan.read(path).metrics == plan.metrics


def test_second_request_is_served_from_the_cache(coarse, model):
    scenario, plan, _, folder = coarse
    again, cached_path = plan_scenario(scenario, model=model, cache_dir=folder / "cache")
    assert cached_path.parent == folder / "cache" and plan.metadata["cache_key"] in cached_path.name
    assert again.metadata["created_utc"] == plan.metadata["created_utc"]
    changed = PlanScenario(COARSE.name, Surface(mu=0.29), COARSE.plan)
    from hamr_cosim.planner.cache import plan_key

    assert plan_key(model, changed) != plan.metadata["cache_key"]


def test_resimulated_inputs_reproduce_the_planned_chassis(coarse, model):
    """The contact time-stepper, each step started at the plan's knot (on so coarse a plan the
    feet jump by the swing clearance between knots; from a constant-velocity guess the stepper
    does not find that step's contact solution), follows the planned chassis."""
    _, plan, _, _ = coarse
    result = resimulate_plan(model, plan, cycles=1, guess_from_plan=True)
    assert result["failed_steps"] == 0
    print(f"re-simulation error over one cycle: {result['max_position_error_mm']:.2e} mm, "
          f"{result['max_orientation_error_rad']:.2e} rad")
    assert result["max_position_error_mm"] < 0.05 * plan.metrics["advance_mm_per_cycle"]


def test_a_warm_started_plan_satisfies_the_dynamics(coarse, model):
    """Teflon started from the card-stock plan (the [plan] warm_start of a scenario): the same
    residual checks as any plan, the start recorded in the plan, and on this coarse gait the same
    optimum as from the heuristic (measured: 2.0491365 either way)."""
    scenario, card, _, folder = coarse
    cold_spec = PlanScenario("coarse-10hz-teflon", Surface(mu=0.29), COARSE.plan)
    warm_spec = PlanScenario(cold_spec.name, cold_spec.surface, COARSE.plan.model_copy(update={"warm_start": COARSE.name}),
                             warm_start=scenario)
    cold, _ = plan_scenario(cold_spec, model=model, cache_dir=folder / "cache")
    warm, path = plan_scenario(warm_spec, model=model, cache_dir=folder / "cache")
    assert warm.solver["success"], warm.solver["status"]
    res = residuals(model, warm.solution_view())
    assert res["del_residual"] < 1e-6 and res["loop_constraint_mm"] < 1e-8
    assert res["complementarity_scaled"] < 1e-4 and res["bound_violation"] <= 0.0
    check_playback_rows(warm, read_plan_csv(path.with_name(path.name.replace(".plan.json", ".plan.csv"))))
    assert cold.solver["initial_guess"] == "heuristic"
    assert warm.solver["initial_guess"] == {"plan": COARSE.name, "cache_key": card.metadata["cache_key"],
                                            "objective": card.solver["objective"]}
    assert warm.metadata["cache_key"] != cold.metadata["cache_key"]
    assert warm.solver["objective"] == pytest.approx(cold.solver["objective"], rel=1e-6)


def test_a_plan_of_another_layout_cannot_start_a_problem(coarse, model):
    from hamr_cosim.planner.api import setup_for
    from hamr_cosim.planner.nlp import PlannerError

    _, card, _, _ = coarse
    other = PlanScenario("coarse-10hz-8", Surface(mu=0.51), PlanSpec(behaviour="gait", frequency_hz=10, knots=8))
    with pytest.raises(PlannerError, match="cannot start this problem: 6 intervals and 8 configurations, this problem 8 and 10"):
        setup_for(model, other, warm_plan=card)
