"""Model Exchange variants of the circuits that are ODEs (piezo_lumped, piezo_nonlinear; FMI 2.0
in fmus/build/me, FMI 3.0 in fmus/build/fmi3/me): valid, integrated by fmpy.simulate_fmu's CVODE
against the closed forms the Co-Simulation tests use (RC step and sine, the amplifier's slew
rate and two-pole small-signal step), refusing Co-Simulation calls, and in our master's loop."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu
from test_fmu_circuits import NEUTRAL, _linear_response

from hamr_cosim.fmu.build import MODEL_EXCHANGE

VERSIONS = (2, 3)


@pytest.mark.parametrize("fmi", VERSIONS)
@pytest.mark.parametrize("name", MODEL_EXCHANGE)
def test_every_model_exchange_fmu_validates_without_a_message(built_me, fmi, name):
    path = built_me[fmi][name]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    assert md.modelExchange is not None and md.coSimulation is None
    assert md.numberOfContinuousStates == {"piezo_lumped": 8, "piezo_nonlinear": 16}[name]
    assert md.numberOfEventIndicators == 0


def _table(md, times, u_sig, tip_velocity=0.0) -> np.ndarray:
    """fmpy's input table for the 8 drives and tip velocities: FMI 2 scalars name[k] or FMI 3 arrays."""
    three = md.fmiVersion.startswith("3")
    if three:
        table = np.zeros(len(times), dtype=[("time", float), ("u_sig", float, (8,)), ("tip_velocity", float, (8,))])
        table["u_sig"] = np.asarray(u_sig, float)[:, None]
        table["tip_velocity"] = tip_velocity
    else:
        fields = [("time", float)] + [(f"{n}[{k}]", float) for n in ("u_sig", "tip_velocity") for k in range(1, 9)]
        table = np.zeros(len(times), dtype=fields)
        for k in range(1, 9):
            table[f"u_sig[{k}]"] = u_sig
            table[f"tip_velocity[{k}]"] = tip_velocity
    table["time"] = times
    return table


def _simulate(path, table, stop, interval, output="u_act", start_values=None):
    """The first actuator's `output` (and the time) from fmpy's Model Exchange integration."""
    md = read_model_description(str(path))
    three = md.fmiVersion.startswith("3")
    result = simulate_fmu(str(path), fmi_type="ModelExchange", stop_time=stop, output_interval=interval, input=table,
                          output=[output if three else f"{output}[1]"], relative_tolerance=1e-10,
                          start_values=start_values or {})
    values = result[output][:, 0] if three else result[f"{output}[1]"]
    after = np.r_[np.diff(result["time"]) > 0, True]  # fmpy records an event time twice: keep the value after it
    p = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter" and v.type in ("Real", "Float64")}
    return result["time"][after], values[after], p


@pytest.mark.parametrize("fmi", VERSIONS)
def test_lumped_step_response_is_the_closed_form(built_me, fmi):
    """The drive steps from 112.5 V to 200 V at t1 = 10 us: u_act rests at u_sig R / (R + Rs)
    before and follows the RC + shunt exponential after (tau = 14.25 us), to CVODE's tolerance."""
    path = built_me[fmi]["piezo_lumped"]
    t1 = 1e-5
    md = read_model_description(str(path))
    table = _table(md, [0.0, t1, t1, 1.0], [NEUTRAL, NEUTRAL, 200.0, 200.0])
    t, u, p = _simulate(path, table, 2e-4, 2e-6)
    u0 = NEUTRAL * p["R"] * 1e6 / (p["R"] * 1e6 + p["Rs"])
    before, after = t <= t1, t > t1
    np.testing.assert_allclose(u[before], u0, rtol=1e-12)
    expected = _linear_response(p, t[after] - t1, u0, (200.0, 0, 0, 0), (0.0, 0, 0, 0))
    assert np.abs(u[after] - expected).max() / (200.0 - u0) < 1e-8  # achieved 1.1e-9 (rtol 1e-10)
    # 190 us after the step, 13.3 tau: within 87.5 V e^-13 = 2e-4 V of where it settles
    assert u[-1] == pytest.approx(200.0 * p["R"] * 1e6 / (p["R"] * 1e6 + p["Rs"]), abs=87.5 * np.exp(-13))


