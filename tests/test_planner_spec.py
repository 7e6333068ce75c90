"""The planner's problem in a scenario ([surface], [plan] with source = "planned"): one schema with
the co-simulation's, every bound refused with one message naming the file, the key and the fix,
and `plan` and `validate` accepting and rejecting the same files."""

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import tomli_w

from hamr_cosim.paths import SCENARIO_DIR
from hamr_cosim.scenario import PlanSpec, ScenarioError, load_scenario, load_scenario_data
from hamr_cosim.scenario.loader import read_scenario_document

CLI = [str(Path(sys.executable).parent / "hamr-cosim")]
GAIT = SCENARIO_DIR / "gait-10hz-cardstock.toml"  # [plan] source = "planned", behaviour = "gait", 10 Hz, 40 knots


def _gait(**plan) -> dict:
    """The shipped 10 Hz card-stock gait's document, its [plan] keys replaced or (None) removed."""
    doc = copy.deepcopy(read_scenario_document(GAIT))
    for key, value in plan.items():
        if value is None:
            doc["plan"].pop(key, None)
        else:
            doc["plan"][key] = value
    return doc


def _refused(doc: dict) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        load_scenario_data(doc, "g.toml")
    err = info.value
    assert str(err).startswith("g.toml: [") and " Fix: " in str(err) and "\n" not in str(err)
    return err


def test_every_committed_planning_scenario_validates():
    planned = [p for p in SCENARIO_DIR.glob("*.toml") if 'source = "planned"' in p.read_text()]
    names = {load_scenario(p).planning_problem().name for p in planned}
    gaits = {f"gait-{f}hz-{s}" for f in (2, 10, 30) for s in ("teflon", "cardstock", "sandpaper")}
    assert gaits | {"jump-cardstock"} <= names


def test_every_planned_scenario_plays_its_committed_plan(model):
    """`run` re-plans only when the problem changed: each shipped planned scenario finds its
    committed plan (a schema key added later with a None default, such as lift_mm, is no change)."""
    from hamr_cosim.planner.api import committed_plan

    planned = [p for p in SCENARIO_DIR.glob("*.toml") if 'source = "planned"' in p.read_text()]
    assert planned
    refused = [p.name for p in planned if committed_plan(load_scenario(p).planning_problem(), model) is None]
    assert not refused


def test_defaults_are_the_papers_weights():
    problem = load_scenario_data(_gait(weights=None, knots=None), "g.toml").planning_problem()
    assert problem.surface.mu == 0.51  # card-stock, paper Sec. II-C
    assert problem.plan.frequency_hz == 10 and problem.plan.knots == 30
    w = problem.plan.weights
    assert 10 <= w.Q11 <= 50 and 10 <= w.c1 <= 50 and w.alpha == 100  # paper: Q11, c1 10..50, alpha ~1e2
    assert problem.plan.swing_clearance_mm == 0.5 and problem.plan.gait_symmetry == "trot"


def test_a_heuristic_scenario_has_nothing_to_plan():
    sc = load_scenario(SCENARIO_DIR / "trot_10hz_cardstock_heuristic.toml")
    with pytest.raises(ScenarioError) as info:
        sc.planning_problem()
    assert info.value.key == "plan.source" and "nothing to plan" in str(info.value)


