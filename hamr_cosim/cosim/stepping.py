"""The co-simulation loop itself: open the FMUs, then exchange, record and step at every master
time (the algorithm is described in `hamr_cosim.cosim.master`).

This is the part that runs the FMUs' native code, so it is written to run either in the master's
own process or in a supervised worker process (`hamr_cosim.cosim.supervisor`): it talks to the
outside only through `rows.append(t, row)` (each recorded row, before the step from t), a `watch`
told which FMU call is under way (what a crash or a hang is blamed on) and asked whether to stop,
and the outcome it returns.
"""

from __future__ import annotations

import math
import time as wallclock
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hamr_cosim.cosim.running_fmu import open_fmu
from hamr_cosim.cosim.kernel import NOT_FINITE, Kernel
from hamr_cosim.cosim.system import System

# what an FMU is doing when the watch is told (codes shared with the supervisor's memory)
OPEN, OUTPUTS, INPUTS, STEP, CLOSE = 1, 2, 3, 4, 5
OPERATIONS = {0: "the master", OPEN: "loading and initialisation", OUTPUTS: "reading outputs",
              INPUTS: "setting inputs", STEP: "doStep", CLOSE: "terminate"}


@dataclass
class RunFailure(Exception):
    role: str
    fmu: str
    time: float
    message: str

    def __str__(self) -> str:
        return f"FMU '{self.role}' ({self.fmu}) failed at t = {self.time:.6g} s: {self.message}"


@dataclass
class Layout:
    """Global output vector y: every output that is connected or recorded, grouped by role."""

    index: dict  # (role, variable) -> position in y
    slices: dict  # role -> (slice of y, variable names)
    size: int
    recorded: np.ndarray  # positions of the recorded signals, in column order

    @classmethod
    def of(cls, system: System) -> "Layout":
        needed: dict[str, list[str]] = {r: [] for r in system.roles}
        for ln in system.links:
            needed[ln.src_role].append(ln.src)
        for role, var in system.recorded:
            needed[role].append(var)
        index, offset, slices = {}, 0, {}
        for role in system.roles:
            names = list(dict.fromkeys(needed[role]))
            slices[role] = (slice(offset, offset + len(names)), names)
            for j, n in enumerate(names):
                index[(role, n)] = offset + j
            offset += len(names)
        recorded = np.array([index[c] for c in system.recorded], dtype=int)
        return cls(index, slices, offset, recorded)


@dataclass
class LoopOutcome:
    status: str  # "ok" | "failed" | "interrupted"
    failure: dict | None = None
    step_wall: dict = field(default_factory=dict)  # role -> wall seconds inside doStep
    loop: str | None = None  # "compiled" (kernel.c) or "python": how the steps ran; None if they never started


class Watch:
    """What the loop reports while it runs.  In the master's own process: nothing but the stop
    flag; the supervisor's worker writes the call into shared memory (`supervisor._WorkerWatch`)."""

    def __init__(self, stop_requested=lambda: False):
        self.stop_requested = stop_requested

    def __call__(self, slot: int, operation: int) -> None:
        pass