@pytest.mark.parametrize("fmi", VERSIONS)
def test_lumped_sampled_10hz_sine_is_the_closed_form(built_me, fmi):
    """A 10 Hz, 100 V sine and a 15 mm/s tip velocity in quadrature, sampled at 2.5 kHz and held
    between samples (as a co-simulation master feeds a Model Exchange FMU): each 0.4 ms interval
    is the exact exponential approach to that interval's rest voltage, by hand,
        u_(k+1) = u_ss,k + (u_k - u_ss,k) e^(-h/tau),   u_ss = (u_sig/Rs - v/X) (Rs || R).
    The samples go to fmpy as a staircase (two rows per sample time: an input event), because
    its Model Exchange loop does not restart CVODE where a tabled input merely changes slope, and
    integrates badly across such kinks (5 % off here) or gives up at tight tolerances."""
    path = built_me[fmi]["piezo_lumped"]
    md = read_model_description(str(path))
    w, h, n = 2 * np.pi * 10, 4e-4, 500
    samples = h * np.arange(n + 1)
    drive, tip = NEUTRAL + 100 * np.sin(w * samples), 0.015 * np.cos(w * samples)
    times = np.concatenate([[0.0], np.repeat(samples[1:], 2)])  # at each sample: the old value, then the new
    held = np.concatenate([[0], np.repeat(np.arange(1, n + 1), 2) - np.tile([1, 0], n)])
    table = _table(md, times, drive[held], 0.0)
    for k in range(1, 9):
        if md.fmiVersion.startswith("3"):
            table["tip_velocity"][:, k - 1] = tip[held]
        else:
            table[f"tip_velocity[{k}]"] = tip[held]
    t, u, p = _simulate(path, table, n * h, h)
    rs, r, zc, x_swing = p["Rs"], p["R"] * 1e6, p["zeta"] * p["C"] * 1e-9, p["X_swing"]
    parallel = 1 / (1 / rs + 1 / r)
    tau = zc * parallel
    rest = (drive / rs - tip / x_swing) * parallel
    expected = [rest[0]]  # at rest at t = 0
    for k in range(n):
        expected.append(rest[k] + (expected[-1] - rest[k]) * np.exp(-h / tau))
    np.testing.assert_allclose(t, samples, rtol=0, atol=1e-12)
    assert np.ptp(u) > 190  # the 200 V peak to peak of the drive
    assert np.abs(u - np.array(expected)).max() / 100.0 < 1e-9  # achieved 2.1e-10 (rtol 1e-10)


@pytest.mark.parametrize("fmi", VERSIONS)
def test_nonlinear_slew_rate_and_small_signal_bandwidth(built_me, fmi):
    """The amplifier ramps at its slew rate through a large step, and a 1 V step rises as the
    two poles in series (the amplifier's bandwidth and the shunt's zeta C Rs), as in Co-Simulation."""
    path = built_me[fmi]["piezo_nonlinear"]
    md = read_model_description(str(path))
    params = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
    slew, bandwidth = params["slew_rate"], params["bandwidth"]
    t1 = 1e-5
    t, u, _ = _simulate(path, _table(md, [0.0, t1, t1, 1.0], [NEUTRAL, NEUTRAL, 220.0, 220.0]), t1 + 4e-4, 2e-5)
    slope = np.gradient(u, t)[(t > t1 + 1e-4) & (t < t1 + 3e-4)]
    assert slope.mean() == pytest.approx(slew, rel=0.05)
    tau1 = 1 / (2 * np.pi * bandwidth)
    tau2 = params["zeta"] * params["C"] * 1e-9 / (1 / params["Rs"] + 1 / (params["R"] * 1e6))
    table = _table(md, [0.0, t1, t1, 1.0], [NEUTRAL, NEUTRAL, NEUTRAL + 1.0, NEUTRAL + 1.0])
    t, u, _ = _simulate(path, table, t1 + 2 * tau1, 2 * tau1 / 50)
    rise = u[-1] - u[0]
    s = 2 * tau1
    two_pole = 1 - (tau1 * np.exp(-s / tau1) - tau2 * np.exp(-s / tau2)) / (tau1 - tau2)
    r = params["R"] * 1e6
    assert rise == pytest.approx(two_pole * r / (r + params["Rs"]), rel=2e-3)


