"""The committed plans (scenarios/plans/): re-checked against the model's own equations (not the
solver's numbers), and their playback files consistent with their JSON."""

import numpy as np
import pytest

from hamr_cosim.planfile import read_plan_csv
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
    check_playback_rows(plan, csv)


def check_playback_rows(plan, csv):
    """The playback file: the knots' leg positions at the knots, each interval's input u_k at its
    midpoint, so the linearly interpolated drive's mean over [t_k, t_k+1] is u_k to second order."""
    n = len(plan.u)
    knots = n if plan.periodic else n + 1
    assert len(csv["times_s"]) == knots + n and csv["periodic"] == plan.periodic
    t, u = plan.array("times_s"), plan.array("u")
    assert np.allclose(csv["times_s"][0::2], t[:knots], atol=1e-12)
    assert np.allclose(csv["times_s"][1::2], t[:n] + 0.5 * plan.h_ms * 1e-3, atol=1e-12)
    assert np.allclose(csv["u"][1::2], u, atol=1e-6)
    assert np.allclose(csv["leg_x"][0::2], plan.array("leg_x")[:knots], atol=1e-8)
    assert np.allclose(csv["leg_z"][0::2], plan.array("leg_z")[:knots], atol=1e-8)
    # interval means of the piecewise-linear drive (trapezoid on the two half intervals)
    u_rows = np.vstack([csv["u"], csv["u"][:1]]) if plan.periodic else csv["u"]
    means = 0.25 * (u_rows[0:2 * n:2] + 2 * u_rows[1:2 * n:2] + u_rows[2:2 * n + 1:2])
    second_difference = np.abs(np.roll(u, 1, axis=0) - 2 * u + np.roll(u, -1, axis=0)) if plan.periodic else None
    if second_difference is not None:
        assert np.all(np.abs(means - u) <= second_difference / 8 + 1e-6)


GAIT_PLANS = [p for p in PLANS if p.name.startswith("gait-")]


@pytest.mark.skipif(not GAIT_PLANS, reason="no committed gaits yet")
@pytest.mark.parametrize("path", GAIT_PLANS, ids=lambda p: p.name)
def test_committed_gait_lifts_both_diagonal_pairs_and_is_a_trot(path, model):
    """The swing clearance holds at every knot (each foot carries >= the clearance load or is >=
    0.5 mm up), every foot lifts by at least the clearance, and half a cycle later the other
    diagonal pair does what the first did, mirrored (the polish moves it by ~1e-5 only)."""
    from hamr_cosim.model.symmetry import mirror

    plan = Plan.read(path)
    spec = plan.metadata["scenario"]["plan"]
    d, load = 0.5 if spec.get("clearance_mm") is None else spec["clearance_mm"], spec["clearance_load_mN"]
    q, gamma = plan.array("q"), plan.array("gamma") * 1e3
    phi = np.array([np.asarray(model.kinematics.functions["phi"](qk)).ravel() for qk in q])
    n = len(plan.u)
    # knot k's contact acts at q_k+1 (knots 1..N)
    clearance = phi[2: n + 2] + (d / load) * gamma[:n] - d
    assert clearance.min() > -1e-6
    assert plan.metrics["min_swing_height_mm"] >= d - 1e-6
    assert min(plan.metrics["swing_height_mm"]) == pytest.approx(plan.metrics["min_swing_height_mm"])
    m, half = mirror(model), n // 2
    shift = np.zeros(38)
    shift[0] = (q[n, 0] - q[0, 0]) / 2
    deviation = max(np.abs(q[k + half] - (m.q(q[k]) + shift)).max() for k in range(half))
    assert deviation < 1e-3
    u = plan.array("u")
    assert np.abs(u[half:] - m.u(u[:half])).max() < 0.05  # V
