"""The FMI 3.0 Co-Simulation variants of our FMUs (fmus/build/fmi3, `build-fmus --fmi 3`): valid,
the same ports and units as the FMI 2.0 ones (vectors as arrays), the same numbers under fmpy and
in our master, and the circuit's closed-form RC responses through fmpy.simulate_fmu."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu
from test_fmu_circuits import NEUTRAL, _linear_response
from test_fmu_sources import DURATION, STEP, _drive

from hamr_cosim.cosim import read_results
from hamr_cosim.trial import run_scenario
from hamr_cosim.fmu.build import DEFINITIONS
from hamr_cosim.paths import SCENARIO_DIR


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_every_fmi3_fmu_validates_without_a_message(built_fmus3, name):
    assert validate_fmu(str(built_fmus3[name])) == []
    md = read_model_description(str(built_fmus3[name]))
    assert md.fmiVersion == "3.0" and md.coSimulation is not None and md.modelExchange is None


def _elements(md) -> dict[str, object]:
    """Every scalar of a model description by its FMI 2 name: an FMI 3 array's elements as
    name[1..n], each with the array's variable."""
    out = {}
    for v in md.modelVariables:
        if v.dimensions:
            out |= {f"{v.name}[{k}]": v for k in range(1, int(math.prod(v.shape)) + 1)}
        elif v.causality != "independent":
            out[v.name] = v
    return out


FMI3_TYPE = {"Real": "Float64", "Integer": "Int32", "String": "String"}


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_fmi3_has_the_fmi2_ports_units_and_start_values(built_fmus, built_fmus3, name):
    md2 = read_model_description(str(built_fmus[name]))
    md3 = read_model_description(str(built_fmus3[name]))
    v3 = _elements(md3)
    assert set(v3) == {v.name for v in md2.modelVariables}
    for v in md2.modelVariables:
        w = v3[v.name]
        assert (w.causality, w.variability, w.type) == (v.causality, v.variability, FMI3_TYPE[v.type]), v.name
        assert w.unit == v.unit, v.name
        if v.start is not None and v.type != "String":
            starts = str(w.start).split()
            index = int(v.name.rsplit("[", 1)[1][:-1]) - 1 if w.dimensions else 0
            assert float(starts[index]) == float(v.start), v.name
    units2 = {u.name: (u.baseUnit.factor, u.baseUnit.kg, u.baseUnit.m, u.baseUnit.s, u.baseUnit.A) for u in md2.unitDefinitions}
    units3 = {u.name: (u.baseUnit.factor, u.baseUnit.kg, u.baseUnit.m, u.baseUnit.s, u.baseUnit.A) for u in md3.unitDefinitions}
    assert units2.items() <= units3.items()
    vectors = [v for v in md3.modelVariables if v.dimensions]
    if name.startswith("piezo"):  # the drive ports: 8 actuators each
        assert {v.name: tuple(v.shape) for v in vectors}.items() >= {"u_sig": (8,), "u_act": (8,), "i_shunt": (8,)}.items()
    assert md3.defaultExperiment.stepSize == md2.defaultExperiment.stepSize


