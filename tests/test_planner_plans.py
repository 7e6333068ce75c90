"""The committed plans (scenarios/plans/): re-checked against the model's own equations (not the
solver's numbers), and their playback files consistent with their JSON."""

import numpy as np
import pytest

from hamr_cosim.gaits import read_plan_csv
from hamr_cosim.paths import SCENARIO_DIR
from hamr_cosim.planner.cache import model_hash
from hamr_cosim.planner.checks import residuals
from hamr_cosim.planner.plan import Plan

PLANS = sorted((SCENARIO_DIR / "plans").glob("*.plan.json"))


@pytest.mark.skipif(not PLANS, reason="no committed plans yet")
@pytest.mark.parametrize("path", PLANS, ids=lambda p: p.name)
def test_committed_plan_satisfies_the_model(path, model):
    plan = Plan.read(path)
    assert plan.metadata["model_hash"] == model_hash(model), "the robot description changed: re-plan"
    assert plan.solver["success"]
    res = residuals(model, plan.solution_view())
    assert res["del_residual"] < 1e-6
    assert res["loop_constraint_mm"] < 1e-8
    assert res["complementarity_scaled"] < 1e-4
    assert res["bound_violation"] <= 0.0
    csv = read_plan_csv(path.with_name(path.name.replace(".plan.json", ".plan.csv")))
    n = len(plan.u)
    rows = n if plan.periodic else n + 1
    assert len(csv["times_s"]) == rows and csv["periodic"] == plan.periodic
    assert np.allclose(csv["u"][:n], plan.array("u"), atol=1e-6)
    assert np.allclose(csv["leg_x"], plan.array("leg_x")[:rows], atol=1e-8)