class _Slot:
    """One FMU in the loop with its exchange index arrays."""

    def __init__(self, role, fmu, in_vrs, src_idx, delayed, factor, out_vrs, out_slice, extrapolated=None,
                 src_ratio=None, in_ports=(), out_ports=()):
        self.role, self.fmu = role, fmu
        self.in_ports, self.out_ports = list(in_ports), list(out_ports)
        self.in_vrs, self.src_idx, self.delayed, self.factor = in_vrs, src_idx, delayed, factor
        self.out_vrs, self.out_slice = out_vrs, out_slice
        self.any_delayed = bool(delayed.any()) if len(delayed) else False
        self.unit_factor = bool((np.asarray(factor) == 1.0).all())  # no unit conversion: a plain gather
        self.feedthrough = any(role.feedthrough.get(n) for n in role.outputs)
        self.step_wall = 0.0  # wall time inside doStep (benchmarks: the master's own share is the rest)
        # extrapolated inputs: their slope from the source's last two communication points
        ext = np.zeros(len(in_vrs), bool) if extrapolated is None else np.asarray(extrapolated, bool)
        self.ext_pos = np.flatnonzero(ext)
        self.ext_vrs = [in_vrs[i] for i in self.ext_pos]
        self.ext_ratio = (np.ones(len(self.ext_pos), int) if src_ratio is None
                          else np.asarray(src_ratio, int)[self.ext_pos])
        self.ext_value = np.zeros(len(self.ext_pos))  # at the source's last communication point
        self.ext_time = np.full(len(self.ext_pos), np.nan)
        self.ext_slope = np.zeros(len(self.ext_pos))
        self.ext_every_step = bool((self.ext_ratio == 1).all())  # sources that publish at every step

    def extrapolate(self, k: int, t: float) -> None:
        """Before the inputs are sent: the slopes of the extrapolated inputs from their sources'
        last two communication points; a source that has not published since holds its value,
        so the input starts from its extrapolation to t."""
        if self.ext_every_step:  # the common case, without the masks: every source is fresh at t
            values = self.fmu.in_values[self.ext_pos]
            if k:
                np.divide(values - self.ext_value, t - self.ext_time[0], out=self.ext_slope)
            self.ext_value[:] = values
            self.ext_time[:] = t
            return
        fresh = (k % self.ext_ratio) == 0  # the source published a new value at t
        values = self.fmu.in_values[self.ext_pos]
        known = fresh & np.isfinite(self.ext_time) & (t > self.ext_time)
        self.ext_slope[known] = (values[known] - self.ext_value[known]) / (t - self.ext_time[known])
        self.ext_value[fresh], self.ext_time[fresh] = values[fresh], t
        stale = ~fresh & np.isfinite(self.ext_time)
        self.fmu.in_values[self.ext_pos[stale]] = values[stale] + self.ext_slope[stale] * (t - self.ext_time[stale])

    def gather_inputs(self, y: np.ndarray, y_prev: np.ndarray) -> None:
        """The inputs' values from the outputs vector (delayed ones from the previous point),
        converted to the input's unit, into the FMU's input buffer."""
        if self.any_delayed:
            np.multiply(np.where(self.delayed, y_prev[self.src_idx], y[self.src_idx]), self.factor, out=self.fmu.in_values)
        elif self.unit_factor:
            y.take(self.src_idx, out=self.fmu.in_values)
        else:
            np.multiply(y[self.src_idx], self.factor, out=self.fmu.in_values)

    def send_slopes(self) -> None:
        """After the inputs are sent (a new value resets its slope): the slopes for this step."""
        self.fmu.set_input_derivatives(self.ext_vrs, self.ext_slope)


def _failure(slot: _Slot, t: float, err: Exception) -> RunFailure:
    msg = str(err) or type(err).__name__
    log = slot.fmu.log.messages if slot.fmu is not None else []
    if log:
        msg += " — FMU log: " + " | ".join(log[-3:])
    return RunFailure(slot.role.name, slot.role.path.name, t, msg)


def _not_finite(slot: _Slot, index: int, t: float, y: np.ndarray, slices) -> RunFailure:
    name = slices[slot.role.name][1][index]
    return RunFailure(slot.role.name, slot.role.path.name, t, f"output '{name}' is not finite ({y[slot.out_slice][index]})")


def _kernel_failure(kernel: Kernel, failed: tuple, t: float, y: np.ndarray, slices) -> RunFailure:
    index, call, status, time = failed
    slot = kernel.slots[index]
    if call == NOT_FINITE:
        return _not_finite(slot, status, t, y, slices)
    return _failure(slot, t, RuntimeError(Kernel.message(call, status, slot.fmu.major, time)))


