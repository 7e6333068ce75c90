"""One running FMU behind one small interface: FMI 2.0 CS, FMI 3.0 CS, or FMI 2.0 Model Exchange
integrated over each communication step by SUNDIALS CVODE (fmpy's wrapper).

The master only needs: set the parameters, initialise, set inputs / get outputs (batched by value
reference, Real/Float64), step from t by h, terminate. fmpy raises on every FMI status worse than
warning; the FMU's own log messages are kept so a failure can quote them.
"""

from __future__ import annotations

import math
import shutil
from ctypes import byref
from pathlib import Path

import numpy as np
from fmpy import extract

STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]


class _LogSink:
    """Collects the FMU's log messages of status warning or worse (not printed: headless runs)."""

    def __init__(self):
        self.messages: list[str] = []

    def add(self, status: int, message: bytes | str) -> None:
        if status >= 1:
            text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
            label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
            self.messages.append(f"[{label}] {text}")
            del self.messages[:-20]


# fmpy's native logger proxy (it formats the variadic message) keeps one Python logger for the
# whole process, so the messages are routed to each FMU's sink by instance name (the role).
_SINKS: dict[str, _LogSink] = {}
_FMI2_LOGGER: list = []


def _dispatch_fmi2(env, instance_name: bytes, status: int, category: bytes, message: bytes) -> None:
    name = instance_name.decode("utf-8", "replace") if instance_name else ""
    sink = _SINKS.get(name)
    if sink is not None:
        sink.add(status, message)


class RunningFMU:
    """Base: extraction and the common calls. Subclasses fill the FMI-version specifics."""

    def __init__(self, path: Path, md, instance_name: str, workdir: Path):
        self.path, self.md, self.name = path, md, instance_name
        self.log = _LogSink()
        self.unzipdir = Path(extract(str(path), unzipdir=str(workdir / instance_name)))
        self.fmu = None

    # parameters: list of (valueReference, type, value) in the FMU's own units
    def set_start_values(self, values) -> None:
        for vr, typ, value in values:
            if typ in ("Real", "Float64"):
                self._set_real([vr], [float(value)])
            elif typ in ("Integer", "Int32", "Int64", "Enumeration"):
                self._set_int([vr], [int(value)])
            elif typ == "Boolean":
                self.fmu.setBoolean([vr], [bool(value)])
            elif typ == "String":
                self.fmu.setString([vr], [str(value)])

    # Fast exchange: value-reference and value buffers built once, so a communication point costs
    # one FMI call per direction instead of fmpy's per-call array building.
    def bind_io(self, in_vrs: list[int], out_vrs: list[int]) -> None:
        from ctypes import c_double, c_uint32

        self._n_in, self._n_out = len(in_vrs), len(out_vrs)
        self._in_vr = (c_uint32 * max(self._n_in, 1))(*in_vrs)
        self._out_vr = (c_uint32 * max(self._n_out, 1))(*out_vrs)
        self._in_buf = (c_double * max(self._n_in, 1))()
        self._out_buf = (c_double * max(self._n_out, 1))()
        self.in_values = np.ctypeslib.as_array(self._in_buf)[: self._n_in]
        self.out_values = np.ctypeslib.as_array(self._out_buf)[: self._n_out]

    def push_inputs(self) -> None:
        """Send `in_values` (already filled) to the bound inputs."""
        self._raw_set(self._in_vr, self._n_in, self._in_buf)

    def pull_outputs(self) -> np.ndarray:
        """Read the bound outputs into `out_values` (a view: copy it out before the next read)."""
        self._raw_get(self._out_vr, self._n_out, self._out_buf)
        return self.out_values

    def close(self) -> None:
        if self.fmu is not None:
            try:
                self.fmu.terminate()
            except Exception:  # noqa: BLE001 - a failed FMU may refuse terminate; free it anyway
                pass
            try:
                self.fmu.freeInstance()
            except Exception:  # noqa: BLE001
                pass
            self.fmu = None
        shutil.rmtree(self.unzipdir, ignore_errors=True)


