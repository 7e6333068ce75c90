"""The paper's comparison as a table: the equal-power heuristic search and the table's figures,
on stand-in trials whose answers are known."""

import json
import math

import pytest
from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - fixture

from hamr_cosim import paper_trials as pt


def test_the_equal_power_heuristic_is_scaled_until_its_power_is_the_gaits(monkeypatch, tmp_path):
    """Power growing as scale^2.2 (not quite the square the first guess assumes): the secant
    steps land within the tolerance; the trial kept is the last one run."""
    runs = []

    def fake_trial(path, run_dir, scale=1.0, reuse=False):
        runs.append(scale)
        return pt.Trial(path.stem, "ok", {"average_input_power_W": 2.6e-3 * scale**2.2,
                                          "mean_velocity_mm_per_cycle": 9.7 * scale}, None, scale)

    monkeypatch.setattr(pt, "_trial", fake_trial)
    gait = pt.Trial("gait", "ok", {"average_input_power_W": 2.0e-3, "mean_velocity_mm_per_cycle": 11.0})
    heuristic = pt.Trial("heuristic", "ok", {"average_input_power_W": 2.6e-3, "mean_velocity_mm_per_cycle": 9.7})
    base = pt.SCENARIO_DIR / "heuristic-10hz-cardstock.toml"
    trial = pt._equal_power(gait, heuristic, base, tmp_path)
    exact = (2.0 / 2.6) ** (1 / 2.2)
    assert trial.metrics["average_input_power_W"] == pytest.approx(2.0e-3, rel=pt.POWER_TOLERANCE)
    assert trial.amplitude_scale == pytest.approx(exact, rel=0.02)
    assert 1 <= len(runs) <= 3
    written = (tmp_path / f"{base.stem}-equal-power-0.toml").read_text()
    assert "swing_amplitude_mm" in written and 'source = "heuristic"' in written


def test_the_equal_power_search_stops_at_the_actuators_full_travel(monkeypatch, tmp_path):
    """A gait drawing 10x the heuristic's power: the amplitudes would need 3.2x, past the actuators'
    0.3 mm (the heuristic's swing is 0.175 mm: 1.71x at most); the search runs the heuristic at full
    travel and stops there instead of asking for deflections the legs cannot make."""
    runs = []

    def fake_trial(path, run_dir, scale=1.0, reuse=False):
        runs.append(scale)
        return pt.Trial(path.stem, "ok", {"average_input_power_W": 1e-3 * scale**2}, None, scale)

    monkeypatch.setattr(pt, "_trial", fake_trial)
    gait = pt.Trial("gait", "ok", {"average_input_power_W": 1e-2})
    heuristic = pt.Trial("heuristic", "ok", {"average_input_power_W": 1e-3})
    trial = pt._equal_power(gait, heuristic, pt.SCENARIO_DIR / "heuristic-30hz-sandpaper.toml", tmp_path)
    assert runs == [pytest.approx(0.3 / 0.175)]
    assert trial.amplitude_scale == pytest.approx(0.3 / 0.175)


def test_the_table_shows_both_velocities_the_ratios_and_a_failed_trial():
    gait = pt.Trial("gait-10hz-cardstock", "ok", {"mean_velocity_mm_per_cycle": 11.0, "heading_velocity_mm_per_cycle": 11.1,
                                                  "yaw_drift_deg": -0.5, "slip": 0.02, "slip_marker": 0.09,
                                                  "average_input_power_W": 3.5e-3, "upright": True})
    heuristic = pt.Trial("heuristic-10hz-cardstock", "ok", {"mean_velocity_mm_per_cycle": 10.0, "yaw_drift_deg": -24.0,
                                                            "upright": True})
    equal = pt.Trial("heuristic-10hz-cardstock-equal-power-0", "ok", {"mean_velocity_mm_per_cycle": 8.8}, None, 0.9)
    ok = pt.Condition(10.0, "cardstock", {"advance_mm_per_cycle": 12.0}, gait, heuristic, equal)
    failed = pt.Condition(30.0, "teflon", {"advance_mm_per_cycle": 12.0}, pt.Trial("g", "failed", {}, "boom"), heuristic,
                          pt.Trial("e", "failed", {"upright": False}, "boom", 1.83))
    table = pt.markdown_table([ok, failed]).splitlines()
    assert len(table) == 4 and table[1].startswith("|---")
    row = table[2]
    for text in ("10 Hz cardstock", "11.00 / 11.10", "| 92 |", "-0.5", "0.02 / 0.09", "3.50", "10.00 (-24)", "| 1.10 |",
                 "8.80 (0.90)", "| 1.25 |"):
        assert text in row, (text, row)
    assert "| failed |" in table[3] and "| failed (1.83) |" in table[3] and math.isnan(failed.ratio(failed.heuristic))


def test_a_finished_trial_of_the_same_scenario_plan_and_fmus_is_reused(test_fmus, tmp_path):
    """reuse=True reads back a run folder whose metrics.json is ok and whose stored key (scenario
    document, plan, FMU bytes) is the scenario's; any change of the document runs it again, as
    does a run that did not finish."""
    sc = write(tmp_path / "toy.toml", toy_loop_toml(test_fmus, cycles=3))
    first = pt._trial(sc, tmp_path / "run", reuse=True)
    assert first.status == "ok" and not first.reused
    stored = json.loads((tmp_path / "run" / pt.TRIAL_KEY_FILE).read_text())
    assert stored["key"] == pt.trial_key(sc)["key"] and stored["scenario_document"]["name"] == "toy"
    again = pt._trial(sc, tmp_path / "run", reuse=True)
    assert again.reused and json.dumps(again.metrics, sort_keys=True) == json.dumps(first.metrics, sort_keys=True)
    assert not pt._trial(sc, tmp_path / "run").reused  # reuse is asked for, never the default

    write(sc, toy_loop_toml(test_fmus, cycles=4))  # a changed scenario
    changed = pt._trial(sc, tmp_path / "run", reuse=True)
    assert not changed.reused and changed.status == "ok"

    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())
    (tmp_path / "run" / "metrics.json").write_text(json.dumps({**doc, "status": "interrupted"}))
    assert not pt._trial(sc, tmp_path / "run", reuse=True).reused