@pytest.mark.parametrize("fmi", VERSIONS)
def test_co_simulation_calls_and_wrong_sizes_are_refused(built_me, fmi, tmp_path):
    """A Model Exchange binary refuses Co-Simulation instantiation; in event mode the states
    cannot be set (continuous-time mode only), and a wrong number of states is an error."""
    from ctypes import c_double

    from fmpy import extract
    from fmpy.fmi1 import FMICallException

    path = built_me[fmi]["piezo_lumped"]
    md = read_model_description(str(path))
    unzipped = extract(str(path), unzipdir=str(tmp_path / "fmu"))
    messages = []
    if fmi == 2:
        from fmpy.fmi2 import FMU2Model, FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        def log(env, name, status, category, message):
            messages.append(message.decode().replace("%%", "%"))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log)
        slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="piezo_lumped", instanceName="cs")
        with pytest.raises(Exception):
            slave.instantiate(callbacks=cb)
        assert any("built for Model Exchange only" in m for m in messages), messages
        fmu = FMU2Model(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="piezo_lumped", instanceName="me")
        fmu.instantiate(callbacks=cb)
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        set_states = fmu.setContinuousStates
    else:
        from fmpy.fmi3 import FMU3Model

        def log(env, status, category, message):
            messages.append(message.decode())

        fmu = FMU3Model(guid=md.instantiationToken, unzipDirectory=unzipped, modelIdentifier="piezo_lumped",
                        instanceName="me")
        fmu.instantiate(logMessage=log)
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        set_states = fmu.setContinuousStates
    x = (c_double * 8)(*[100.0] * 8)
    with pytest.raises(FMICallException):
        set_states(x, 8)  # still in event mode
    assert any("continuous-time mode" in m and "event mode" in m for m in messages), messages
    fmu.reset()
    if fmi == 2:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
    else:
        fmu.enterInitializationMode(startTime=0.0)
    fmu.exitInitializationMode()
    if fmi == 2:
        fmu.newDiscreteStates()
    else:
        fmu.updateDiscreteStates()
    fmu.enterContinuousTimeMode()
    set_states(x, 8)
    derivatives = (c_double * 8)()
    (fmu.getDerivatives if fmi == 2 else fmu.getContinuousStateDerivatives)(derivatives, 8)
    p = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter" and v.type in ("Real", "Float64")}
    rs, r, zc = p["Rs"], p["R"] * 1e6, p["zeta"] * p["C"] * 1e-9
    # du/dt of eq. 18 at u_act = 100 V, u_sig = 112.5 V, no tip motion, by hand
    assert derivatives[0] == pytest.approx(((NEUTRAL - 100.0) / rs - 100.0 / r) / zc, rel=1e-12)
    with pytest.raises(FMICallException):
        set_states((c_double * 7)(), 7)
    assert any("7 continuous states given, this FMU has 8" in m for m in messages), messages
    fmu.freeInstance()


