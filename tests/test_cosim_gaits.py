"""The committed plans on our FMUs: replayed open loop, tracked in closed loop against their
heuristic baselines, and the 30 Hz heuristic trot that used to stop the mechanics FMU."""

import json

import pytest
from cosim_testfmus import write

from hamr_cosim.trial import run_scenario
from hamr_cosim.paths import SCENARIO_DIR
from hamr_cosim.planner.plan import Plan


def _shortened(tmp_path, name: str, cycles: float) -> object:
    """The shipped scenario `name`, run for `cycles` cycles (same name: its committed plan is used)."""
    return write(tmp_path / f"{name}.toml", f'extends = "{(SCENARIO_DIR / (name + ".toml")).as_posix()}"\n'
                                             f"duration_cycles = {cycles}\n")


@pytest.mark.parametrize("name, advance, chassis_mm", [("gait-10hz-cardstock", 0.75, 4.0), ("gait-30hz-teflon", 0.95, 0.5)])
def test_committed_plans_replay_open_loop_in_the_mechanics_fmu(built_fmus, name, advance, chassis_mm):
    """The plan's own inputs from the plan's first knot, no feedback: over one cycle the compliant
    simulation stays close to the rigid-contact plan (measured: 10 Hz card-stock 85 % of the
    planned advance, 1.9 mm of chassis error; 30 Hz Teflon 99 %, 0.15 mm)."""
    from hamr_cosim.cosim.replay import replay_plan

    plan = Plan.read(SCENARIO_DIR / "plans" / f"{name}.plan.json")
    summary = replay_plan(plan, built_fmus["sfb_mechanics"], cycles=1.0, input_mode="midpoint").summary()
    print(summary)
    assert advance <= summary["advance_ratio"] <= 1.05
    assert summary["chassis_mm"] < chassis_mm and summary["yaw_deg"] < 3.0


def test_the_first_cycles_of_the_10hz_gait_advance_as_planned(built_fmus, tmp_path):
    """Five cycles of the shipped 10 Hz card-stock gait in closed loop: after the two ramp cycles
    each cycle advances 80-105 % of the plan's 12 mm (measured 10.7-11.1: the compliant contact
    slips a little more than the plan's rigid one, and nothing makes the robot outwalk its plan), and
    the robot stays straight and upright."""
    result = run_scenario(_shortened(tmp_path, "gait-10hz-cardstock", 5), tmp_path / "gait")
    assert result.status == "ok", result.failure
    m = result.metrics
    plan = Plan.read(SCENARIO_DIR / "plans" / "gait-10hz-cardstock.plan.json")
    advance = plan.metrics["advance_mm_per_cycle"]
    print(f"per cycle {m['per_cycle_mm']} mm, plan {advance:.2f} mm")
    assert m["skip_cycles"] == 2 and len(m["per_cycle_mm"]) == 5
    assert min(m["per_cycle_mm"][2:]) >= 0.8 * advance
    assert max(m["per_cycle_mm"][2:]) <= 1.05 * advance  # a doubled mm conversion or force is not "as planned"
    assert abs(m["yaw_drift_deg"]) < 5.0 and m["upright"]


def test_the_30hz_heuristic_trot_runs_and_says_when_it_tumbles(built_fmus, tmp_path):
    """At 30 Hz and full amplitude the heuristic trot used to stop the mechanics FMU within
    0.15 s (a NaN in its Newton iteration); it now runs its 15 cycles, and the trial's metrics say
    how far the robot tilted and whether it stayed upright."""
    result = run_scenario(SCENARIO_DIR / "heuristic-30hz-teflon.toml", tmp_path / "h30")
    assert result.status == "ok", result.failure
    assert result.sim_time == pytest.approx(0.5, abs=1e-9)
    m = result.metrics
    assert isinstance(m["upright"], bool) and m["max_tilt_deg"] > 0
    assert m["upright"] == (m["max_tilt_deg"] < 45.0)
    doc = json.loads((tmp_path / "h30" / "metrics.json").read_text())
    assert doc["status"] == "ok" and "max_tilt_deg" in doc["metrics"]


@pytest.mark.slow
def test_the_optimised_10hz_gait_outwalks_its_heuristic(built_fmus, tmp_path):
    """The paper's comparison at 10 Hz on card-stock, 15 cycles each: the optimised gait is at
    least 5 % faster than the heuristic trot (measured 10.98 against 9.71 mm/cycle), straight."""
    gait = run_scenario(SCENARIO_DIR / "gait-10hz-cardstock.toml", tmp_path / "gait")
    heuristic = run_scenario(SCENARIO_DIR / "heuristic-10hz-cardstock.toml", tmp_path / "heuristic")
    assert gait.status == heuristic.status == "ok"
    ratio = gait.metrics["mean_velocity_mm_per_cycle"] / heuristic.metrics["mean_velocity_mm_per_cycle"]
    print(f"gait {gait.metrics['mean_velocity_mm_per_cycle']:.2f}, heuristic "
          f"{heuristic.metrics['mean_velocity_mm_per_cycle']:.2f} mm/cycle: ratio {ratio:.3f}")
    assert ratio >= 1.05
    assert abs(gait.metrics["yaw_drift_deg"]) <= 10.0


@pytest.mark.parametrize("name", ["gait-30hz-sandpaper", "heuristic-30hz-cardstock"])
def test_the_hardest_30hz_trials_keep_the_mechanics_step_converging(built_fmus, tmp_path, name):
    """The first 6 cycles (0.2 s) of the two trials whose contact steps are hardest to solve: a
    Newton iteration that keeps its Jacobian across steps (25 % faster on the trot) failed both
    within 0.15 s ("did not converge, even split 8 times"); the shipped step solves every one."""
    result = run_scenario(_shortened(tmp_path, name, 6), tmp_path / name)
    assert result.status == "ok", result.failure
    assert result.sim_time == pytest.approx(0.2, abs=1e-9)