class CoSim2(RunningFMU):
    def _callbacks_into_log(self):
        """FMI 2.0 callbacks whose logger files the FMU's messages into `self.log` (quoted in a
        failure's message), for both interfaces; kept alive while the FMU runs."""
        from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
        from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE
        from fmpy import calloc, free

        cb = fmi2CallbackFunctions()
        _SINKS[self.name] = self.log
        cb.logger = _FMI2_LOGGER[0] if _FMI2_LOGGER else fmi2CallbackLoggerTYPE(_dispatch_fmi2)
        _FMI2_LOGGER[:] = [cb.logger]
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(byref(cb))
        except Exception:  # noqa: BLE001 - without the proxy, messages arrive unformatted
            pass
        self._callbacks = cb
        return cb

    def instantiate(self, start_time: float, parameters, inputs) -> None:
        from fmpy.fmi2 import FMU2Slave

        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=str(self.unzipdir),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=self.name)
        self.fmu.instantiate(callbacks=self._callbacks_into_log())
        self.fmu.setupExperiment(startTime=start_time)
        self.set_start_values(parameters)
        self.fmu.enterInitializationMode()
        self.set_start_values(inputs)
        self.fmu.exitInitializationMode()

    def _set_real(self, vrs, values):
        self.fmu.setReal(vrs, values)

    def _set_int(self, vrs, values):
        self.fmu.setInteger(vrs, values)

    def set_real(self, vrs, values) -> None:
        self.fmu.setReal(vrs, values)

    def get_real(self, vrs) -> list[float]:
        return self.fmu.getReal(vrs)

    def _raw_set(self, vr, n, buf) -> None:
        self.fmu.fmi2SetReal(self.fmu.component, vr, n, buf)

    def set_input_derivatives(self, vrs, slopes) -> None:
        """First derivatives (per s) of Real inputs for the next step (canInterpolateInputs); the
        call's arrays are built once per list of inputs (the loop sends the same one every step)."""
        from ctypes import c_double, c_int, c_uint32

        if getattr(self, "_slope_vrs", None) != vrs:
            n = len(vrs)
            self._slope_vrs, self._slope_n = list(vrs), n
            self._slope_vr, self._slope_order = (c_uint32 * max(n, 1))(*vrs), (c_int * max(n, 1))(*([1] * n))
            self._slope_buf = (c_double * max(n, 1))()
            self._slope_values = np.ctypeslib.as_array(self._slope_buf)[:n]
        self._slope_values[:] = slopes
        self.fmu.fmi2SetRealInputDerivatives(self.fmu.component, self._slope_vr, self._slope_n, self._slope_order,
                                             self._slope_buf)

    def _raw_get(self, vr, n, buf) -> None:
        self.fmu.fmi2GetReal(self.fmu.component, vr, n, buf)

    def step(self, t: float, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)


class CoSim3(RunningFMU):
    def instantiate(self, start_time: float, parameters, inputs) -> None:
        from fmpy.fmi3 import FMU3Slave

        self.fmu = FMU3Slave(guid=self.md.instantiationToken, unzipDirectory=str(self.unzipdir),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=self.name)
        self.fmu.instantiate(logMessage=lambda env, status, cat, msg: self.log.add(status, msg))
        self.set_start_values(parameters)
        self.fmu.enterInitializationMode(startTime=start_time)
        self.set_start_values(inputs)
        self.fmu.exitInitializationMode()

    def _set_real(self, vrs, values):
        self.fmu.setFloat64(vrs, values)

    def _set_int(self, vrs, values):
        self.fmu.setInt32(vrs, values)

    def set_real(self, vrs, values) -> None:
        self.fmu.setFloat64(vrs, values)

    def get_real(self, vrs) -> list[float]:
        return self.fmu.getFloat64(vrs)

    def _raw_set(self, vr, n, buf) -> None:
        self.fmu.fmi3SetFloat64(self.fmu.component, vr, n, buf, n)

    def _raw_get(self, vr, n, buf) -> None:
        self.fmu.fmi3GetFloat64(self.fmu.component, vr, n, buf, n)

    def step(self, t: float, h: float) -> None:
        _, terminate, early, last = self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        if terminate:
            raise RuntimeError(f"the FMU asked to terminate the simulation at t = {last:g} s")
        if early:
            raise RuntimeError(f"the FMU returned early from doStep at t = {last:g} s")


class _HeldInputs:
    """CVODE's root function re-applies inputs; ours are held constant over a communication step."""

    def apply(self, *args, **kwargs):
        return None