def test_the_trot_with_the_model_exchange_circuit_follows_the_co_simulation_one(built_fmus, built_me, tmp_path):
    """In our master's loop (0.2 s of the 10 Hz heuristic trot) the Model Exchange lumped circuit,
    integrated by the master's CVODE at rtol 1e-10 with the drive held over each step, against the
    Co-Simulation one with the drive held (input_hold = 0; its exact step): the same actuator
    voltages and robot motion. The Co-Simulation circuit's outputs describe the end of the last
    step, so its u_drive is the previous sample: `delay = true` feeds the encoder the same from
    the Model Exchange one, whose u_drive is u_sig now (direct feedthrough). i_shunt differs by
    definition: read right after the new drive is set (ME) or at the end of the step (CS)."""
    from hamr_cosim.cosim import read_results
    from hamr_cosim.trial import run_scenario
    from hamr_cosim.paths import SCENARIO_DIR

    text = (SCENARIO_DIR / "trot_10hz_cardstock_heuristic.toml").read_text().replace("duration_cycles = 15", "duration_cycles = 2")
    text = text.replace('to = "piezo_drive.tip_velocity"\nextrapolate = true', 'to = "piezo_drive.tip_velocity"')
    circuit = 'fmu = "fmus/build/piezo_lumped.fmu"'
    variants = {
        "cs": text.replace(circuit, circuit + "\nparameters = { input_hold = 0 }"),
        "me": text.replace(circuit, f'fmu = "{built_me[2]["piezo_lumped"]}"\ninterface = "me"\ntolerance = 1e-10').replace(
            'from = "piezo_drive.u_drive"\nto = "encoder.u_sig"', 'from = "piezo_drive.u_drive"\nto = "encoder.u_sig"\ndelay = true'),
    }
    results = {}
    for kind, scenario in variants.items():
        path = tmp_path / f"{kind}.toml"
        path.write_text(scenario.replace('name = "trot_10hz_cardstock_heuristic"', f'name = "trot_{kind}"'))
        run = run_scenario(path, tmp_path / kind)
        assert run.status == "ok", run.failure
        results[kind] = read_results(tmp_path / kind / "results.parquet")
    cs, me = results["cs"], results["me"]
    for k in range(1, 9):
        name = f"piezo_drive.u_act[{k}]"
        assert np.ptp(cs[name]) > 100  # the trot's drive swings
        assert np.abs(me[name] - cs[name]).max() < 1e-6  # V; achieved 3e-8 (the results' 36 mantissa bits)
    for name in ("mechanics.com_x", "mechanics.chassis_z"):
        assert np.abs(me[name] - cs[name]).max() < 1e-6  # mm; achieved 9e-9
    assert np.abs(me["encoder.i_m[1]"] - cs["encoder.i_m[1]"]).max() < 1e-3  # uA of a 130 uA swing; achieved 2e-5


def _in_continuous_time(path, fmi, tmp_path):
    """An initialised Model Exchange instance in continuous-time mode, at its start values."""
    from fmpy import extract

    md = read_model_description(str(path))
    unzipped = extract(str(path), unzipdir=str(tmp_path / f"dd{fmi}"))
    if fmi == 2:
        from fmpy.fmi2 import FMU2Model

        fmu = FMU2Model(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.modelExchange.modelIdentifier,
                        instanceName="dd")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.newDiscreteStates()
    else:
        from fmpy.fmi3 import FMU3Model

        fmu = FMU3Model(guid=md.instantiationToken, unzipDirectory=unzipped,
                        modelIdentifier=md.modelExchange.modelIdentifier, instanceName="dd")
        fmu.instantiate()
        fmu.enterInitializationMode(startTime=0.0)
        fmu.exitInitializationMode()
        fmu.updateDiscreteStates()
    fmu.enterContinuousTimeMode()
    return md, fmu


def _partial(md, fmu, fmi, unknown: str, known: str) -> float:
    """d unknown / d known, both named FMI 2's way (name[k]), from fmi2/fmi3GetDirectionalDerivative
    (FMI 3: the whole arrays, seeded at the known element)."""
    if fmi == 2:
        vr = {v.name: v.valueReference for v in md.modelVariables}
        return fmu.getDirectionalDerivative([vr[unknown]], [vr[known]], [1.0])[0]
    variables = {v.name: v for v in md.modelVariables}

    def split(name):
        base, index = name.rsplit("[", 1)
        if base.startswith("der("):
            base, index = base + ")", index[:-1]
        return variables[base], int(index.rstrip("])")) - 1

    (u, i), (k, j) = split(unknown), split(known)
    seed = [0.0] * k.shape[0]
    seed[j] = 1.0
    return fmu.getDirectionalDerivative([u.valueReference], [k.valueReference], seed, u.shape[0])[i]


