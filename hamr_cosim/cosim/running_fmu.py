"""One running FMU behind one small interface: FMI 2.0 or 3.0, Co-Simulation or Model Exchange
(integrated over each communication step by SUNDIALS CVODE, fmpy's wrapper).

The master only needs: set the parameters, initialise, set inputs / get outputs (batched by value
reference and type, each type through its own fmi2/fmi3 call: `fmitypes`), step from t by h,
terminate. fmpy raises on every FMI status worse than
warning; the FMU's own log messages are kept so a failure can quote them.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import tempfile
import time as wallclock
from ctypes import byref, c_double, c_uint32
from pathlib import Path

import numpy as np
from fmpy import extract

from hamr_cosim.fmitypes import EXACT_IN_DOUBLE, FLOAT, STRING, fmi_type
from hamr_cosim.paths import BUILD_DIR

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


# Unpacked FMUs, shared by the trials: build/fmu-cache/<sha256 of the .fmu>/, so a trial does not
# unzip its FMUs (~5 ms each) and delete them again.  An entry is unpacked into a temporary
# folder beside it and renamed into place whole, so any number of processes may fill and use the
# cache at once: a folder under its final name is always complete, and of two that unpack the same
# FMU the second's rename fails and it uses the first's.  When a new entry is made, those unused
# for CACHE_DAYS are removed, and the least recently used beyond CACHE_ENTRIES (every rebuilt FMU
# is a new entry: the tests build theirs per session), but none used in the last hour (a process
# may be about to load it; one loaded keeps its mapping).  One process never loads one entry twice
# at the same time (the two instances would share the library's globals, dlopen returning the
# same handle): a second instance of the same FMU, open at once, gets a private copy in the
# trial's work folder.
FMU_CACHE = BUILD_DIR / "fmu-cache"
CACHE_DAYS = 7
CACHE_ENTRIES = 64
_LOADED: set[Path] = set()  # cache entries an open instance in this process uses


def _cache_root() -> Path | None:
    for root in (FMU_CACHE, Path(tempfile.gettempdir()) / "hamr_fmu_cache"):  # a read-only install: /tmp
        try:
            root.mkdir(parents=True, exist_ok=True)
            if os.access(root, os.W_OK):
                return root
        except OSError:
            pass
    return None


def _prune(root: Path, keep: Path) -> None:
    now = wallclock.time()
    used = []
    for entry in root.iterdir():
        try:
            used.append((entry.stat().st_mtime, entry))
        except OSError:  # removed meanwhile by another process
            pass
    used.sort(reverse=True)  # the most recently used first
    for rank, (mtime, entry) in enumerate(used):
        stale = mtime < now - CACHE_DAYS * 86400 or (rank >= CACHE_ENTRIES and mtime < now - 3600)
        if entry != keep and stale:
            shutil.rmtree(entry, ignore_errors=True)


# an FMU file's content digest by its identity on disk (path, size, modification time, inode): a
# trial's worker, forked from the process that loaded the system, finds it there instead of
# hashing the file again (1.5 ms for the mechanics FMU); a rewritten file has another identity
_DIGESTS: dict[tuple, str] = {}


def content_digest(path: Path) -> str:
    """The first 32 hex digits of the SHA-256 of the file at `path`."""
    st = os.stat(path)
    key = (str(Path(path).resolve()), st.st_size, st.st_mtime_ns, st.st_ino, st.st_dev)
    digest = _DIGESTS.get(key)
    if digest is None:
        digest = _DIGESTS[key] = hashlib.sha256(Path(path).read_bytes()).hexdigest()[:32]
    return digest


def unpacked(path: Path) -> Path | None:
    """The cache's folder of the FMU at `path` (unpacked now if it is new), or None without a
    writable cache."""
    root = _cache_root()
    if root is None:
        return None
    digest = content_digest(path)
    entry = root / digest
    if not entry.is_dir():
        tmp = Path(tempfile.mkdtemp(prefix=f".{digest}-", dir=root))
        try:
            extract(str(path), unzipdir=str(tmp))
            os.rename(tmp, entry)  # whole, or not at all (an existing entry: another process's, complete)
        except OSError:
            if not entry.is_dir():
                raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        _prune(root, entry)
    try:
        os.utime(entry)  # in use: kept by the pruning
    except OSError:
        pass
    return entry


# fmpy builds each FMU object's table of C prototypes (argument and result types of every fmi*
# function) from the Python signatures, with `inspect`, for every instance: ~1.5 ms per FMU, a
# third of opening a trial's FMUs.  The table depends on the class only, so it is made once per
# class, by fmpy's own code run on a stand-in library, when the class is first asked for (the
# system asks when it reads its FMUs, so a trial's forked worker finds it made), and kept on the
# class; every instance then only looks its functions up in its own library.


class _StandInLibrary:
    """What fmpy's `_loadFunctions` needs of a library: an object per function to annotate."""

    def __getattr__(self, name: str):
        function = type("StandInFunction", (), {})()
        self.__dict__[name] = function
        return function


