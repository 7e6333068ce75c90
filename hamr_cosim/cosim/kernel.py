"""The loop's step in C (kernel.c): exchange, finiteness check, the recorded row and the doSteps
of one master step, for a system of FMI 2.0 and 3.0 Co-Simulation FMUs with Real / Float64 ports
only (an FMI 3 array moved whole).

`Kernel.for_slots` binds the loop's slots (their FMUs' functions, value references, buffers and
index arrays) once; it returns None where the kernel does not apply (another FMI version or
interface, a non-Real port, an FMI 3 array not moved whole, no C compiler), and the Python loop runs the step instead, the same
algorithm.  The library is compiled at first use into build/kernel/ (gcc -O2, a second), named by
the hash of its source, so a changed kernel.c is rebuilt and two processes never share a
half-written file.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from ctypes import POINTER, Structure, c_double, c_int, c_long, c_longlong, c_ubyte, c_uint, c_void_p
from pathlib import Path

import numpy as np

from hamr_cosim.paths import BUILD_DIR

SOURCE = Path(__file__).with_name("kernel.c")
CACHE = BUILD_DIR / "kernel"
CALLS = {2: {1: "fmi2GetReal", 2: "fmi2SetReal", 3: "fmi2SetRealInputDerivatives", 4: "fmi2DoStep"},
         3: {1: "fmi3GetFloat64", 2: "fmi3SetFloat64", 4: "fmi3DoStep"}}
NOT_FINITE = 5
TERMINATE, EARLY_RETURN = 6, 7  # FMI 3 doStep's terminateSimulation, earlyReturn
STATUS = {2: "discard", 3: "error", 4: "fatal", 5: "pending"}


class KSlot(Structure):
    _fields_ = [
        ("component", c_void_p), ("get_real", c_void_p), ("set_real", c_void_p), ("set_derivatives", c_void_p),
        ("do_step", c_void_p), ("ratio", c_long), ("number", c_long), ("step", c_double),
        ("n_in", c_long), ("in_vr", POINTER(c_uint)), ("src_idx", POINTER(c_long)), ("delayed", POINTER(c_ubyte)),
        ("factor", POINTER(c_double)), ("in_buf", POINTER(c_double)), ("any_delayed", c_long), ("unit_factor", c_long),
        ("n_out", c_long), ("out_offset", c_long), ("out_vr", POINTER(c_uint)), ("feedthrough", c_long),
        ("n_ext", c_long), ("ext_every_step", c_long), ("ext_pos", POINTER(c_long)), ("ext_ratio", POINTER(c_long)),
        ("ext_vr", POINTER(c_uint)), ("ext_order", POINTER(c_int)), ("ext_value", POINTER(c_double)),
        ("ext_time", POINTER(c_double)), ("ext_slope", POINTER(c_double)), ("step_wall", c_double),
        ("fmi", c_long), ("n_in_vr", c_long), ("n_out_vr", c_long), ("get_float64", c_void_p),
        ("set_float64", c_void_p), ("do_step3", c_void_p),
    ]


class KernelStruct(Structure):
    _fields_ = [
        ("n_slots", c_long), ("slots", POINTER(KSlot)), ("step_order", POINTER(c_long)),
        ("y", POINTER(c_double)), ("y_prev", POINTER(c_double)), ("n_y", c_long), ("any_delayed", c_long),
        ("n_rec", c_long), ("rec_idx", POINTER(c_long)), ("row", POINTER(c_double)), ("words", POINTER(c_longlong)),
        ("ring", POINTER(c_double)), ("ring_rows", c_long),
    ]


class KernelResult(Structure):
    _fields_ = [("slot", c_long), ("call", c_long), ("status", c_long), ("time", c_double)]


_LIBRARY: list = []


def _cache_dir() -> Path:
    """build/kernel/ in a checkout; a temporary folder where the package is installed read-only."""
    try:
        CACHE.mkdir(parents=True, exist_ok=True)
        return CACHE
    except OSError:
        return Path(tempfile.gettempdir()) / "hamr-cosim-kernel"


def _library():
    """The compiled kernel, or None without a C compiler (the Python loop then runs)."""
    if _LIBRARY:
        return _LIBRARY[0]
    source = SOURCE.read_bytes()
    name = f"kernel-{hashlib.sha256(source).hexdigest()[:16]}.so"
    lib = None
    try:
        cache = _cache_dir()
        path = cache / name
        if not path.exists():
            cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
            if cc is None:
                raise OSError("no C compiler")
            cache.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=cache) as tmp:
                partial = Path(tmp) / path.name
                # -ffp-contract=off: no fused multiply-add, the same rounding as numpy's operations
                subprocess.run([cc, "-shared", "-fPIC", "-O2", "-std=c99", "-D_POSIX_C_SOURCE=200809L",
                                "-ffp-contract=off", str(SOURCE), "-o", str(partial), "-lm"],
                               check=True, capture_output=True)
                os.replace(partial, path)
        lib = ctypes.CDLL(str(path))
        for name in ("kernel_exchange", "kernel_step"):
            fn = getattr(lib, name)
            fn.argtypes = [POINTER(KernelStruct), c_long, c_double, POINTER(KernelResult)]
            fn.restype = c_int
        lib.kernel_run.argtypes = [POINTER(KernelStruct), c_double, c_double, c_long, POINTER(c_long),
                                   POINTER(KernelResult)]
        lib.kernel_run.restype = c_int
    except (OSError, subprocess.CalledProcessError):
        lib = None
    _LIBRARY.append(lib)
    return lib


def _ptr(array: np.ndarray, ctype):
    return array.ctypes.data_as(POINTER(ctype))


class Kernel:
    """One trial's slots bound to the C step; `exchange(k, t)` and `step(k, t)` return None or
    (slot index, what failed, status)."""

    def __init__(self, lib, slots, step_order, y, y_prev, rec_idx, words, ring=None):
        self._lib, self._keep = lib, []
        keep = self._keep.append
        self.slots = slots
        self.row = np.zeros(len(rec_idx))
        self._rec = np.ascontiguousarray(rec_idx, dtype=np.int64)
        ks = (KSlot * len(slots))()
        for j, s in enumerate(slots):
            self._bind(ks[j], s, keep)
        order = np.array([slots.index(s) for s in step_order], dtype=np.int64)
        keep(order)
        k = KernelStruct(n_slots=len(slots), slots=ks, step_order=_ptr(order, c_long), y=_ptr(y, c_double),
                         y_prev=_ptr(y_prev, c_double), n_y=len(y), any_delayed=int(any(s.any_delayed for s in slots)),
                         n_rec=len(rec_idx), rec_idx=_ptr(self._rec, c_long), row=_ptr(self.row, c_double),
                         words=_ptr(words, c_longlong) if words is not None else None,
                         ring=_ptr(ring, c_double) if ring is not None else None,
                         ring_rows=len(ring) if ring is not None else 0)
        keep((ks, y, y_prev, words, ring))
        self.has_ring = ring is not None and words is not None
        self._struct, self._slots_c = k, ks
        self._ref, self._result = ctypes.byref(k), KernelResult()
        self._result_ref = ctypes.byref(self._result)

    @staticmethod
    def _bind(ks: KSlot, s, keep) -> None:
        fmu = s.fmu
        dll, raw = fmu.fmu.dll, fmu.fmu
        ks.component = raw.component
        ks.fmi = fmu.major
        functions = ((("get_real", "fmi2GetReal"), ("set_real", "fmi2SetReal"),
                      ("set_derivatives", "fmi2SetRealInputDerivatives"), ("do_step", "fmi2DoStep")) if fmu.major == 2
                     else (("get_float64", "fmi3GetFloat64"), ("set_float64", "fmi3SetFloat64"), ("do_step3", "fmi3DoStep")))
        for field, name in functions:
            setattr(ks, field, ctypes.cast(getattr(dll, name), c_void_p).value)
        ks.ratio, ks.number, ks.step = s.role.ratio, s.number, s.role.step
        ks.n_in = len(s.in_vrs)
        if ks.n_in:
            group = fmu._in_groups[0]
            ks.in_vr, ks.in_buf = ctypes.cast(group.vr, POINTER(c_uint)), ctypes.cast(group.buf, POINTER(c_double))
            ks.n_in_vr = group.n_vr
            src = np.ascontiguousarray(s.src_idx, dtype=np.int64)
            delayed = np.ascontiguousarray(s.delayed, dtype=np.uint8)
            factor = np.ascontiguousarray(s.factor, dtype=np.float64)
            keep((src, delayed, factor))
            ks.src_idx, ks.delayed, ks.factor = _ptr(src, c_long), _ptr(delayed, c_ubyte), _ptr(factor, c_double)
        ks.any_delayed, ks.unit_factor = int(s.any_delayed), int(s.unit_factor)
        ks.n_out, ks.feedthrough = len(s.out_vrs), int(s.feedthrough)
        if ks.n_out:
            ks.out_offset = s.out_slice.start
            ks.out_vr = ctypes.cast(fmu._out_groups[0].vr, POINTER(c_uint))
            ks.n_out_vr = fmu._out_groups[0].n_vr
        ks.n_ext, ks.ext_every_step = len(s.ext_pos), int(s.ext_every_step)
        if ks.n_ext:
            pos = np.ascontiguousarray(s.ext_pos, dtype=np.int64)
            ratio = np.ascontiguousarray(s.ext_ratio, dtype=np.int64)
            vrs = np.ascontiguousarray(s.ext_vrs, dtype=np.uint32)
            order = np.ones(len(pos), dtype=np.int32)
            keep((pos, ratio, vrs, order))
            ks.ext_pos, ks.ext_ratio = _ptr(pos, c_long), _ptr(ratio, c_long)
            ks.ext_vr, ks.ext_order = _ptr(vrs, c_uint), _ptr(order, c_int)
            ks.ext_value, ks.ext_time = _ptr(s.ext_value, c_double), _ptr(s.ext_time, c_double)
            ks.ext_slope = _ptr(s.ext_slope, c_double)

    @classmethod
    def for_slots(cls, slots, step_order, y, y_prev, rec_idx, words=None, ring=None) -> "Kernel | None":
        """The kernel for these slots, or None where it does not apply."""
        from hamr_cosim.cosim.running_fmu import CoSim2, CoSim3

        for s in slots:
            fmu = s.fmu
            if type(fmu) not in (CoSim2, CoSim3):  # Model Exchange: the Python loop
                return None
            if type(fmu) is CoSim3 and len(s.ext_pos):  # FMI 3 has no input derivatives (the system holds such inputs)
                return None
            for groups, n in ((fmu._in_groups, len(s.in_vrs)), (fmu._out_groups, len(s.out_vrs))):
                if n and not (len(groups) == 1 and groups[0].direct and groups[0].type.ctype is c_double):
                    return None  # a non-Real port
            for arr in (s.ext_value, s.ext_time, s.ext_slope):
                if not (arr.dtype == np.float64 and arr.flags.c_contiguous):
                    return None
        if not (y.flags.c_contiguous and y_prev.flags.c_contiguous):
            return None
        lib = _library()
        if lib is None:
            return None
        if ring is not None and not (ring.dtype == np.float64 and ring.flags.c_contiguous
                                     and ring.shape[1] == 1 + len(rec_idx)):
            ring = None
        return cls(lib, slots, step_order, y, y_prev, rec_idx, words, ring)

    def _failed(self) -> tuple:
        r = self._result
        return r.slot, r.call, r.status, r.time

    def exchange(self, k: int, t: float):
        return self._failed() if self._lib.kernel_exchange(self._ref, k, t, self._result_ref) else None

    def step(self, k: int, t: float):
        return self._failed() if self._lib.kernel_step(self._ref, k, t, self._result_ref) else None

    def run(self, t0: float, h: float, n_steps: int):
        """Every step, rows into the ring, in one call: ("done" | "failed" | "stopped", the step
        reached, what failed or None)."""
        k = c_long(0)
        code = self._lib.kernel_run(self._ref, t0, h, n_steps, ctypes.byref(k), self._result_ref)
        return ("done", "failed", "stopped")[code], k.value, (self._failed() if code == 1 else None)

    def step_walls(self) -> list[float]:
        return [self._slots_c[j].step_wall for j in range(len(self.slots))]

    @staticmethod
    def message(call: int, status: int, fmi: int = 2, time: float = 0.0) -> str:
        """The failure's words, as the Python loop's calls (fmpy, `CoSim3.step`) give them."""
        if call == TERMINATE:
            return f"the FMU asked to terminate the simulation at t = {time:g} s"
        if call == EARLY_RETURN:
            return f"the FMU returned early from doStep at t = {time:g} s"
        return f"{CALLS[fmi].get(call, 'an FMI call')} failed with status {status} ({STATUS.get(status, 'error')})"
