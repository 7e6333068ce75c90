"""The plan the controller plays: a plan file, or the heuristic gait generated at run time; gains."""

import sys
import types

import pytest
from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - fixture

from hamr_cosim.cosim import read_results, validate_scenario
from hamr_cosim.trial import run_scenario
from hamr_cosim.scenario import ScenarioError

PLAN = "# hamr-cosim plan v1\n# periodic = 1\n# period_s = 0.1\ntime_s,u\n0,112.5\n0.05,200\n"


def with_plan(fmus, plan_lines):
    text = toy_loop_toml(fmus, cycles=1).replace("[plan]\nfrequency_hz = 10", "[plan]\nfrequency_hz = 10\n" + plan_lines)
    return text + '[output]\nrecord = ["controller.plan_rows"]\n'


def test_a_plan_file_is_handed_to_the_controller(test_fmus, tmp_path):
    write(tmp_path / "plans" / "p.plan.csv", PLAN)
    sc = write(tmp_path / "s.toml", with_plan(test_fmus, 'source = "file"\nfile = "plans/p.plan.csv"'))
    r = run_scenario(sc, tmp_path / "o")
    assert r.status == "ok", r.failure
    assert read_results(tmp_path / "o" / "results.parquet")["controller.plan_rows"][0] == PLAN.count("\n")


def test_the_heuristic_gait_is_resolved_at_run_time(test_fmus, tmp_path, monkeypatch):
    # A stand-in for hamr_cosim.gaits.heuristic (whose gait needs the robot model, not the toy
    # FMUs') with its API: heuristic_trot(frequency_hz, **options) returns a trajectory whose
    # write_csv(path) writes the plan CSV.
    calls = {}
    module = types.ModuleType("hamr_cosim.gaits.heuristic")

    class Trajectory:
        def write_csv(self, path):
            path.write_text(PLAN)

    def heuristic_trot(frequency_hz, amplitude=1.0):
        calls["args"] = (frequency_hz, amplitude)
        return Trajectory()

    module.heuristic_trot = heuristic_trot
    package = types.ModuleType("hamr_cosim.gaits")
    package.__path__ = []
    monkeypatch.setitem(sys.modules, "hamr_cosim.gaits", package)
    monkeypatch.setitem(sys.modules, "hamr_cosim.gaits.heuristic", module)
    sc = write(tmp_path / "s.toml", with_plan(test_fmus, 'source = "heuristic"\noptions = { amplitude = 0.8 }'))
    r = run_scenario(sc, tmp_path / "o")
    assert r.status == "ok", r.failure
    assert calls["args"] == (10, 0.8)
    assert (tmp_path / "o" / "plan.plan.csv").read_text() == PLAN
    assert read_results(tmp_path / "o" / "results.parquet")["controller.plan_rows"][0] == PLAN.count("\n")
    bad = write(tmp_path / "b.toml", with_plan(test_fmus, 'source = "heuristic"\noptions = { amplitud = 0.8 }'))
    # checked against heuristic_trot's signature when the scenario is loaded: nothing runs
    with pytest.raises(ScenarioError, match=r"\[plan.options.amplitud\] heuristic_trot has no option 'amplitud'.*did you mean 'amplitude'"):
        run_scenario(bad, tmp_path / "b")
    assert not (tmp_path / "b").exists()


def test_validate_refuses_a_heuristic_amplitude_past_the_actuators_travel_as_run_does(test_fmus, tmp_path):
    """The gait generator's own check (the actuators' 0.3 mm travel, the sidecar's) at validate time:
    a sweep or a batch learns it before anything runs, not from the first trial's failure."""
    bad = write(tmp_path / "b.toml", with_plan(test_fmus, 'source = "heuristic"\noptions = { swing_amplitude_mm = 0.41 }'))
    for check in (validate_scenario, lambda path: run_scenario(path, tmp_path / "b")):
        with pytest.raises(ScenarioError, match=r"\[plan.options\].*swing_amplitude_mm = 0.41 mm is outside the "
                                                r"actuators' travel of 0..0.3 mm"):
            check(bad)
    assert not (tmp_path / "b").exists()
    good = write(tmp_path / "g.toml", with_plan(test_fmus, 'source = "heuristic"\noptions = { swing_amplitude_mm = 0.29 }'))
    validate_scenario(good)


def test_gains_set_the_controller_parameters_and_unknown_ones_are_refused(test_fmus, tmp_path):
    sc = write(tmp_path / "g.toml", toy_loop_toml(test_fmus) + "[gains]\nKp_swing = 0.0\nKd_lift = 0.0\n")
    system = validate_scenario(sc)
    role = system.roles["controller"]
    assert {(vr, v) for vr, _, v in role.parameters} == {(role.vr("Kp_swing"), 0.0), (role.vr("Kd_lift"), 0.0)}
    sc = write(tmp_path / "h.toml", toy_loop_toml(test_fmus) + "[gains]\nKf_swing = 1.0\n")
    with pytest.raises(ScenarioError, match=r"\[gains.Kf_swing\].*no variable 'Kf_swing'"):
        validate_scenario(sc)