def _stepped(path, drive: np.ndarray) -> np.ndarray:
    """Every output element after initialisation and after each step, with the inputs of `drive`
    (FMI 2 names) set at each communication point, as fmpy.simulate_fmu does (whose input
    table cannot hold FMI 3 arrays of different sizes, as the encoder's are)."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(str(path))
    three = md.fmiVersion.startswith("3")
    unzipped = extract(str(path))
    cls = FMU3Slave if three else FMU2Slave
    fmu = cls(guid=md.instantiationToken if three else md.guid, unzipDirectory=unzipped,
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="same")
    size = {v.name: int(math.prod(v.shape)) if v.dimensions else 1 for v in md.modelVariables}
    inputs = [v for v in md.modelVariables if v.causality == "input"]
    names = [f"{v.name}[{k}]" if v.dimensions else v.name for v in inputs for k in range(1, size[v.name] + 1)]
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    set_, get = (fmu.setFloat64, fmu.getFloat64) if three else (fmu.setReal, fmu.getReal)
    in_vrs, out_vrs = [v.valueReference for v in inputs], [v.valueReference for v in outputs]
    n_out = sum(size[v.name] for v in outputs)
    if not three:  # FMI 2: one value reference per element
        in_vrs = [md_v.valueReference for n in names for md_v in md.modelVariables if md_v.name == n]
    rows = []
    fmu.instantiate()
    if three:
        fmu.enterInitializationMode(startTime=0.0)
    else:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
    set_(in_vrs, [float(drive[n][0]) for n in names])
    fmu.exitInitializationMode()
    rows.append(get(out_vrs, n_out) if three else get(out_vrs))
    for k, t in enumerate(drive["time"][:-1]):
        set_(in_vrs, [float(drive[n][k]) for n in names])
        fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
        rows.append(get(out_vrs, n_out) if three else get(out_vrs))
    fmu.terminate()
    fmu.freeInstance()
    return np.array(rows)


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_fmi3_computes_what_fmi2_computes(built_fmus, built_fmus3, name):
    """Every input swept around its start value: each output, every element, at every step, the
    same bits from both versions (one core, two API layers)."""
    drive = _drive(read_model_description(str(built_fmus[name])))
    y2 = _stepped(built_fmus[name], drive)
    y3 = _stepped(built_fmus3[name], drive)
    assert y2.shape == (round(DURATION / STEP) + 1, y3.shape[1])
    assert np.ptp(y2, axis=0).max() > 0  # the run really moved something
    np.testing.assert_array_equal(y3, y2)


def _circuit(built_fmus3, signal, dt, steps, hold):
    result = simulate_fmu(str(built_fmus3["piezo_lumped"]), fmi_type="CoSimulation", stop_time=steps * dt,
                          step_size=dt, output_interval=dt, input=signal, start_values={"input_hold": hold},
                          output=["u_act", "i_shunt"])
    md = read_model_description(str(built_fmus3["piezo_lumped"]))
    p = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter" and v.type == "Float64"}
    return result, p


def _table(times, u_sig, tip_velocity=0.0):
    table = np.zeros(len(times), dtype=[("time", float), ("u_sig", float, (8,)), ("tip_velocity", float, (8,))])
    table["time"] = times
    table["u_sig"] = np.asarray(u_sig, float)[:, None]
    table["tip_velocity"] = tip_velocity
    return table


@pytest.mark.parametrize("dt, steps", [(2e-6, 60), (4e-4, 3)], ids=["resolved", "communication-step"])
def test_fmi3_lumped_step_response_is_the_closed_form(built_fmus3, dt, steps):
    """RC + shunt under a held 112.5 V -> 200 V step (input_hold = 0), through fmpy: exact to
    rounding (the exact discretisation), at a step resolving the 14 us time constant and at the
    0.4 ms communication step. fmpy hands over the step's left value at t = 0, so the FMU sees
    the jump from its second step on."""
    signal = _table([0.0, 0.0, 1.0], [NEUTRAL, 200.0, 200.0])
    result, p = _circuit(built_fmus3, signal, dt, steps, hold=0)
    u = result["u_act"]
    u0 = NEUTRAL * p["R"] * 1e6 / (p["R"] * 1e6 + p["Rs"])  # at rest: u_sig divided between Rs and R
    assert u[0] == pytest.approx([u0] * 8, rel=1e-12) and u[1] == pytest.approx([u0] * 8, rel=1e-12)
    t = result["time"][1:] - dt
    expected = _linear_response(p, t, u0, (200.0, 0, 0, 0), (0.0, 0, 0, 0))
    assert np.abs(u[1:, 0] - expected).max() / (200.0 - u0) < 1e-13  # achieved 6.5e-16
    assert np.ptp(u[:, 0]) > 1.0  # it did rise (by 87.5 V for the communication step)
    np.testing.assert_allclose(result["i_shunt"][2:, 0], (200.0 - u[2:, 0]) / p["Rs"] * 1e6, rtol=1e-9)


def test_fmi3_lumped_10hz_sine_is_the_closed_form_one_step_late(built_fmus3):
    """A 10 Hz sine sampled at 2.5 kHz with the default first-order hold (FMI 3 has no input
    derivatives: the FMU ramps between samples itself) is the continuous sine one step late."""
    w, dt, n = 2 * np.pi * 10, 4e-4, 500
    times = dt * np.arange(n + 1)
    result, p = _circuit(built_fmus3, _table(times, NEUTRAL + 100 * np.sin(w * times)), dt, n, hold=1)
    u0 = NEUTRAL * p["R"] * 1e6 / (p["R"] * 1e6 + p["Rs"])
    t = result["time"][1:] - dt
    expected = _linear_response(p, t, u0, (NEUTRAL, 100.0, 0, w), (0, 0, 0, w))
    assert np.ptp(result["u_act"][:, 0]) > 150  # the 200 V peak to peak of the drive
    assert np.abs(result["u_act"][1:, 0] - expected)[10:].max() / 100.0 < 3e-5  # achieved 1.0e-5, as FMI 2


def _trot(tmp_path, version: int):
    """The shipped heuristic trot, 2 cycles (0.2 s), with the FMUs of one FMI version. The tip
    velocity is held over each step in both (FMI 3 has no input derivatives to extrapolate it
    with), so the two runs compute exactly the same thing."""
    text = (SCENARIO_DIR / "trot_10hz_cardstock_heuristic.toml").read_text()
    text = text.replace("duration_cycles = 15", "duration_cycles = 2")
    text = text.replace('to = "piezo_drive.tip_velocity"\nextrapolate = true', 'to = "piezo_drive.tip_velocity"')
    if version == 3:
        text = text.replace('fmu = "fmus/build/', 'fmu = "fmus/build/fmi3/')
    path = tmp_path / f"trot_fmi{version}.toml"
    path.write_text(text.replace('name = "trot_10hz_cardstock_heuristic"', f'name = "trot_fmi{version}"'))
    out = tmp_path / f"fmi{version}"
    result = run_scenario(path, out)
    assert result.status == "ok", result.failure
    return read_results(out / "results.parquet"), out


def test_the_trot_gives_the_same_results_with_fmi3_and_fmi2(built_fmus, built_fmus3, tmp_path):
    import json

    r2, out2 = _trot(tmp_path, 2)
    r3, out3 = _trot(tmp_path, 3)
    assert list(r3.columns) == list(r2.columns)
    for name in r2.columns:
        np.testing.assert_array_equal(r3[name], r2[name], err_msg=name)
    np.testing.assert_array_equal(r3.time, r2.time)
    assert len(r2.time) == 501
    # magnitudes: the drive swings around the 112.5 V bias and the robot moves
    assert 50 < np.ptp(r2["piezo_drive.u_act[1]"]) < 230
    assert np.ptp(r2["mechanics.com_x"]) > 0
    m2, m3 = (json.loads((o / "metrics.json").read_text()) for o in (out2, out3))
    assert m3["fmus"]["piezo_drive"]["fmi"] == 3 and m2["fmus"]["piezo_drive"]["fmi"] == 2
    assert m3["metrics"] == m2["metrics"]


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_fmi3_sources_rebuild_into_an_fmu_that_computes_the_same(built_fmus, built_fmus3, name, tmp_path):
    """The FMI 3 source FMU: its sources/ compiled as its buildDescription.xml says (nothing
    from this repository) computes the shipped binary's bits."""
    from test_fmu_sources import _rebuild

    rebuilt = _rebuild(built_fmus3[name], tmp_path)
    drive = _drive(read_model_description(str(built_fmus[name])))
    np.testing.assert_array_equal(_stepped(rebuilt, drive), _stepped(built_fmus3[name], drive))