def _prototype_table(fmpy_base: type) -> list[tuple]:
    """(name, argnames, argtypes, restype) of every fmi* function of an fmpy FMU class."""
    stand_in = object.__new__(fmpy_base)
    stand_in.dll, stand_in._functions, stand_in.modelIdentifier = _StandInLibrary(), {}, ""
    fmpy_base._loadFunctions(stand_in)
    return [(name, f.argnames, f.argtypes, f.restype) for name, f in stand_in._functions.items()]


def _with_cached_prototypes(fmpy_base: type) -> type:
    """`fmpy_base` with its prototype table made once, now."""

    def _loadFunctions(self) -> None:
        for name, argnames, argtypes, restype in self.prototypes:
            function = getattr(self.dll, name)
            function.argnames, function.argtypes, function.restype = argnames, argtypes, restype
            self._functions[name] = function

    return type(fmpy_base.__name__, (fmpy_base,), {"_loadFunctions": _loadFunctions, "__module__": __name__,
                                                    "prototypes": _prototype_table(fmpy_base)})


_FMPY_CLASSES: dict[str, type] = {}
FMPY_CLASS_NAMES = {(2, "cs"): "FMU2Slave", (3, "cs"): "FMU3Slave", (2, "me"): "FMU2Model", (3, "me"): "FMU3Model"}


def fmpy_class(name: str) -> type:
    """fmpy's FMU2Slave, FMU2Model, FMU3Slave or FMU3Model, with cached prototypes."""
    if name not in _FMPY_CLASSES:
        import fmpy.fmi2
        import fmpy.fmi3

        base = getattr(fmpy.fmi2 if name.startswith("FMU2") else fmpy.fmi3, name)
        _FMPY_CLASSES[name] = _with_cached_prototypes(base)
    return _FMPY_CLASSES[name]


def prepare(path: Path, fmi_major: int, interface: str) -> None:
    """What opening the FMU will need and is the same for every trial, made once in this process
    (and so in every trial's worker forked from it): the file's digest and its unpacked folder
    in the cache, and the fmpy class's prototype table."""
    unpacked(path)
    fmpy_class(FMPY_CLASS_NAMES[(fmi_major, interface)])


