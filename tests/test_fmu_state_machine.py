"""Our FMUs follow the FMI 2.0 Co-Simulation state machine (FMI 2.0.4, section 4.2.4).

Each FMU is loaded from its built .fmu through fmpy's low-level FMU2Slave: every call out of
order must return fmi2Error and tell the logger why (category logStatusError); the legal orders,
fmi2Reset and a second initialisation must work, and a run after a reset must reproduce the
first one exactly."""

from __future__ import annotations

import math
import shutil
import tempfile
import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from hamr_cosim.fmu.build import DEFINITIONS

OK, ERROR = 0, 3  # fmi2Status (fmi2Functions.h)
STEP = 0.0004  # the 2.5 kHz communication step of the loop


class Instance:
    """One instance of a built FMU whose log messages are kept in `messages`."""

    def __init__(self, path):
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)

        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self._dir = extract(str(path), unzipdir=tempfile.mkdtemp(prefix="hamr_test_states_"))
        self.messages: list[tuple[int, str, str]] = []

        def logger(env, name, status, category, message):
            # our FMUs pass the finished text as the format string, '%' doubled
            self.messages.append((status, category.decode(), message.decode().replace("%%", "%")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        # without fmpy's logger proxy, which keeps one Python logger for the whole process (the
        # master's, in the tests that run it) and would send the master's messages here
        self._callbacks = cb
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="states")
        self.fmu.instantiate(callbacks=cb)

    def call(self, function: str, *args, **kwargs) -> int:
        """The FMI status of fmpy's wrapper of `function` (which raises on fmi2Error)."""
        try:
            getattr(self.fmu, function)(*args, **kwargs)
        except FMICallException as e:
            return e.status
        return OK

    def vr(self, name: str) -> int:
        return self.vars[name].valueReference

    def names(self, causality: str, type_: str = "Real") -> list[str]:
        return [v.name for v in self.md.modelVariables if v.causality == causality and v.type == type_]

    def initialize(self, parameters: dict | None = None):
        self.fmu.setupExperiment(startTime=0.0)
        for name, value in (parameters or {}).items():
            setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger}[self.vars[name].type]
            setter([self.vr(name)], [value])
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def close(self):
        self.fmu.freeInstance()
        shutil.rmtree(self._dir, ignore_errors=True)

    def error_log(self) -> str:
        """The error messages logged so far, one a line."""
        return "\n".join(m for status, category, m in self.messages if status == ERROR and category == "logStatusError")


@pytest.fixture
def open_fmu(built_fmus):
    opened = []

    def open_(name: str) -> Instance:
        opened.append(Instance(built_fmus[name]))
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
    fmu.fmu.setupExperiment(startTime=0.0)
    fmu.fmu.enterInitializationMode()
    return fmu


