"""The FMI 3.0 variants of our FMUs follow the FMI 3.0 Co-Simulation state machine (FMI 3.0.1,
section 4.2, without event mode: hasEventMode is false), as the FMI 2.0 ones follow FMI 2.0's
(tests/test_fmu_state_machine.py, which this file mirrors).

Each FMU is loaded from fmus/build/fmi3 through fmpy's low-level FMU3Slave: every call out of
order must return fmi3Error and tell the logger why (category logStatusError); the legal orders,
fmi3Reset and a second initialisation must work, and a run after a reset must reproduce the first
one exactly.  FMI 3 specifics: value references are unique across types (0 is `time`), vector
ports are arrays set and read whole, and there are no input derivatives."""

from __future__ import annotations

import math
import shutil
import tempfile

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave

from hamr_cosim.fmu.build import DEFINITIONS

OK, ERROR = 0, 3  # fmi3Status (fmi3FunctionTypes.h)
STEP = 0.0004  # the 2.5 kHz communication step of the loop


class Instance:
    """One instance of a built FMI 3 FMU whose log messages are kept in `messages`."""

    def __init__(self, path):
        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self._dir = extract(str(path), unzipdir=tempfile.mkdtemp(prefix="hamr_test_states3_"))
        self.messages: list[tuple[int, str, str]] = []

        def log(env, status, category, message):  # FMI 3 passes the finished message
            self.messages.append((status, category.decode(), message.decode()))

        self.fmu = FMU3Slave(guid=self.md.instantiationToken, unzipDirectory=self._dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="states")
        self.fmu.instantiate(logMessage=log)

    def call(self, function: str, *args, **kwargs) -> int:
        """The FMI status of fmpy's wrapper of `function` (which raises on fmi3Error)."""
        try:
            getattr(self.fmu, function)(*args, **kwargs)
        except FMICallException as e:
            return e.status
        return OK

    def vr(self, name: str) -> int:
        return self.vars[name].valueReference

    def size(self, name: str) -> int:
        return int(math.prod(self.vars[name].shape)) if self.vars[name].dimensions else 1

    def names(self, causality: str, type_: str = "Float64") -> list[str]:
        return [v.name for v in self.md.modelVariables if v.causality == causality and v.type == type_]

    def setter(self, name: str):
        return {"Float64": self.fmu.setFloat64, "Int32": self.fmu.setInt32}[self.vars[name].type]

    def initialize(self, parameters: dict | None = None):
        for name, value in (parameters or {}).items():
            self.setter(name)([self.vr(name)], [value])
        self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()

    def get(self, names: list[str]) -> list[float]:
        return self.fmu.getFloat64([self.vr(n) for n in names], sum(self.size(n) for n in names))

    def close(self):
        self.fmu.freeInstance()
        shutil.rmtree(self._dir, ignore_errors=True)

    def error_log(self) -> str:
        """The error messages logged so far, one a line."""
        return "\n".join(m for status, category, m in self.messages if status == ERROR and category == "logStatusError")


@pytest.fixture
def open_fmu(built_fmus3):
    opened = []

    def open_(name: str) -> Instance:
        opened.append(Instance(built_fmus3[name]))
        return opened[-1]

    yield open_
    for instance in opened:
        instance.close()


def _in_step_mode(fmu: Instance) -> Instance:
    fmu.initialize()
    return fmu


def _terminated(fmu: Instance) -> Instance:
    fmu.initialize()
    fmu.fmu.terminate()
    return fmu


def _in_initialization_mode(fmu: Instance) -> Instance:
    fmu.fmu.enterInitializationMode(startTime=0.0)
    return fmu


STEP_ARGS = dict(currentCommunicationPoint=0.0, communicationStepSize=STEP)