class RunningFMU:
    """Base: extraction and the common calls. Subclasses fill the FMI-version specifics."""

    INTERFACE = "cs"  # "me": the Model Exchange classes

    def __init__(self, path: Path, md, instance_name: str, workdir: Path):
        self.path, self.md, self.name = path, md, instance_name
        self.log = _LogSink()
        self.major = int(str(md.fmiVersion).split(".")[0])
        entry = unpacked(path)
        self.shared = entry is not None and entry not in _LOADED
        if self.shared:
            _LOADED.add(entry)
            self.unzipdir = entry
        else:
            self.unzipdir = Path(extract(str(path), unzipdir=str(workdir / instance_name)))
        self.fmu = None

    def _new_fmu(self):
        """fmpy's object of this FMU's version and interface (its library loaded)."""
        md = self.md
        interface = md.coSimulation if self.INTERFACE == "cs" else md.modelExchange
        return fmpy_class(FMPY_CLASS_NAMES[(self.major, self.INTERFACE)])(
            guid=md.guid if self.major == 2 else md.instantiationToken, unzipDirectory=str(self.unzipdir),
            modelIdentifier=interface.modelIdentifier, instanceName=self.name)

    # parameters: list of (valueReference, type, value) in the FMU's own units; an FMI 3 array's
    # value is the list of its elements (row-major)
    def set_start_values(self, values) -> None:
        for vr, typ, value in values:
            elements = value if isinstance(value, (list, tuple)) else [value]
            t = fmi_type(self.major, typ)
            if t.kind == STRING:
                buf = (t.ctype * len(elements))(*[str(v).encode("utf-8") for v in elements])
            else:
                buf = (t.ctype * len(elements))(*[t.ctype(v).value if t.kind != FLOAT else float(v) for v in elements])
            call, args = self._fmi_call("Set", t, (c_uint32 * 1)(vr), 1, buf, len(elements))
            call(*args)

    def _fmi_call(self, operation: str, t, vr, n_vr, buf, n_values):
        """fmpy's status-checked fmi2/fmi3 Get or Set call of type t, with its arguments (FMI 3
        also passes the number of values: arrays)."""
        call = getattr(self.fmu, f"fmi{self.major}{operation}{t.call}")
        return call, ((self.fmu.component, vr, n_vr, buf) if self.major == 2 else (self.fmu.component, vr, n_vr, buf, n_values))

    # Fast exchange: value-reference and value buffers built once, so a communication point costs
    # one FMI call per type and direction instead of fmpy's per-call array building. A port is
    # (valueReference, type, element index, array size): the values are a float64 vector with one
    # entry per port, and an FMI 3 array is moved whole (every element of an input array is a port:
    # the system checks it).
    def bind_io(self, in_ports: list[tuple], out_ports: list[tuple]) -> None:
        self._n_in, self._n_out = len(in_ports), len(out_ports)
        self.in_values = np.zeros(self._n_in)
        self.out_values = np.zeros(self._n_out)
        self._in_groups = self._groups(in_ports, "Set")
        self._out_groups = self._groups(out_ports, "Get")
        # the common case, scalar Real/Float64 ports only: the values vector is the C buffer itself
        if len(self._in_groups) == 1 and self._in_groups[0].direct:
            self.in_values = self._in_groups[0].values[: self._n_in]
        if len(self._out_groups) == 1 and self._out_groups[0].direct:
            self.out_values = self._out_groups[0].values[: self._n_out]
        for groups in (self._in_groups, self._out_groups):
            for g in groups:
                g.direct = g.direct and len(groups) == 1

    def _groups(self, ports, operation: str) -> list["_TypedBuffer"]:
        by_type: dict[str, list[int]] = {}
        for pos, (_, typ, _, _) in enumerate(ports):
            by_type.setdefault(typ, []).append(pos)
        groups = []
        for typ, positions in by_type.items():
            g = _TypedBuffer(fmi_type(self.major, typ), [ports[p] for p in positions], positions)
            g.call, g.args = self._fmi_call(operation, g.type, g.vr, g.n_vr, g.buf, g.n_values)
            groups.append(g)
        return groups

    def push_inputs(self) -> None:
        """Send `in_values` (already filled) to the bound inputs."""
        for g in self._in_groups:
            if not g.direct:
                g.values[g.slots] = self.in_values[g.positions]
            g.call(*g.args)

    def pull_outputs(self) -> np.ndarray:
        """Read the bound outputs into `out_values` (a view: copy it out before the next read)."""
        for g in self._out_groups:
            g.call(*g.args)
            if g.wide:
                self._check_exact(g)
            if not g.direct:
                self.out_values[g.positions] = g.values[g.slots]
        return self.out_values

    def _check_exact(self, g) -> None:
        got = g.values[g.slots]
        beyond = np.flatnonzero(np.abs(got.astype(float)) > EXACT_IN_DOUBLE)
        if len(beyond):
            vr = g.vrs[int(beyond[0])]
            name = next(v.name for v in self.md.modelVariables if v.valueReference == vr)
            raise RuntimeError(f"the {g.type.name} output '{name}' is {got[beyond[0]]}, beyond 2**53: the master "
                               "exchanges and records integers exactly only up to 2**53")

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
        if self.shared:
            _LOADED.discard(self.unzipdir)
        else:
            shutil.rmtree(self.unzipdir, ignore_errors=True)


