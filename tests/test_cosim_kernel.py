"""The master's step in C (hamr_cosim/cosim/kernel.c) against the Python loop: the same algorithm,
so the same results to the bit, on the toy loop, a delayed chain and our own FMUs with an
extrapolated input fed by a slower FMU; and the Python loop wherever the kernel does not apply."""

import json

import numpy as np
import pytest
from cosim_testfmus import test_fmus, toy_loop_toml, write  # noqa: F401 - fixture
from test_cosim_master import chain_toml

from hamr_cosim.cosim import read_results
from hamr_cosim.trial import run_scenario
from hamr_cosim.paths import SCENARIO_DIR


def _with_loop(text: str, loop: str) -> str:
    """The scenario text with `[master] loop` set."""
    return (text.replace("[master]", f"[master]\nloop = \"{loop}\"", 1) if "[master]" in text
            else text + f"\n[master]\nloop = \"{loop}\"\n")


def _both(tmp_path, text: str, name: str):
    """Run the scenario with each loop; their results tables and metrics.json documents."""
    out = {}
    for loop in ("compiled", "python"):
        sc = write(tmp_path / f"{name}_{loop}.toml", _with_loop(text, loop))
        r = run_scenario(sc, tmp_path / f"{name}_{loop}")
        assert r.status == "ok", r.failure
        doc = json.loads(r.files["metrics"].read_text())
        out[loop] = (read_results(r.files["results"]), doc)
    return out


def _assert_identical(runs):
    (compiled, doc_c), (python, doc_p) = runs["compiled"], runs["python"]
    assert (doc_c["loop"], doc_p["loop"]) == ("compiled", "python")
    assert list(compiled.columns) == list(python.columns) and len(compiled.time) == len(python.time) > 10
    np.testing.assert_array_equal(compiled.time, python.time)
    for name in compiled.columns:
        np.testing.assert_array_equal(compiled[name], python[name], err_msg=name)
    assert doc_c["metrics"] == doc_p["metrics"]
    assert all(f["step_wall_s"] > 0 for f in doc_c["fmus"].values())


def test_toy_loop_compiled_equals_python(test_fmus, tmp_path):
    """Five FMUs, one at a fifth of the rate, unit conversions (uA -> A)."""
    _assert_identical(_both(tmp_path, toy_loop_toml(test_fmus, cycles=3, circuit="circuit_si"), "toy"))


def test_delayed_chain_compiled_equals_python(test_fmus, tmp_path):
    _assert_identical(_both(tmp_path, chain_toml(test_fmus, delay=True, duration=0.05), "chain"))


def test_our_fmus_with_a_slow_extrapolated_input_compiled_equal_python(built_fmus, tmp_path):
    """The heuristic trot for 0.1 s, its mocap frames (500 Hz) extrapolated into the encoder (2.5 kHz):
    extrapolation from a source that publishes every fifth step, and from one that publishes every
    step (the tip velocity)."""
    text = (SCENARIO_DIR / "trot_10hz_cardstock_heuristic.toml").read_text()
    text = text.replace("duration_cycles = 15", "duration_s = 0.1").replace("ramp_time = 0.2 ", "ramp_time = 0.05")
    text = text.replace('from = "mocap.mocap_leg_x"\nto = "encoder.leg_mocap_x"',
                        'from = "mocap.mocap_leg_x"\nto = "encoder.leg_mocap_x"\nextrapolate = true')
    assert text.count("extrapolate = true") == 2
    text = text.replace('fmu = "fmus/build/', f'fmu = "{SCENARIO_DIR.parent}/fmus/build/')
    _assert_identical(_both(tmp_path, text, "trot"))


def test_an_fmi3_fmu_beside_fmi2_ones_compiled_equals_python(test_fmus, tmp_path):
    _assert_identical(_both(tmp_path, chain_toml(test_fmus, second="gain3", duration=0.01), "c3"))