# (state reached by, call, arguments, what the message must say): the standard's legal states,
# e.g. fmi3DoStep only in step mode, fmi3EnterInitializationMode only right after instantiation,
# and event and configuration mode never (hasEventMode false, no structural parameters).
ILLEGAL_ORDERS = [
    ("instantiated", lambda f: f, "doStep", STEP_ARGS, ["fmi3DoStep", "instantiated"]),
    ("initialization", _in_initialization_mode, "doStep", STEP_ARGS, ["fmi3DoStep", "initialization mode"]),
    ("instantiated", lambda f: f, "exitInitializationMode", {}, ["fmi3ExitInitializationMode", "instantiated"]),
    ("initialization", _in_initialization_mode, "enterInitializationMode", {},
     ["fmi3EnterInitializationMode", "initialization mode"]),
    ("step", _in_step_mode, "enterInitializationMode", {}, ["fmi3EnterInitializationMode", "step mode"]),
    ("instantiated", lambda f: f, "terminate", {}, ["fmi3Terminate", "instantiated"]),
    ("initialization", _in_initialization_mode, "terminate", {}, ["fmi3Terminate", "initialization mode"]),
    ("terminated", _terminated, "doStep", STEP_ARGS, ["fmi3DoStep", "terminated"]),
    ("terminated", _terminated, "terminate", {}, ["fmi3Terminate", "terminated"]),
    ("step", _in_step_mode, "enterEventMode", {}, ["fmi3EnterEventMode", "no event mode"]),
    ("step", _in_step_mode, "enterConfigurationMode", {}, ["fmi3EnterConfigurationMode", "structural parameters"]),
    ("step", _in_step_mode, "getFMUState", {}, ["fmi3GetFMUState", "not supported"]),
    ("step", _in_step_mode, "doStep", dict(currentCommunicationPoint=0.0, communicationStepSize=0.0),
     ["step size must be positive"]),
]


@pytest.mark.parametrize("reach, call, kwargs, says", [c[1:] for c in ILLEGAL_ORDERS],
                         ids=[f"{c[2]}-in-{c[0]}" for c in ILLEGAL_ORDERS])
def test_an_illegal_call_order_is_refused_and_logged(open_fmu, reach, call, kwargs, says):
    fmu = reach(open_fmu("piezo_lumped"))
    assert fmu.error_log() == ""
    assert fmu.call(call, **kwargs) == ERROR
    log = fmu.error_log()
    assert all(word in log for word in says), log


def test_getters_are_refused_before_initialization_mode(open_fmu):
    fmu = open_fmu("piezo_lumped")
    assert fmu.call("getFloat64", [fmu.vr("u_act")], 8) == ERROR
    assert "fmi3GetFloat64 is not allowed in state instantiated" in fmu.error_log()


def test_instantiation_with_event_mode_or_a_wrong_token_is_refused(built_fmus3, tmp_path):
    md = read_model_description(str(built_fmus3["piezo_lumped"]))
    unzipped = extract(str(built_fmus3["piezo_lumped"]), unzipdir=str(tmp_path / "fmu"))
    for guid, kwargs, says in [(md.instantiationToken, {"eventModeUsed": True}, "no event mode"),
                               ("{00000000-0000-0000-0000-000000000000}", {}, "instantiation token")]:
        messages = []
        fmu = FMU3Slave(guid=guid, unzipDirectory=unzipped, modelIdentifier="piezo_lumped", instanceName="refused")
        with pytest.raises(Exception):
            fmu.instantiate(logMessage=lambda env, status, cat, msg: messages.append(msg.decode()), **kwargs)
        assert any(says in m for m in messages), messages
        fmu.freeLibrary()


@pytest.mark.parametrize("reach", [lambda f: f, _in_initialization_mode, _in_step_mode],
                         ids=["instantiated", "initialization", "step"])
def test_outputs_and_time_are_never_settable(open_fmu, reach):
    fmu = reach(open_fmu("piezo_lumped"))
    assert fmu.call("setFloat64", [fmu.vr("u_act")], [1.0] * 8) == ERROR
    # the message names the FMI 3 value reference (unique across types, 0 is time), not the core's
    assert f"Real variable {fmu.vr('u_act')} is calculated (an output or local)" in fmu.error_log()
    fmu = reach(open_fmu("piezo_lumped"))
    assert fmu.call("setFloat64", [fmu.vr("time")], [1.0]) == ERROR
    assert "time is the independent variable" in fmu.error_log()