class _TypedBuffer:
    """The ports of one FMI type: their distinct value references and a C buffer of all their
    elements; `slots` are the buffer entries of the ports at `positions` of the values vector."""

    def __init__(self, t, ports, positions):
        self.type = t
        vrs, offsets = [], {}
        n = 0
        for vr, _, _, size in ports:
            if vr not in offsets:
                offsets[vr] = n
                vrs.append(vr)
                n += size
        self.vr = (c_uint32 * max(len(vrs), 1))(*vrs)
        self.n_vr, self.n_values = len(vrs), n
        self.buf = (t.ctype * max(n, 1))()
        self.values = np.ctypeslib.as_array(self.buf)
        self.slots = np.array([offsets[vr] + index for vr, _, index, _ in ports], dtype=int)
        self.positions = np.array(positions, dtype=int)
        self.vrs = [vr for vr, _, _, _ in ports]
        self.wide = t.kind != FLOAT and t.hi > 2**53
        identity = np.arange(len(ports))
        self.direct = (t.ctype is c_double and len(ports) == n and np.array_equal(self.slots, identity)
                       and np.array_equal(self.positions, identity))  # the buffer is the values vector


class CoSim2(RunningFMU):
    _slope_vrs: list[int] | None = None  # the inputs whose derivatives the call's arrays are built for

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
        self.fmu = self._new_fmu()
        self.fmu.instantiate(callbacks=self._callbacks_into_log())  # its log into the failure message, not stdout
        self.fmu.setupExperiment(startTime=start_time)
        self.set_start_values(parameters)
        self.fmu.enterInitializationMode()
        self.set_start_values(inputs)
        self.fmu.exitInitializationMode()

    def set_real(self, vrs, values) -> None:
        self.fmu.setReal(vrs, values)

    def get_real(self, vrs) -> list[float]:
        return self.fmu.getReal(vrs)

    def set_input_derivatives(self, vrs, slopes) -> None:
        """First derivatives (per s) of Real inputs for the next step (canInterpolateInputs); the
        call's arrays are built once per list of inputs (the loop sends the same one every step)."""
        from ctypes import c_double, c_int, c_uint32

        if self._slope_vrs != vrs:
            n = len(vrs)
            self._slope_vrs, self._slope_n = list(vrs), n
            self._slope_vr, self._slope_order = (c_uint32 * max(n, 1))(*vrs), (c_int * max(n, 1))(*([1] * n))
            self._slope_buf = (c_double * max(n, 1))()
            self._slope_values = np.ctypeslib.as_array(self._slope_buf)[:n]
        self._slope_values[:] = slopes
        self.fmu.fmi2SetRealInputDerivatives(self.fmu.component, self._slope_vr, self._slope_n, self._slope_order,
                                             self._slope_buf)

    def step(self, t: float, h: float) -> None:
        self.fmu.fmi2DoStep(self.fmu.component, t, h, 1)  # fmpy's checked call, without its keyword layer


class CoSim3(RunningFMU):
    def instantiate(self, start_time: float, parameters, inputs) -> None:
        self.fmu = self._new_fmu()
        self.fmu.instantiate(logMessage=lambda env, status, cat, msg: self.log.add(status, msg))
        self.set_start_values(parameters)
        self.fmu.enterInitializationMode(startTime=start_time)
        self.set_start_values(inputs)
        self.fmu.exitInitializationMode()

    def set_real(self, vrs, values) -> None:
        self.fmu.setFloat64(vrs, values)

    def get_real(self, vrs) -> list[float]:
        return self.fmu.getFloat64(vrs)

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