# (key written, value, the key named, words of the message): one case per bound of the schema
BAD_PLAN = [
    ("knotz", 3, "plan.knotz", ["unknown key", "did you mean 'knots'"]),
    ("behaviour", "hop", "plan.behaviour", ["'gait' or 'jump'"]),
    ("knots", 2, "plan.knots", ["greater than or equal to 4"]),
    ("knots", 401, "plan.knots", ["less than or equal to 400"]),
    ("knots", 41, "plan.knots", ["must be even"]),  # the trot plans half of the 41 intervals
    ("frequency_hz", 0, "plan.frequency_hz", ["greater than or equal to 0.01"]),
    ("frequency_hz", -2, "plan.frequency_hz", ["greater than or equal to 0.01"]),
    ("frequency_hz", 5000, "plan.frequency_hz", ["less than or equal to 1000"]),
    ("frequency_hz", "fast", "plan.frequency_hz", ["valid number"]),
    # h = 1/(f knots): 0.4 Hz x 40 knots = 62.5 ms > 50 ms (the lower bound: test_a_time_step_below_0_1_ms)
    ("frequency_hz", 0.4, "plan.frequency_hz", ["62.5 ms", "outside 0.1..50.0 ms", "between 0.5 and 250 Hz"]),
    ("symmetry", "diagonal", "plan.symmetry", ["'trot' or 'none'"]),
    ("apex_mm", 0, "plan.apex_mm", ["greater than 0"]),
    ("duration_s", 0, "plan.duration_s", ["greater than 0"]),
    ("duration_s", 1.5, "plan.duration_s", ["less than or equal to 1"]),
    ("clearance_mm", -0.1, "plan.clearance_mm", ["greater than or equal to 0"]),
    ("clearance_mm", 6, "plan.clearance_mm", ["less than or equal to 5"]),
    ("clearance_load_mN", 0, "plan.clearance_load_mN", ["greater than 0"]),
    ("clearance_load_mN", 15, "plan.clearance_load_mN", ["less than or equal to 14"]),
    ("friction_margin", 0, "plan.friction_margin", ["greater than 0"]),
    ("friction_margin", 1.2, "plan.friction_margin", ["less than or equal to 1"]),
    ("lift_mm", -1, "plan.lift_mm", ["greater than or equal to 0"]),
    ("lift_mm", 5.5, "plan.lift_mm", ["less than or equal to 5"]),
    ("weights", {"Q11": 0}, "plan.weights.Q11", ["greater than 0"]),
    ("weights", {"c1": -1}, "plan.weights.c1", ["greater than or equal to 0"]),
    ("weights", {"alpha": 0}, "plan.weights.alpha", ["greater than 0"]),
    ("weights", {"apex": 0}, "plan.weights.apex", ["greater than 0"]),
    ("weights", {"swing_input": -1}, "plan.weights.swing_input", ["greater than or equal to 0"]),
    ("weights", {"slide": -0.5}, "plan.weights.slide", ["greater than or equal to 0"]),
    ("weights", {"Q12": 1.0}, "plan.weights.Q12", ["unknown key", "did you mean 'Q11'"]),
    ("solver", {"max_iter": 0}, "plan.solver.max_iter", ["greater than or equal to 1"]),
    ("solver", {"max_iter": 100001}, "plan.solver.max_iter", ["less than or equal to 100000"]),
    ("solver", {"tol": 0}, "plan.solver.tol", ["greater than 0"]),
    ("solver", {"tol": 0.01}, "plan.solver.tol", ["less than 0.01"]),
    ("solver", {"mu_strategy": "probing"}, "plan.solver.mu_strategy", ["'adaptive' or 'monotone'"]),
    ("warm_start", "", "plan.warm_start", ["at least 1 character"]),
]


@pytest.mark.parametrize("key,value,named,words", BAD_PLAN, ids=[f"{c[2]}={c[1]}" for c in BAD_PLAN])
def test_each_plan_bound_is_one_error_naming_file_key_and_fix(key, value, named, words):
    err = _refused(_gait(**{key: value}))
    assert err.key == named, str(err)
    for w in words:
        assert w in str(err), str(err)


def test_a_time_step_below_0_1_ms():
    doc = _gait(frequency_hz=30, knots=400)  # h = 1/(30 Hz x 400) = 0.083 ms
    doc["duration_cycles"] = 30  # 1 s: longer than the ramp
    err = _refused(doc)
    assert err.key == "plan.frequency_hz" and "0.0833 ms" in str(err) and "between 0.05 and 25 Hz" in str(err)


def test_a_planned_plan_needs_its_behaviour():
    err = _refused(_gait(behaviour=None))
    assert err.key == "plan.behaviour" and "behaviour = \"gait\"" in err.fix