# (state reached by, call, arguments, what the message must say). The legal states of each call
# are the standard's: e.g. fmi2DoStep only in step mode, fmi2SetupExperiment only right after
# fmi2Instantiate, fmi2Get* not before initialisation mode.
ILLEGAL_ORDERS = [
    ("instantiated", lambda f: f, "doStep", dict(currentCommunicationPoint=0.0, communicationStepSize=STEP),
     ["fmi2DoStep", "instantiated"]),
    ("initialization", _in_initialization_mode, "doStep",
     dict(currentCommunicationPoint=0.0, communicationStepSize=STEP), ["fmi2DoStep", "initialization mode"]),
    ("instantiated", lambda f: f, "exitInitializationMode", {}, ["fmi2ExitInitializationMode", "instantiated"]),
    ("initialization", _in_initialization_mode, "enterInitializationMode", {},
     ["fmi2EnterInitializationMode", "initialization mode"]),
    ("initialization", _in_initialization_mode, "setupExperiment", dict(startTime=0.0),
     ["fmi2SetupExperiment", "initialization mode"]),
    ("step", _in_step_mode, "setupExperiment", dict(startTime=0.0), ["fmi2SetupExperiment", "step mode"]),
    ("step", _in_step_mode, "enterInitializationMode", {}, ["fmi2EnterInitializationMode", "step mode"]),
    ("instantiated", lambda f: f, "terminate", {}, ["fmi2Terminate", "instantiated"]),
    ("initialization", _in_initialization_mode, "terminate", {}, ["fmi2Terminate", "initialization mode"]),
    ("terminated", _terminated, "doStep", dict(currentCommunicationPoint=0.0, communicationStepSize=STEP),
     ["fmi2DoStep", "terminated"]),
    ("terminated", _terminated, "terminate", {}, ["fmi2Terminate", "terminated"]),
    ("step", _in_step_mode, "cancelStep", {}, ["fmi2CancelStep", "fmi2Pending"]),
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
    assert fmu.call("getReal", [fmu.vr("u_act[1]")]) == ERROR
    assert "fmi2GetReal is not allowed in state instantiated" in fmu.error_log()


@pytest.mark.parametrize("reach", [lambda f: f, _in_initialization_mode, _in_step_mode],
                         ids=["instantiated", "initialization", "step"])
def test_outputs_are_never_settable(open_fmu, reach):
    fmu = reach(open_fmu("piezo_lumped"))
    assert fmu.call("setReal", [fmu.vr("u_act[1]")], [1.0]) == ERROR
    assert "Real variable" in fmu.error_log() and "calculated (an output or local)" in fmu.error_log()


def test_fixed_parameters_are_settable_until_initialization_ends(open_fmu):
    fmu = open_fmu("piezo_lumped")
    parameters = [v for v in fmu.md.modelVariables if v.causality == "parameter"]
    assert parameters and all(v.variability == "fixed" for v in parameters)  # C among them
    assert fmu.call("setReal", [fmu.vr("C")], [20.0]) == OK  # instantiated
    fmu.fmu.setupExperiment(startTime=0.0)
    fmu.fmu.enterInitializationMode()
    assert fmu.call("setReal", [fmu.vr("C")], [21.0]) == OK  # initialization mode
    fmu.fmu.exitInitializationMode()
    assert fmu.fmu.getReal([fmu.vr("C")]) == [21.0]
    assert fmu.call("setReal", [fmu.vr("C")], [22.0]) == ERROR  # step mode
    assert "is a fixed parameter, which cannot be set in state step mode" in fmu.error_log()


def test_fixed_integer_and_string_parameters_are_refused_in_step_mode(open_fmu):
    circuit = _in_step_mode(open_fmu("piezo_lumped"))
    assert circuit.call("setInteger", [circuit.vr("input_hold")], [0]) == ERROR
    assert "Integer variable" in circuit.error_log() and "fixed parameter" in circuit.error_log()
    controller = _in_step_mode(open_fmu("controller"))
    assert controller.call("setString", [controller.vr("plan_file")], ["other.csv"]) == ERROR
    assert "String variable" in controller.error_log() and "fixed parameter" in controller.error_log()


def test_inputs_are_settable_in_every_state_that_allows_setting(open_fmu):
    fmu = open_fmu("piezo_lumped")
    u_sig = fmu.vr("u_sig[1]")
    assert fmu.call("setReal", [u_sig], [100.0]) == OK
    _in_initialization_mode(fmu)
    assert fmu.call("setReal", [u_sig], [110.0]) == OK
    fmu.fmu.exitInitializationMode()
    assert fmu.call("setReal", [u_sig], [120.0]) == OK
    assert fmu.call("setRealInputDerivatives", [u_sig], [1], [5.0]) == OK
    assert fmu.fmu.getReal([u_sig]) == [120.0]
    assert fmu.error_log() == ""


def test_a_refused_batch_changes_nothing(open_fmu):
    fmu = _in_initialization_mode(open_fmu("piezo_lumped"))
    u_sig, output = fmu.vr("u_sig[1]"), fmu.vr("u_act[1]")
    before = fmu.fmu.getReal([u_sig])
    assert fmu.call("setReal", [u_sig, output], [1.0, 2.0]) == ERROR
    assert fmu.fmu.getReal([u_sig]) == before


def test_booleans_out_of_range_references_and_derivatives_of_parameters_are_refused(open_fmu):
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    assert fmu.call("setBoolean", [0], [True]) == ERROR
    assert "no Boolean variables" in fmu.error_log()
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    assert fmu.call("getReal", [10_000]) == ERROR
    assert "value reference 10000 is out of range" in fmu.error_log()
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    assert fmu.call("setRealInputDerivatives", [fmu.vr("C")], [1], [1.0]) == ERROR
    assert "input derivative" in fmu.error_log()


def test_after_an_error_only_getters_reset_and_free_are_allowed(open_fmu):
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    out = fmu.vr("u_act[1]")
    value = fmu.fmu.getReal([out])
    assert fmu.call("setReal", [out], [1.0]) == ERROR  # puts the instance into the error state
    assert fmu.call("doStep", currentCommunicationPoint=0.0, communicationStepSize=STEP) == ERROR
    assert "fmi2DoStep is not allowed in state error" in fmu.error_log()
    assert fmu.call("setReal", [fmu.vr("u_sig[1]")], [1.0]) == ERROR
    assert fmu.call("terminate") == ERROR
    assert fmu.fmu.getReal([out]) == value  # getters still answer, for diagnosis
    assert fmu.call("reset") == OK
    fmu.initialize()
    assert fmu.call("doStep", currentCommunicationPoint=0.0, communicationStepSize=STEP) == OK


def test_getters_answer_after_terminate(open_fmu):
    fmu = _in_step_mode(open_fmu("piezo_lumped"))
    fmu.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=STEP)
    value = fmu.fmu.getReal([fmu.vr("u_act[1]")])
    fmu.fmu.terminate()
    assert fmu.fmu.getReal([fmu.vr("u_act[1]")]) == value
    assert fmu.fmu.getRealStatus(kind=2) == pytest.approx(STEP)  # fmi2LastSuccessfulTime