def step_loop(system: System, layout: Layout, rows, watch: Watch, workdir: Path) -> LoopOutcome:
    """Open every FMU (in `workdir`), run the trial, close the FMUs; never raises for an FMU's
    failure or a stop request (the outcome says), so the caller always gets to finish the files."""
    sc = system.scenario
    spec = sc.spec
    H, t0 = spec.master.step, spec.master.start_time
    index, slices = layout.index, layout.slices
    y = np.zeros(layout.size)
    y_prev = np.zeros(layout.size)
    rec_idx = layout.recorded
    slots: list[_Slot] = []
    kernel = None
    t = t0
    clock = wallclock.perf_counter
    outcome = LoopOutcome("ok")
    try:
        for name in system.order:
            role = system.roles[name]
            watch(len(slots), OPEN)
            slot_inputs = [(ln, index[(ln.src_role, ln.src)]) for ln in system.links if ln.dst_role == name]
            sl, out_names = slices[name]
            slot = _Slot(
                role, None,
                in_vrs=[role.vr(ln.dst) for ln, _ in slot_inputs],
                in_ports=[role.port(ln.dst) for ln, _ in slot_inputs],
                src_idx=np.array([i for _, i in slot_inputs], dtype=int),
                delayed=np.array([ln.delay for ln, _ in slot_inputs], dtype=bool),
                factor=np.array([ln.factor for ln, _ in slot_inputs]),
                out_vrs=[role.vr(n) for n in out_names], out_ports=[role.port(n) for n in out_names], out_slice=sl,
                extrapolated=[ln.extrapolate for ln, _ in slot_inputs],
                src_ratio=[system.roles[ln.src_role].ratio for ln, _ in slot_inputs],
            )
            slot.number = len(slots)
            slots.append(slot)
            try:
                slot.fmu = open_fmu(role.path, role.md, role.interface, name, workdir, role.tolerance)
                slot.fmu.instantiate(t0, role.parameters, role.start_values(role.input_starts))
                slot.fmu.bind_io(slot.in_ports, slot.out_ports)
            except Exception as err:  # noqa: BLE001 - any FMI/fmpy failure is reported, not raised
                raise _failure(slot, t0, err) from None
        step_order = [s for name in system.roles for s in slots if s.role.name == name]
        # which FMUs are due at step k depends on k modulo the rates' common period only
        period = math.lcm(*(s.role.ratio for s in slots)) if slots else 1
        due_at = [[s for s in slots if j % s.role.ratio == 0] for j in range(period)]
        stepping_at = [[s for s in step_order if j % s.role.ratio == 0] for j in range(period)]

        any_delayed = any(s.any_delayed for s in slots)
        kernel = (Kernel.for_slots(slots, step_order, y, y_prev, rec_idx, getattr(watch, "words", None),
                                   getattr(rows, "ring", None))
                  if spec.master.loop == "compiled" else None)
        outcome.loop = "compiled" if kernel is not None else "python"
        n_steps = sc.n_steps
        if kernel is not None and kernel.has_ring:  # the supervised worker: the whole loop in C
            status, k, failed = kernel.run(t0, H, n_steps)
            t = t0 + k * H
            if status == "stopped":
                outcome.status = "interrupted"
            elif status == "failed":
                raise _kernel_failure(kernel, failed, t, y, slices)
            n_steps = -1  # nothing left for the loop below
        for k in range(n_steps + 1):
            if watch.stop_requested():
                outcome.status = "interrupted"
                break
            t = t0 + k * H
            if kernel is not None:  # the same step in C (kernel.c)
                failed = kernel.exchange(k, t)
                if failed:
                    raise _kernel_failure(kernel, failed, t, y, slices)
                rows.append(t, kernel.row)
                if k == n_steps:
                    break
                failed = kernel.step(k, t)
                if failed:
                    raise _kernel_failure(kernel, failed, t, y, slices)
                continue
            # 1. exchange, in feedthrough order
            if any_delayed or k == 0:
                y_prev[:] = y
            due = due_at[k % period]
            for s in due:  # outputs that follow from the FMU's state at t_k
                if s.out_vrs:
                    watch(s.number, OUTPUTS)
                    try:
                        y[s.out_slice] = s.fmu.pull_outputs()
                    except Exception as err:  # noqa: BLE001
                        raise _failure(s, t, err) from None
            if k == 0:
                y_prev[:] = y  # no earlier point: a delayed connection starts from the initial outputs
            for s in due:  # inputs, and the outputs they feed through, upstream first
                watch(s.number, INPUTS)
                try:
                    if s.in_vrs:
                        s.gather_inputs(y, y_prev)
                        if len(s.ext_pos):
                            s.extrapolate(k, t)
                        s.fmu.push_inputs()
                        if len(s.ext_pos):
                            s.send_slopes()
                        if s.feedthrough and s.out_vrs:
                            y[s.out_slice] = s.fmu.pull_outputs()
                except Exception as err:  # noqa: BLE001
                    raise _failure(s, t, err) from None
            for s in due if not math.isfinite(y.sum()) else ():  # one cheap test per step; details on failure
                block = y[s.out_slice]
                if not np.all(np.isfinite(block)):
                    raise _not_finite(s, int(np.flatnonzero(~np.isfinite(block))[0]), t, y, slices)
            # 2. record
            rows.append(t, y[rec_idx])
            if k == n_steps:
                break
            # 3. step (Jacobi)
            for s in stepping_at[k % period]:
                watch(s.number, STEP)
                c0 = clock()
                try:
                    s.fmu.step(t, s.role.step)
                except Exception as err:  # noqa: BLE001
                    raise _failure(s, t, err) from None
                s.step_wall += clock() - c0
            watch(-1, 0)
    except RunFailure as err:
        outcome.status = "failed"
        outcome.failure = {"fmu": err.role, "fmu_file": err.fmu, "time": err.time, "message": err.message}
    finally:
        if kernel is not None:
            for s, wall in zip(slots, kernel.step_walls()):
                s.step_wall += wall
        for i, s in enumerate(slots):
            watch(i, CLOSE)
            if s.fmu is not None:
                s.fmu.close()
        watch(-1, 0)
        outcome.step_wall = {s.role.name: s.step_wall for s in slots}
    return outcome