def test_fixed_parameters_are_settable_until_initialization_ends(open_fmu):
    fmu = open_fmu("piezo_lumped")
    parameters = [v for v in fmu.md.modelVariables if v.causality == "parameter"]
    assert parameters and all(v.variability == "fixed" for v in parameters)  # C among them
    assert fmu.call("setFloat64", [fmu.vr("C")], [20.0]) == OK  # instantiated
    fmu.fmu.enterInitializationMode(startTime=0.0)
    assert fmu.call("setFloat64", [fmu.vr("C")], [21.0]) == OK  # initialization mode
    fmu.fmu.exitInitializationMode()
    assert fmu.fmu.getFloat64([fmu.vr("C")]) == [21.0]
    assert fmu.call("setFloat64", [fmu.vr("C")], [22.0]) == ERROR  # step mode
    assert "is a fixed parameter, which cannot be set in state step mode" in fmu.error_log()


def test_fixed_integer_and_string_parameters_are_refused_in_step_mode(open_fmu):
    circuit = _in_step_mode(open_fmu("piezo_lumped"))
    assert circuit.call("setInt32", [circuit.vr("input_hold")], [0]) == ERROR
    assert "Integer variable" in circuit.error_log() and "fixed parameter" in circuit.error_log()
    controller = _in_step_mode(open_fmu("controller"))
    assert controller.call("setString", [controller.vr("plan_file")], ["other.csv"]) == ERROR
    assert "String variable" in controller.error_log() and "fixed parameter" in controller.error_log()


def test_inputs_are_settable_in_every_state_that_allows_setting(open_fmu):
    fmu = open_fmu("piezo_lumped")
    u_sig = fmu.vr("u_sig")
    assert fmu.call("setFloat64", [u_sig], [100.0] * 8) == OK
    _in_initialization_mode(fmu)
    assert fmu.call("setFloat64", [u_sig], [110.0] * 8) == OK
    fmu.fmu.exitInitializationMode()
    assert fmu.call("setFloat64", [u_sig], list(range(120, 128))) == OK
    assert fmu.fmu.getFloat64([u_sig], 8) == list(map(float, range(120, 128)))  # the array, element by element
    assert fmu.error_log() == ""


def test_arrays_are_set_and_read_whole(open_fmu):
    """An array's value reference stands for all its elements: a call with fewer values than the
    arrays have elements is refused, and so is a value reference inside an array."""
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    assert fmu.call("setFloat64", [fmu.vr("u_sig")], [100.0] * 7) == ERROR
    assert "7 values" in fmu.error_log()
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    assert fmu.call("getFloat64", [fmu.vr("u_sig") + 1], 1) == ERROR
    assert "inside an array" in fmu.error_log()
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    assert fmu.fmu.getFloat64([fmu.vr("time")]) == [0.0]
    fmu.fmu.doStep(**STEP_ARGS)
    assert fmu.fmu.getFloat64([fmu.vr("time")]) == [STEP]


def test_a_refused_batch_changes_nothing(open_fmu):
    fmu = _in_initialization_mode(open_fmu("piezo_lumped"))
    u_sig, output = fmu.vr("u_sig"), fmu.vr("u_act")
    before = fmu.fmu.getFloat64([u_sig], 8)
    assert fmu.call("setFloat64", [u_sig, output], [1.0] * 16) == ERROR
    assert fmu.fmu.getFloat64([u_sig], 8) == before


def test_types_it_lacks_and_out_of_range_references_are_refused(open_fmu):
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    assert fmu.call("setBoolean", [0], [True]) == ERROR
    assert "no Boolean variables" in fmu.error_log()
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    assert fmu.call("getFloat64", [10_000]) == ERROR
    assert "value reference 10000 is not a Float64 variable" in fmu.error_log()
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    assert fmu.call("getInt32", [fmu.vr("C")]) == ERROR  # a Float64's reference is no Int32's
    assert "is not a Int32 variable" in fmu.error_log()


def test_after_an_error_only_getters_reset_and_free_are_allowed(open_fmu):
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    out = fmu.vr("u_act")
    value = fmu.fmu.getFloat64([out], 8)
    assert fmu.call("setFloat64", [out], [1.0] * 8) == ERROR  # puts the instance into the error state
    assert fmu.call("doStep", **STEP_ARGS) == ERROR
    assert "fmi3DoStep is not allowed in state error" in fmu.error_log()
    assert fmu.call("setFloat64", [fmu.vr("u_sig")], [1.0] * 8) == ERROR
    assert fmu.call("terminate") == ERROR
    assert fmu.fmu.getFloat64([out], 8) == value  # getters still answer, for diagnosis
    assert fmu.call("reset") == OK
    fmu.initialize()
    assert fmu.call("doStep", **STEP_ARGS) == OK