@pytest.mark.parametrize("fmi", VERSIONS)
def test_lumped_directional_derivatives_are_the_circuit_s_by_hand(built_me, fmi, tmp_path):
    """The Jacobian of zeta C du/dt = (u_sig - u)/Rs - u/R - v/X and i_shunt = (u_sig - u)/Rs
    (in uA), by hand: the state's own rate a = -(1/Rs + 1/R)/(zeta C) (-7.0e4 1/s), the drive's
    1/(Rs zeta C), the tip velocity's -1/(X zeta C); nothing across actuators."""
    md, fmu = _in_continuous_time(built_me[fmi]["piezo_lumped"], fmi, tmp_path)
    p = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter" and v.type in ("Real", "Float64")}
    zc, rs, r = p["zeta"] * p["C"] * 1e-9, p["Rs"], p["R"] * 1e6
    rate = -(1 / rs + 1 / r) / zc
    assert rate == pytest.approx(-7.018e4, rel=1e-3)  # 1 / (14.25 us)
    by_hand = {
        ("der(u_act[1])", "u_act[1]"): rate,
        ("der(u_act[1])", "u_sig[1]"): 1 / (rs * zc),
        ("der(u_act[2])", "tip_velocity[2]"): -1 / (p["X_lift"] * zc),  # actuator 2 is a lift actuator
        ("der(u_act[1])", "u_sig[2]"): 0.0,
        ("i_shunt[3]", "u_act[3]"): -1e6 / rs,
        ("i_shunt[3]", "u_sig[3]"): 1e6 / rs,
        ("i_shunt[3]", "tip_velocity[3]"): 0.0,
    }
    for (unknown, known), expected in by_hand.items():
        assert _partial(md, fmu, fmi, unknown, known) == pytest.approx(expected, rel=1e-12, abs=1e-300), (unknown, known)
    fmu.freeInstance()


@pytest.mark.parametrize("fmi", VERSIONS)
def test_nonlinear_directional_derivatives_at_rest_are_the_amplifier_s_pole(built_me, fmi, tmp_path):
    """At rest (v_amp = u_sig) S tanh(2 pi f_b (u_sig - v_amp) / S) has slope 2 pi f_b in u_sig and
    -2 pi f_b in v_amp (the amplifier's small-signal pole); the actuator sees v_amp through Rs."""
    md, fmu = _in_continuous_time(built_me[fmi]["piezo_nonlinear"], fmi, tmp_path)
    p = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter" and v.type in ("Real", "Float64")}
    pole = 2 * np.pi * p["bandwidth"]
    assert _partial(md, fmu, fmi, "der(u_drive[1])", "u_drive[1]") == pytest.approx(-pole, rel=1e-12)
    assert _partial(md, fmu, fmi, "der(u_drive[1])", "u_sig[1]") == pytest.approx(pole, rel=1e-12)
    assert _partial(md, fmu, fmi, "der(u_drive[1])", "u_act[1]") == 0.0
    assert _partial(md, fmu, fmi, "i_shunt[1]", "u_drive[1]") == pytest.approx(1e6 / p["Rs"], rel=1e-12)
    fmu.freeInstance()


@pytest.mark.parametrize("fmi", VERSIONS)
@pytest.mark.parametrize("name", MODEL_EXCHANGE)
def test_model_exchange_sources_rebuild_into_an_fmu_that_computes_the_same(built_me, fmi, name, tmp_path):
    """The Model Exchange source FMU rebuilt from its own sources/ and buildDescription.xml gives
    the shipped binary's results in fmpy's Model Exchange simulation (a drive step)."""
    from test_fmu_sources import _rebuild

    path = built_me[fmi][name]
    rebuilt = _rebuild(path, tmp_path)
    md = read_model_description(str(path))
    table = _table(md, [0.0, 1e-5, 1e-5, 1.0], [NEUTRAL, NEUTRAL, 150.0, 150.0])
    shipped = _simulate(path, table, 2e-4, 4e-6)[1]
    assert np.ptp(shipped) > 1.0
    np.testing.assert_array_equal(_simulate(rebuilt, table, 2e-4, 4e-6)[1], shipped)