def test_initial_outputs_are_computed_in_initialization_mode(open_fmu):
    """FMI 2.0: the initial unknowns (here the outputs) can be read in initialisation mode and
    follow what was set there. The lumped circuit starts at rest, where C carries no current and
    u_act divides u_sig between Rs and R: u_act = u_sig R / (R + Rs)."""
    fmu = _in_initialization_mode(open_fmu("piezo_lumped"))
    r_ohm = fmu.fmu.getReal([fmu.vr("R")])[0] * 1e6  # R is in MOhm, Rs in Ohm
    rs_ohm = fmu.fmu.getReal([fmu.vr("Rs")])[0]
    u_sig = float(fmu.vars["u_sig[1]"].start)
    assert fmu.fmu.getReal([fmu.vr("u_act[1]")])[0] == pytest.approx(u_sig * r_ohm / (r_ohm + rs_ohm), rel=1e-12)
    fmu.fmu.setReal([fmu.vr("u_sig[1]")], [200.0])
    assert fmu.fmu.getReal([fmu.vr("u_act[1]")])[0] == pytest.approx(200.0 * r_ohm / (r_ohm + rs_ohm), rel=1e-12)
    fmu.fmu.exitInitializationMode()
    assert fmu.fmu.getReal([fmu.vr("u_act[1]")])[0] == pytest.approx(200.0 * r_ohm / (r_ohm + rs_ohm), rel=1e-12)
    assert fmu.error_log() == ""


# ------------------------------------------------------------------ reset and a second run

# a value for the second run that differs from the start value and is legal
PERTURBED_INTEGER = {"input_hold": lambda start: 0, "seed": lambda start: start + 6, "substeps": lambda start: start + 1}


def _run(fmu: Instance, steps: int, parameters: dict, phase: float) -> np.ndarray:
    """Initialise with `parameters`, drive every Real input around its start value, and return the
    outputs after each step (and at initialisation)."""
    fmu.initialize(parameters)
    inputs = fmu.names("input")
    starts = np.array([float(fmu.vars[n].start) for n in inputs])
    outputs = [fmu.vr(n) for n in fmu.names("output")]
    rows = [fmu.fmu.getReal(outputs)]
    for k in range(steps):
        t = k * STEP
        drive = starts + 0.02 * (1 + np.abs(starts)) * math.sin(2 * math.pi * 30 * t + phase)
        fmu.fmu.setReal([fmu.vr(n) for n in inputs], list(drive))
        fmu.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
        rows.append(fmu.fmu.getReal(outputs))
    return np.array(rows)


@pytest.mark.parametrize("name", list(DEFINITIONS))
def test_a_run_after_reset_equals_the_first(open_fmu, name):
    """Run, terminate, reset; run with other parameters and inputs, reset mid-run; run as the
    first time: the outputs must be bit for bit the first run's, so reset restores every real,
    integer and string, the model's states and the previous inputs (the first-order hold)."""
    fmu = open_fmu(name)
    first = _run(fmu, 50, {}, phase=0.0)  # 20 ms: past the mocap latency
    fmu.fmu.terminate()
    assert fmu.call("reset") == OK
    other = {n: float(fmu.vars[n].start) * 1.01 for n in fmu.names("parameter")}
    other |= {n: PERTURBED_INTEGER[n](int(fmu.vars[n].start)) for n in fmu.names("parameter", "Integer")}
    second = _run(fmu, 45, other, phase=1.0)
    assert not np.array_equal(second, first[:46])  # the second run really was different
    assert fmu.call("reset") == OK  # in step mode
    again = _run(fmu, 50, {}, phase=0.0)
    np.testing.assert_array_equal(again, first)
    assert fmu.error_log() == ""