def test_a_jump_has_no_stride_frequency_and_no_trot():
    jump = read_scenario_document(SCENARIO_DIR / "jump-cardstock.toml")
    with_frequency = copy.deepcopy(jump)
    with_frequency["plan"]["frequency_hz"] = 10
    err = _refused(with_frequency)
    assert err.key == "plan.frequency_hz" and "a jump has no stride frequency" in str(err)
    trot = copy.deepcopy(jump)
    trot["plan"]["symmetry"] = "trot"
    assert _refused(trot).key == "plan.symmetry"


@pytest.mark.parametrize("mu,words", [(-0.1, "greater than or equal to 0"), (5.1, "less than or equal to 5")])
def test_the_friction_bound(mu, words):
    doc = _gait()
    doc["surface"]["mu"] = mu
    err = _refused(doc)
    assert err.key == "surface.mu" and words in str(err)


def test_the_friction_bound_admits_frictionless_and_every_paper_surface():
    doc = _gait()
    for mu in (0.0, 0.29, 0.51, 1.02, 5.0):  # frictionless; Teflon, card-stock, sandpaper (paper Sec. II-C)
        doc["surface"]["mu"] = mu
        assert load_scenario_data(doc, "g.toml").planning_problem().surface.mu == mu


def test_a_planned_plan_needs_the_surface():
    doc = _gait()
    del doc["surface"]
    err = _refused(doc)
    assert err.key == "surface.mu" and "[surface]" in err.fix


def test_planner_keys_need_source_planned():
    err = _refused(_gait(source="heuristic"))
    assert err.key == "plan.behaviour" and 'source = "planned"' in err.fix


def test_a_plan_spec_outside_a_scenario_names_the_key():
    assert PlanSpec(behaviour="gait", frequency_hz=2.0, knots=20).weights.Q11 == 20.0
    with pytest.raises(ScenarioError, match=r"\[plan.frequency_hz\] a gait needs a stride frequency"):
        PlanSpec(behaviour="gait")


def _cli(*args):
    return subprocess.run([*CLI, *args], capture_output=True, text=True)


@pytest.mark.parametrize("edit", [{"surface": {"mu": 7.0}}, {"plan": {"knots": 41}}, {"plan": {"speed": 3}}],
                         ids=["mu-7", "odd-knots", "unknown-key"])
def test_plan_and_validate_reject_the_same_files_with_the_same_message(tmp_path, edit):
    """mu = 7 on a planned gait: `validate` said ok (mu <= 10) where `plan` refused it (mu <= 5)."""
    doc = _gait()
    for table, keys in edit.items():
        doc[table].update(keys)
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(doc))
    validate, plan = _cli("validate", str(path)), _cli("plan", str(path))
    assert validate.returncode == plan.returncode == 2
    assert validate.stderr == plan.stderr and str(path) in plan.stderr and "Fix: " in plan.stderr
    assert "Traceback" not in validate.stderr + plan.stderr


def test_plan_accepts_what_validate_accepts(tmp_path):
    """The shipped gait plays its committed plan: `plan` finds it (no solve) and writes it."""
    out = tmp_path / "g.plan.json"
    assert _cli("validate", str(GAIT)).returncode == 0
    plan = _cli("plan", str(GAIT), "--out", str(out))
    assert plan.returncode == 0, plan.stderr
    assert out.is_file() and out.with_name("g.plan.csv").is_file()


# ----- [plan] warm_start: a neighbouring scenario's plan as the initial guess -----
TEFLON = SCENARIO_DIR / "gait-10hz-teflon.toml"  # the same gait layout as GAIT (10 Hz, 40 knots, trot), mu 0.29


def _teflon(**plan) -> dict:
    doc = copy.deepcopy(read_scenario_document(TEFLON))
    doc["plan"].update(plan)
    return doc