class _ModelExchange:
    """A Model Exchange FMU (FMI 2.0 or 3.0) stepped like a CS FMU: the master integrates it with
    CVODE (BDF) between communication points, inputs held, with the FMU's events handled as the
    standard says (as fmpy's own `simulate_fmu` does):

    * **time events**: the next event time from the discrete-state update (FMI 2
      `newDiscreteStates`, FMI 3 `updateDiscreteStates`) ends an integration interval there, and
      the event is taken in event mode;
    * **state events** (CVODE's root finding on the event indicators) and **step events**
      (`completedIntegratorStep`): event mode, event iteration, back to continuous time;
    * **inputs**: continuous inputs are set in continuous-time mode, discrete ones in event mode
      (with an event iteration); CVODE is re-initialised only where the solution may jump — an event
      or an input that changed — and otherwise keeps its step size and history across
      communication points.

    The FMI versions differ only in the calls below `_discrete_update`; `ModelExchange2` and
    `ModelExchange3` fill them."""

    INTERFACE = "me"

    def __init__(self, path, md, instance_name, workdir, tolerance: float = 1e-6):
        super().__init__(path, md, instance_name, workdir)
        self.tolerance = tolerance
        self.solver = None
        self.next_event = math.inf
        self._restart = True  # the solution may jump: CVODE must start afresh at the next step

    def instantiate(self, start_time: float, parameters, inputs) -> None:
        super().instantiate(start_time, parameters, inputs)  # the version's CS sequence, on the ME model
        self._initialised(start_time)

    def _initialised(self, start_time: float) -> None:
        """After exitInitializationMode: the FMU is in event mode (FMI 2 and 3 alike)."""
        self._event_iteration()
        self.fmu.enterContinuousTimeMode()
        self.time = start_time

    def bind_io(self, in_ports: list[tuple], out_ports: list[tuple]) -> None:
        super().bind_io(in_ports, out_ports)
        variables = {v.valueReference: v for v in self.md.modelVariables}
        # FMI: only Real/Float variables can be continuous; the other types are discrete
        self._discrete_in = np.array([variables[vr].variability == "discrete" or fmi_type(self.major, typ).kind != FLOAT
                                      for vr, typ, _, _ in in_ports], bool)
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
            more, terminate, _, _, defined, next_time = self._discrete_update()
            if terminate:
                raise RuntimeError("the FMU asked to terminate the simulation")
            self.next_event = next_time if defined else math.inf
        self._restart = True

    def _make_solver(self, h: float):
        from fmpy.sundials import CVodeSolver

        fmu = self.fmu
        self.solver = CVodeSolver(
            nx=self.md.numberOfContinuousStates, nz=self.md.numberOfEventIndicators,
            get_x=fmu.getContinuousStates, set_x=fmu.setContinuousStates, get_dx=self._derivatives_call(),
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




class ModelExchange2(_ModelExchange, CoSim2):
    def _discrete_update(self):
        return self.fmu.newDiscreteStates()

    def _derivatives_call(self):
        return self.fmu.getDerivatives


class ModelExchange3(_ModelExchange, CoSim3):
    def _discrete_update(self):
        return self.fmu.updateDiscreteStates()

    def _derivatives_call(self):
        return self.fmu.getContinuousStateDerivatives


def open_fmu(path: Path, md, interface: str, instance_name: str, workdir: Path, tolerance: float = 1e-6) -> RunningFMU:
    major = int(str(md.fmiVersion).split(".")[0])
    if interface == "me":
        return (ModelExchange2 if major == 2 else ModelExchange3)(path, md, instance_name, workdir, tolerance)
    return (CoSim2 if major == 2 else CoSim3)(path, md, instance_name, workdir)