def test_our_fmi3_fmus_compiled_equal_python(built_fmus3, tmp_path):
    """The heuristic trot for 0.1 s on the FMI 3.0 builds: vector ports are Float64 arrays, moved
    whole (a value reference with several values) by both loops."""
    text = (SCENARIO_DIR / "trot_10hz_cardstock_heuristic.toml").read_text()
    text = text.replace("duration_cycles = 15", "duration_s = 0.1").replace("ramp_time = 0.2 ", "ramp_time = 0.05")
    text = text.replace('fmu = "fmus/build/', f'fmu = "{SCENARIO_DIR.parent}/fmus/build/fmi3/')
    runs = _both(tmp_path, text, "trot3")
    _assert_identical(runs)
    compiled = runs["compiled"][0]
    assert compiled["mechanics.chassis_x"][-1] != compiled["mechanics.chassis_x"][0]  # it moved


def test_model_exchange_runs_the_python_loop(test_fmus, tmp_path):
    text = toy_loop_toml(test_fmus, cycles=1, circuit_lines='interface = "me"')
    sc = write(tmp_path / "me.toml", text)
    r = run_scenario(sc, tmp_path / "me")
    assert r.status == "ok", r.failure
    assert json.loads(r.files["metrics"].read_text())["loop"] == "python"


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_a_failing_fmu_is_reported_alike_by_both_loops(test_fmus, tmp_path, loop):
    text = toy_loop_toml(test_fmus, cycles=10, circuit_lines="parameters = { fail_at = 0.5 }")
    sc = write(tmp_path / "f.toml", _with_loop(text, loop))
    r = run_scenario(sc, tmp_path / "f")
    assert r.status == "failed" and r.failure["fmu"] == "piezo_drive"
    assert r.failure["time"] == pytest.approx(0.5)
    assert "fmi2DoStep" in r.failure["message"] and "failing as asked" in r.failure["message"]


@pytest.mark.parametrize("loop", ["compiled", "python"])
def test_a_failing_fmi3_fmu_is_reported_alike_by_both_loops(test_fmus, tmp_path, loop):
    text = chain_toml(test_fmus, second="gain3", duration=0.01, extra="[fmus.g2.parameters]\nfail_at = 0.005\n")
    sc = write(tmp_path / "f3.toml", _with_loop(text, loop))
    r = run_scenario(sc, tmp_path / "f3")
    assert r.status == "failed" and r.failure["fmu"] == "g2"
    assert r.failure["time"] == pytest.approx(0.005)
    assert "fmi3DoStep failed with status 3 (error)" in r.failure["message"]
    assert json.loads(r.files["metrics"].read_text())["loop"] == loop


def test_the_compiled_loop_waits_for_a_full_ring(test_fmus, tmp_path, monkeypatch):
    """With a ring of 4 rows the worker catches up with the supervisor every few steps: it waits
    (and loses no row) until the supervisor has drained the ring."""
    import hamr_cosim.cosim.supervisor as supervisor

    monkeypatch.setattr(supervisor._Shared.__init__, "__defaults__", (4,))
    runs = _both(tmp_path, chain_toml(test_fmus, duration=0.05), "ring")
    _assert_identical(runs)
    assert len(runs["compiled"][0].time) == 51


@pytest.mark.parametrize("loop", ["compiled", "python"])
@pytest.mark.parametrize("mode, words", [(5, "the FMU asked to terminate the simulation at t = 0.005 s"),
                                         (6, "the FMU returned early from doStep at t = 0.005 s")])
def test_an_fmi3_fmu_that_stops_in_dostep_fails_the_trial_alike_in_both_loops(test_fmus, tmp_path, loop, mode, words):
    text = chain_toml(test_fmus, second="gain3", duration=0.01,
                      extra=f"[fmus.g2.parameters]\ncrash_at = 0.005\ncrash_mode = {mode}\n")
    sc = write(tmp_path / "s3.toml", _with_loop(text, loop))
    r = run_scenario(sc, tmp_path / "s3")
    assert r.status == "failed" and r.failure["fmu"] == "g2"
    assert r.failure["time"] == pytest.approx(0.005)
    assert words in r.failure["message"]
    assert json.loads(r.files["metrics"].read_text())["loop"] == loop