@pytest.mark.parametrize("name", ["gait-10hz-cardstock", "gait-10hz-cardstock.toml", str(GAIT)])
def test_a_warm_start_names_a_neighbour_by_name_or_file(name):
    problem = load_scenario_data(_teflon(warm_start=name), TEFLON).planning_problem()
    assert problem.warm_start.name == "gait-10hz-cardstock" and problem.warm_start.surface.mu == 0.51
    assert problem.warm_start.warm_start is None and problem.surface.mu == 0.29  # the cost and surface stay this one's


def _refused_warm_start(name, **plan) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        load_scenario_data(_teflon(warm_start=name, **plan), TEFLON)
    err = info.value
    assert err.key == "plan.warm_start" and err.file == str(TEFLON) and " Fix: " in str(err) and "\n" not in str(err)
    return err


@pytest.mark.parametrize("name, words", [
    ("gait-2hz-cardstock", "frequency_hz 10.0 here, 2.0 there"),  # another frequency
    ("gait-30hz-cardstock", "knots 40 here, 30 there"),  # and other knots
    ("jump-cardstock", "behaviour 'gait' here, 'jump' there"),
    ("heuristic-10hz-cardstock", "plays no planned plan"),
    ("gait-10hz-teflon", "this scenario itself"),
    ("no-such-gait", "does not exist"),
])
def test_a_warm_start_that_is_no_neighbour_is_refused(name, words):
    assert words in str(_refused_warm_start(name))


def test_a_warm_start_of_another_symmetry_is_refused():
    err = _refused_warm_start("gait-10hz-cardstock", symmetry="none")
    assert "symmetry 'none' here, 'trot' there" in err.problem


def test_a_warm_start_from_a_warm_started_scenario_is_refused(tmp_path):
    """One neighbour, planned from the heuristic: a chain would make a plan depend on a history."""
    middle = _gait(warm_start=str(TEFLON))
    (tmp_path / "middle.toml").write_text(tomli_w.dumps(middle))
    doc = _teflon(warm_start=str(tmp_path / "middle.toml"))
    with pytest.raises(ScenarioError, match=r"\[plan.warm_start\] .* is warm-started itself"):
        load_scenario_data(doc, tmp_path / "top.toml")


def test_a_warm_start_needs_source_planned():
    doc = copy.deepcopy(read_scenario_document(SCENARIO_DIR / "heuristic-10hz-teflon.toml"))
    doc["plan"]["warm_start"] = "gait-10hz-cardstock"
    err = _refused(doc)
    assert err.key == "plan.warm_start" and 'source = "planned"' in err.fix


def test_a_warm_started_scenario_does_not_reuse_the_cold_committed_plan(model):
    """The committed plan was made from the heuristic: a warm start may end elsewhere, so it is
    another plan (and another cache entry, which depends on the neighbour's plan too)."""
    from hamr_cosim.planner.api import committed_plan
    from hamr_cosim.planner.cache import plan_key

    cold = load_scenario(TEFLON).planning_problem()
    warm = load_scenario_data(_teflon(warm_start="gait-10hz-cardstock"), TEFLON).planning_problem()
    assert committed_plan(cold, model) is not None and committed_plan(warm, model) is None
    assert plan_key(model, warm) != plan_key(model, cold)


def test_opt_in_ipopt_choices_reach_the_solver_and_bad_ones_are_refused(model):
    from hamr_cosim.planner.api import committed_plan, setup_for

    doc = _gait()
    doc["plan"]["solver"] = {"linear_system_scaling": "slack-based", "mu_strategy": "monotone"}
    problem = load_scenario_data(doc, GAIT).planning_problem()
    ipopt = setup_for(model, problem).ipopt
    assert ipopt["linear_system_scaling"] == "slack-based" and ipopt["mu_strategy"] == "monotone"
    assert committed_plan(problem, model) is None  # another path: not the committed plan
    default = load_scenario(GAIT).planning_problem()
    assert "linear_system_scaling" not in setup_for(model, default).ipopt and committed_plan(default, model) is not None
    doc["plan"]["solver"] = {"linear_system_scaling": "mc19"}
    assert _refused(doc).key == "plan.solver.linear_system_scaling"