def test_do_step_reports_the_time_reached_and_no_events(open_fmu):
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    event, terminate, early, last = fmu.fmu.doStep(**STEP_ARGS)
    assert (event, terminate, early, last) == (False, False, False, pytest.approx(STEP))
    value = fmu.get(["u_act"])
    fmu.fmu.terminate()
    assert fmu.get(["u_act"]) == value


def test_initial_outputs_are_computed_in_initialization_mode(open_fmu):
    """The initial unknowns (the outputs) follow what was set in initialisation mode. At rest C
    carries no current and u_act divides u_sig between Rs and R: u_act = u_sig R / (R + Rs)."""
    fmu = _in_initialization_mode(open_fmu("piezo_lumped"))
    r_ohm = fmu.fmu.getFloat64([fmu.vr("R")])[0] * 1e6  # R is in MOhm, Rs in Ohm
    rs_ohm = fmu.fmu.getFloat64([fmu.vr("Rs")])[0]
    u_sig = float(fmu.vars["u_sig"].start.split()[0])
    assert fmu.get(["u_act"])[0] == pytest.approx(u_sig * r_ohm / (r_ohm + rs_ohm), rel=1e-12)
    fmu.fmu.setFloat64([fmu.vr("u_sig")], [200.0] * 8)
    assert fmu.get(["u_act"]) == pytest.approx([200.0 * r_ohm / (r_ohm + rs_ohm)] * 8, rel=1e-12)
    fmu.fmu.exitInitializationMode()
    assert fmu.get(["u_act"])[0] == pytest.approx(200.0 * r_ohm / (r_ohm + rs_ohm), rel=1e-12)
    assert fmu.error_log() == ""


# ------------------------------------------------------------------ reset and a second run

# a value for the second run that differs from the start value and is legal
PERTURBED_INTEGER = {"input_hold": lambda start: 0, "seed": lambda start: start + 6, "substeps": lambda start: start + 1}


def _starts(fmu: Instance, name: str) -> list[float]:
    values = [float(x) for x in str(fmu.vars[name].start).split()]
    return values * fmu.size(name) if len(values) == 1 else values


def _run(fmu: Instance, steps: int, parameters: dict, phase: float) -> np.ndarray:
    """Initialise with `parameters`, drive every Float64 input around its start value, and return
    the outputs after each step (and at initialisation)."""
    fmu.initialize(parameters)
    inputs = fmu.names("input")
    starts = np.array([x for n in inputs for x in _starts(fmu, n)])
    outputs = fmu.names("output")
    rows = [fmu.get(outputs)]
    for k in range(steps):
        t = k * STEP
        drive = starts + 0.02 * (1 + np.abs(starts)) * math.sin(2 * math.pi * 30 * t + phase)
        fmu.fmu.setFloat64([fmu.vr(n) for n in inputs], list(drive))
        fmu.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
        rows.append(fmu.get(outputs))
    return np.array(rows)


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_a_run_after_reset_equals_the_first(open_fmu, name):
    """Run, terminate, reset; run with other parameters and inputs, reset mid-run; run as the
    first time: the outputs must be bit for bit the first run's."""
    fmu = open_fmu(name)
    first = _run(fmu, 50, {}, phase=0.0)  # 20 ms: past the mocap latency
    fmu.fmu.terminate()
    assert fmu.call("reset") == OK
    other = {n: _starts(fmu, n)[0] * 1.01 for n in fmu.names("parameter") if fmu.size(n) == 1}
    other |= {n: PERTURBED_INTEGER[n](int(fmu.vars[n].start)) for n in fmu.names("parameter", "Int32")}
    second = _run(fmu, 45, other, phase=1.0)
    assert not np.array_equal(second, first[:46])  # the second run really was different
    assert fmu.call("reset") == OK  # in step mode
    again = _run(fmu, 50, {}, phase=0.0)
    np.testing.assert_array_equal(again, first)
    assert fmu.error_log() == ""
