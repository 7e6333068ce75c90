"""Every FMU we export is a standard, self-contained FMI 2.0 CS FMU."""

import subprocess
import zipfile

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from hamr_cosim.fmu.build import DEFINITIONS

# What each unit our FMUs declare means, worked out by hand (not by the pint table under test):
# SI base-unit exponents (kg, m, s, A, rad; K, mol, cd unused) and the factor to SI.
_V = {"kg": 1, "m": 2, "s": -3, "A": -1}
_OHM = {"kg": 1, "m": 2, "s": -3, "A": -2}
BY_HAND = {
    "1": ({}, 1.0), "s": ({"s": 1}, 1.0), "ms": ({"s": 1}, 1e-3), "Hz": ({"s": -1}, 1.0),
    "m": ({"m": 1}, 1.0), "mm": ({"m": 1}, 1e-3), "m/s": ({"m": 1, "s": -1}, 1.0),
    "rad": ({"rad": 1}, 1.0), "rad/s": ({"rad": 1, "s": -1}, 1.0),
    "N": ({"kg": 1, "m": 1, "s": -2}, 1.0), "N/mm": ({"kg": 1, "s": -2}, 1e3),  # N/mm = 1e3 kg/s^2
    "s/m": ({"s": 1, "m": -1}, 1.0), "N.mm": ({"kg": 1, "m": 2, "s": -2}, 1e-3),
    "N.mm/rad": ({"kg": 1, "m": 2, "s": -2, "rad": -1}, 1e-3), "N/V": ({"m": -1, "s": 1, "A": 1}, 1.0),
    "V": (_V, 1.0), "V/s": ({**_V, "s": -4}, 1.0), "V/mm": ({**_V, "m": 1}, 1e3),
    "V.s/mm": ({**_V, "m": 1, "s": -2}, 1e3), "A": ({"A": 1}, 1.0), "uA": ({"A": 1}, 1e-6),
    "Ohm": (_OHM, 1.0), "MOhm": (_OHM, 1e6), "nF": ({"kg": -1, "m": -2, "s": 4, "A": 2}, 1e-9),
    "m/s/A": ({"m": 1, "s": -1, "A": -1}, 1.0),
}


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_fmu_validates_without_messages(built_fmus, name):
    assert validate_fmu(str(built_fmus[name])) == []


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_binary_needs_only_libc_and_libm(built_fmus, name, tmp_path):
    with zipfile.ZipFile(built_fmus[name]) as z:
        z.extract(f"binaries/linux64/{name}.so", tmp_path)
    out = subprocess.run(["readelf", "-d", str(tmp_path / "binaries/linux64" / f"{name}.so")],
                         check=True, capture_output=True, text=True).stdout
    needed = sorted(line.split("[")[1].rstrip("]") for line in out.splitlines() if "(NEEDED)" in line)
    assert set(needed) <= {"libc.so.6", "libm.so.6"}, needed


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_every_variable_has_unit_and_description(built_fmus, name):
    md = read_model_description(str(built_fmus[name]))
    declared = {u.name: u for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit in declared, v.name
            unit = declared[v.unit]
            assert unit.baseUnit is not None
            assert v.unit in BY_HAND, f"{v.unit}: add its SI meaning to BY_HAND"
            exponents, factor = BY_HAND[v.unit]
            for base in ("kg", "m", "s", "A", "K", "mol", "cd", "rad"):
                assert int(getattr(unit.baseUnit, base)) == exponents.get(base, 0), (v.name, v.unit, base)
            assert float(unit.baseUnit.factor) == pytest.approx(factor, rel=1e-12), (v.name, v.unit)


# the feedthrough our FMUs declare: the encoder and the controller compute the sample of t_k from
# their inputs at t_k (one xPC tick); everything else describes the end of its last step
FEEDTHROUGH = {
    "encoder": {"leg_est_x[1]": {"u_sig", "u_act", "leg_mocap_x", "leg_mocap_z", "mocap_sample_time"},
                "i_m[3]": {"u_sig", "u_act"}},
    "controller": {"u_sig[5]": {"leg_est_x", "leg_est_z"}, "u_ff[5]": set(), "leg_des_z[2]": set()},
}


def test_only_the_encoder_and_the_controller_feed_inputs_through(built_fmus):
    """Circuits describe the end of the last step (input_hold) and the mechanics and the mocap
    compute in the step; the encoder and the controller declare what they feed through, so the
    closed loop has no algebraic loop (the circuit breaks it) and no sample it does not need."""
    for name in DEFINITIONS:
        md = read_model_description(str(built_fmus[name]))
        deps = {u.variable.name: {d.name.split("[")[0] for d in u.dependencies} for u in md.outputs}
        expected = FEEDTHROUGH.get(name, {})
        for output, inputs in deps.items():
            if output in expected:
                assert inputs == expected[output], (name, output)
            elif name not in FEEDTHROUGH:
                assert not inputs, (name, output)


def test_declared_feedthrough_must_name_real_ports():
    from hamr_cosim.fmu.build import FmuBuildError, direct_feedthrough, fmu_spec

    spec = fmu_spec("controller")
    spec.feedthrough = {"u_sig": ["leg_est_y"]}
    with pytest.raises(FmuBuildError, match="leg_est_y"):
        direct_feedthrough(spec)


def test_feedthrough_is_read_off_the_equations():
    from hamr_cosim.fmu.build import direct_feedthrough, fmu_spec

    spec = fmu_spec("piezo_ideal")
    spec.input_hold = False  # as a plain equation model, u_act = u_sig feeds through
    deps = direct_feedthrough(spec)
    assert deps["u_act[2]"] == ["u_sig[2]"]
    assert deps["i_shunt[2]"] == ["u_sig[2]", "tip_velocity[2]"]
    lumped = fmu_spec("piezo_lumped")
    lumped.input_hold = False
    deps = direct_feedthrough(lumped)
    assert deps["u_act[1]"] == [] and deps["i_shunt[3]"] == ["u_sig[3]"]


# the design's rates: motion capture at 500 Hz; the controller, the encoder, and with them the
# circuits and the mechanics, at the 2.5 kHz control rate
OWN_RATE_HZ = {"mocap": 500.0}


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_default_experiment_steps_at_the_fmus_own_rate(built_fmus, name):
    md = read_model_description(str(built_fmus[name]))
    assert float(md.defaultExperiment.stepSize) == pytest.approx(1.0 / OWN_RATE_HZ.get(name, 2500.0), rel=1e-12)


# The robot figures every FMU is built with, written down from their sources, not read from the
# description or the FMU under test: [P] the paper (Sec. III umin = 0 V, umax = 225 V; Sec. IV-A
# Vicon at 500 Hz with 11 ms latency; Sec. IV-C Xs ~ 140, Xl ~ 120), [S] the sidecar's estimates
# converted by hand (Rs = 1e-3 MOhm = 1000 Ohm). The neutral drive is mid-range: 112.5 V.
CIRCUIT = {"C": 15.0, "R": 50.0, "zeta": 0.95, "Rs": 1000.0, "X_swing": 140.0, "X_lift": 120.0}
NEUTRAL_V = 0.5 * (0.0 + 225.0)
PAPER_PARAMETERS = {
    "piezo_ideal": CIRCUIT, "piezo_lumped": CIRCUIT, "encoder": CIRCUIT,
    "piezo_nonlinear": {**CIRCUIT, "bandwidth": 1000.0, "slew_rate": 5.0e4, "C_voltage_coefficient": 0.3,
                        "neutral_voltage": NEUTRAL_V},
    "controller": {"drive_min": 0.0, "drive_max": 225.0},
    "mocap": {"rate": 500.0, "latency": 0.011},
    "sfb_mechanics": {"mu": 0.51, "contact_stiffness": 1.0, "contact_damping": 40.0, "bias_voltage": 225.0},
}
LEGS = ["FL", "RL", "FR", "RR"]
ACTUATORS = [f"{leg}_{kind}" for leg in LEGS for kind in ("swing", "lift")]


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_fmu_parameters_are_the_robots(built_fmus, name):
    md = read_model_description(str(built_fmus[name]))
    start = {v.name: v.start for v in md.modelVariables}
    for parameter, value in PAPER_PARAMETERS[name].items():
        assert float(start[parameter]) == pytest.approx(value, rel=1e-12), parameter
    # every drive voltage input starts at the neutral voltage, where the piezo force is zero
    drive = [v for v in md.modelVariables if v.causality == "input" and v.name.split("[")[0] in ("u_sig", "u_act")]
    for v in drive:
        assert float(v.start) == pytest.approx(NEUTRAL_V, rel=1e-12), v.name
    if name == "sfb_mechanics":  # the bender's C0, parameter sheet 1.441e-3 N/V (swing)
        assert float(start["actuator_force_constant[1]"]) == pytest.approx(1.441e-3, rel=1e-3)


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_vector_elements_are_labelled_in_the_robots_order(built_fmus, name):
    """4-vectors are legs FL, RL, FR, RR and 8-vectors actuators (swing, lift) per leg, the order
    the mechanics, the encoder and the controller index their arrays by."""
    md = read_model_description(str(built_fmus[name]))
    labelled = [v for v in md.modelVariables if v.description.endswith(")") and "[" in v.name]
    assert labelled or name == "mocap", "no labelled vector"
    for v in labelled:
        label = v.description.rsplit("(", 1)[1].rstrip(")")
        if label in LEGS or label in ACTUATORS:
            k = int(v.name.split("[")[1].rstrip("]")) - 1
            assert label == (LEGS if label in LEGS else ACTUATORS)[k], v.name