class ModelExchange2(CoSim2):
    """An FMI 2.0 ME FMU stepped like a CS FMU: the master integrates it with CVODE (BDF) between
    communication points, inputs held, with the FMU's events handled as FMI 2.0 says (as fmpy's own
    `simulate_fmu` does):

    * **time events**: the next event time from `newDiscreteStates` ends an integration interval
      there, and the event is taken in event mode;
    * **state events** (CVODE's root finding on the event indicators) and **step events**
      (`completedIntegratorStep`): event mode, event iteration, back to continuous time;
    * **inputs**: continuous inputs are set in continuous-time mode, discrete ones in event mode
      (with an event iteration); CVODE is re-initialised only where the solution may jump — an event
      or an input that changed — and otherwise keeps its step size and history across
      communication points."""

    def __init__(self, path, md, instance_name, workdir, tolerance: float = 1e-6):
        super().__init__(path, md, instance_name, workdir)
        self.tolerance = tolerance
        self.solver = None
        self.next_event = math.inf
        self._restart = True  # the solution may jump: CVODE must start afresh at the next step

    def instantiate(self, start_time: float, parameters, inputs) -> None:
        from fmpy.fmi2 import FMU2Model

        self.fmu = FMU2Model(guid=self.md.guid, unzipDirectory=str(self.unzipdir),
                             modelIdentifier=self.md.modelExchange.modelIdentifier, instanceName=self.name)
        self.fmu.instantiate(callbacks=self._callbacks_into_log())  # its log into the failure message, not stdout
        self.fmu.setupExperiment(startTime=start_time)
        self.set_start_values(parameters)
        self.fmu.enterInitializationMode()
        self.set_start_values(inputs)
        self.fmu.exitInitializationMode()
        self._event_iteration()
        self.fmu.enterContinuousTimeMode()
        self.time = start_time

    def bind_io(self, in_vrs: list[int], out_vrs: list[int]) -> None:
        super().bind_io(in_vrs, out_vrs)
        variability = {v.valueReference: v.variability for v in self.md.modelVariables}
        self._discrete_in = np.array([variability.get(vr) == "discrete" for vr in in_vrs], bool)
        self._pushed = None

    def push_inputs(self) -> None:
        values = self.in_values
        if self._pushed is not None and np.array_equal(values, self._pushed):
            return  # nothing changed: no call, no restart
        changed = np.ones(len(values), bool) if self._pushed is None else values != self._pushed
        if (changed & self._discrete_in).any():  # FMI 2: discrete inputs only in event mode
            self.fmu.enterEventMode()
            super().push_inputs()
            self._event_iteration()
            self.fmu.enterContinuousTimeMode()
        else:
            super().push_inputs()
        self._pushed = values.copy()
        self._restart = True

    def set_input_derivatives(self, vrs, slopes) -> None:
        pass  # ME has no input derivatives: the master's system holds such inputs (and says so)

    def _event_iteration(self):
        more = True
        while more:
            more, terminate, _, _, defined, next_time = self.fmu.newDiscreteStates()
            if terminate:
                raise RuntimeError("the FMU asked to terminate the simulation")
            self.next_event = next_time if defined else math.inf
        self._restart = True

    def _make_solver(self, h: float):
        from fmpy.sundials import CVodeSolver

        fmu = self.fmu
        self.solver = CVodeSolver(
            nx=self.md.numberOfContinuousStates, nz=self.md.numberOfEventIndicators,
            get_x=fmu.getContinuousStates, set_x=fmu.setContinuousStates, get_dx=fmu.getDerivatives,
            get_z=fmu.getEventIndicators, get_nominals=fmu.getNominalsOfContinuousStates,
            set_time=fmu.setTime, input=_HeldInputs(), startTime=self.time, maxStep=h,
            relativeTolerance=self.tolerance, maxNumSteps=100000,
        )

    def _event(self) -> None:
        self.fmu.enterEventMode()
        self._event_iteration()
        self.fmu.enterContinuousTimeMode()

    def step(self, t: float, h: float) -> None:
        if self.solver is None:
            self._make_solver(h)
            self._restart = False
        t_end = t + h
        eps = 1e-12 * max(1.0, abs(t_end))
        time = t
        while time < t_end - eps:
            if self.next_event <= time + eps:  # a time event due now
                self._event()
                continue
            if self._restart:
                self.solver.reset(time)
                self._restart = False
            target = min(t_end, self.next_event)
            state_event, roots, time = self.solver.step(time, target)
            self.fmu.setTime(time)
            step_event, terminate = self.fmu.completedIntegratorStep()
            if terminate:
                raise RuntimeError(f"the FMU asked to terminate the simulation at t = {time:g} s")
            time_event = abs(time - self.next_event) <= eps
            if state_event or step_event or time_event:
                self._event()
        if self.next_event <= t_end + eps:  # an event at the communication point itself
            self._event()
        self.time = t_end


def open_fmu(path: Path, md, interface: str, instance_name: str, workdir: Path, tolerance: float = 1e-6) -> RunningFMU:
    major = int(str(md.fmiVersion).split(".")[0])
    if interface == "me":
        return ModelExchange2(path, md, instance_name, workdir, tolerance)
    return (CoSim2 if major == 2 else CoSim3)(path, md, instance_name, workdir)


def finite(values) -> bool:
    return bool(np.all(np.isfinite(values)))
