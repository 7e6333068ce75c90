"""The co-simulation master: fixed-step, multi-rate, Jacobi stepping with output propagation.

Every FMU r has a communication step h_r = n_r · H (H = master.step). At each master time
t_k = t_0 + k·H the master

1. **exchanges**: it reads the outputs of every FMU due at t_k (k divisible by n_r); then, in
   the *exchange order* (roles upstream of a direct-feedthrough path first; see
   `system._exchange_order`), it sets each due FMU's connected inputs from the current outputs
   (converted by the unit factor; `delay = true` connections take the value from before this
   exchange) and re-reads the outputs of FMUs with direct feedthrough, so every value at t_k is
   consistent: an output that depends directly on an input already reflects it. FMUs that are
   not due keep their last outputs (zero-order hold): a slow FMU's outputs appear only at its own
   communication points, when its time equals the master's;
2. **records** the row of all recorded signals at t_k (the values every FMU used);
3. **steps** every due FMU from t_k by h_r (Jacobi: all from the same, consistent inputs; the
   order is the scenario's declaration order, which cannot change the result).

Inputs are held constant over each step. Runs are deterministic: no wall-clock, threads or
randomness enter the loop. A failure (an FMI error status, an exception inside fmpy or CVODE, a
non-finite output) stops the run and is reported with the FMU and the simulated time; the
results, the recording and metrics.json are written in every case.
"""

from __future__ import annotations

import json
import math
import shutil
import signal
import tempfile
import threading
import time as wallclock
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from hamr_cosim.cosim.fmu import open_fmu
from hamr_cosim.cosim.recording import TrialRecording
from hamr_cosim.cosim.results import ResultsWriter, read_results
from hamr_cosim.cosim.system import System, build_system
from hamr_cosim.cosim.trial_metrics import trial_metrics
from hamr_cosim.scenario.errors import ScenarioError
from hamr_cosim.scenario.loader import HEURISTIC_MODULE, LoadedScenario, load_scenario


@dataclass
class RunFailure(Exception):
    role: str
    fmu: str
    time: float
    message: str

    def __str__(self) -> str:
        return f"FMU '{self.role}' ({self.fmu}) failed at t = {self.time:.6g} s: {self.message}"


@dataclass
class RunResult:
    status: str  # "ok" | "failed" | "interrupted"
    out_dir: Path
    sim_time: float
    wall_time: float
    metrics: dict
    failure: dict | None = None
    files: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)  # System.notes: what the run did differently from what was asked


def validate_scenario(path: str | Path) -> System:
    """Every check that needs no simulation: schema, files, FMUs, ports, units, loops."""
    sc = load_scenario(path)
    return build_system(sc, plan_file=None)


def run_scenario(path: str | Path, out_dir: str | Path | None = None, *, live: bool = False,
                 progress: Callable[[float, float], None] | None = None) -> RunResult:
    """Run a scenario file and write metrics.json, the results CSV and trial.rrd into out_dir
    (default runs/<scenario name>). Raises ScenarioError before anything runs for a bad scenario."""
    sc = load_scenario(path)
    build_system(sc, plan_file=None)  # every check first: a bad scenario leaves nothing behind
    out = Path(out_dir) if out_dir is not None else Path("runs") / sc.spec.name
    made = [p for p in (out, *out.parents) if not p.exists()]
    out.mkdir(parents=True, exist_ok=True)
    try:
        plan_file = resolve_plan(sc, out)
    except ScenarioError:  # refused by the gait generator or the planner: leave no run folder behind
        if made:
            shutil.rmtree(made[-1], ignore_errors=True)  # the outermost folder this call made
        raise
    system = build_system(sc, plan_file)
    return Master(system, out, live=live, progress=progress).run()


def resolve_plan(sc: LoadedScenario, out: Path) -> Path | None:
    """The plan CSV the controller plays: a file, or the heuristic gait written into the run folder
    (imported here, at run time, so the master works before the gait module exists)."""
    plan = sc.spec.plan
    if plan.source == "file":
        return sc.plan_file
    if plan.source == "planned":
        return _planned(sc, out)
    if plan.source != "heuristic":
        return None
    import importlib

    try:
        module = importlib.import_module(HEURISTIC_MODULE)
    except ImportError as err:
        raise ScenarioError(sc.file, "plan.source", f"the heuristic gait module cannot be imported ({err}).",
                            "merge the planner branch, or give a plan file with source = \"file\".") from None
    try:
        gait = module.heuristic_trot(plan.frequency_hz, **plan.options)
    except (TypeError, ValueError) as err:
        raise ScenarioError(sc.file, "plan.options", f"heuristic_trot does not accept these options ({err}).",
                            "use the keyword arguments of hamr_cosim.gaits.heuristic.heuristic_trot.") from None
    target = out / "plan.plan.csv"
    try:
        if hasattr(gait, "write_csv"):  # the gait module's trajectory writes its own plan CSV
            gait.write_csv(target)
        else:
            module.write_plan_csv(gait, target)
    except (TypeError, ValueError) as err:
        raise ScenarioError(sc.file, "plan", f"the heuristic gait could not be written as a plan ({err}).",
                            "check [plan] frequency_hz and options against heuristic_trot's arguments.") from None
    return target.resolve()


def _planned(sc: LoadedScenario, out: Path) -> Path:
    """The scenario's own plan from the planner (its cache, or planned now), copied into the run folder."""
    from hamr_cosim.planner import plan_scenario
    from hamr_cosim.planner.spec import ScenarioError as PlanError

    try:
        plan, _ = plan_scenario(sc.file, out=out / "plan.plan.json")
    except PlanError as err:
        raise ScenarioError(sc.file, "plan", str(err), "fix the [plan] table (see scenarios/README.md).") from None
    if not plan.solver["success"]:
        raise ScenarioError(sc.file, "plan", f"the planner did not converge ({plan.solver['status']}).",
                            "change the plan's knots or weights, or play a plan file with source = \"file\".")
    return (out / "plan.plan.csv").resolve()


class _InterruptFlag:
    """Ctrl-C as a flag the loop checks at every communication point, so the run stops between
    steps: Python's default handler raises KeyboardInterrupt wherever the main thread is, and
    inside a callback from native code (an FMU's logger) such an exception is printed and dropped.
    (The Ctrl-Cs that were really lost went to Arrow's own handler: see cosim/results.py.)
    Installed only in the main thread (the only one that can install handlers) and not where
    SIGINT is ignored (a background job); a second Ctrl-C stops at once."""

    def __init__(self):
        self.raised = False
        self._installed = False
        if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
            self._previous = signal.getsignal(signal.SIGINT)
            signal.signal(signal.SIGINT, self._handle)
            self._installed = True

    def _handle(self, signum, frame) -> None:
        if self.raised:
            raise KeyboardInterrupt
        self.raised = True

    def restore(self) -> None:
        if self._installed:
            # None: the previous handler was not installed from Python; the default is the closest
            signal.signal(signal.SIGINT, self._previous if self._previous is not None else signal.SIG_DFL)
            self._installed = False


class _Slot:
    """One FMU in the loop with its exchange index arrays."""

    def __init__(self, role, fmu, in_vrs, src_idx, delayed, factor, out_vrs, out_slice, extrapolated=None,
                 src_ratio=None):
        self.role, self.fmu = role, fmu
        self.in_vrs, self.src_idx, self.delayed, self.factor = in_vrs, src_idx, delayed, factor
        self.out_vrs, self.out_slice = out_vrs, out_slice
        self.any_delayed = bool(delayed.any()) if len(delayed) else False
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

    def extrapolate(self, k: int, t: float) -> None:
        """Before the inputs are sent: the slopes of the extrapolated inputs from their sources'
        last two communication points; a source that has not published since holds its value,
        so the input starts from its extrapolation to t."""
        fresh = (k % self.ext_ratio) == 0  # the source published a new value at t
        values = self.fmu.in_values[self.ext_pos]
        known = fresh & np.isfinite(self.ext_time) & (t > self.ext_time)
        self.ext_slope[known] = (values[known] - self.ext_value[known]) / (t - self.ext_time[known])
        self.ext_value[fresh], self.ext_time[fresh] = values[fresh], t
        stale = ~fresh & np.isfinite(self.ext_time)
        self.fmu.in_values[self.ext_pos[stale]] = values[stale] + self.ext_slope[stale] * (t - self.ext_time[stale])

    def send_slopes(self) -> None:
        """After the inputs are sent (a new value resets its slope): the slopes for this step."""
        self.fmu.set_input_derivatives(self.ext_vrs, self.ext_slope)


class Master:
    def __init__(self, system: System, out_dir: Path, *, live: bool = False,
                 progress: Callable[[float, float], None] | None = None):
        self.system, self.out, self.live, self.progress = system, Path(out_dir), live, progress
        self.sc = system.scenario

    # -- set-up ---------------------------------------------------------------------------
    def _layout(self):
        """Global output vector y: every output that is connected or recorded, grouped by role."""
        sysm = self.system
        needed: dict[str, list[str]] = {r: [] for r in sysm.roles}
        for ln in sysm.links:
            needed[ln.src_role].append(ln.src)
        for role, var in sysm.recorded:
            needed[role].append(var)
        index, offset, slices = {}, 0, {}
        for role in sysm.roles:
            names = list(dict.fromkeys(needed[role]))
            slices[role] = (slice(offset, offset + len(names)), names)
            for j, n in enumerate(names):
                index[(role, n)] = offset + j
            offset += len(names)
        return index, slices, offset

    def run(self) -> RunResult:
        sysm, spec = self.system, self.sc.spec
        index, slices, n_y = self._layout()
        files = {"results": self.out / spec.output.results, "rrd": self.out / spec.output.rrd,
                 "metrics": self.out / spec.output.metrics}
        self._write_metrics(files["metrics"], {"status": "running", "scenario": spec.name, "file": str(self.sc.file)})
        columns = [f"{r}.{v}" for r, v in sysm.recorded]
        units = {}
        for r, v in sysm.recorded:
            u = sysm.roles[r].unit(v)
            units[f"{r}.{v}"] = {"unit": u.name, "si_factor": u.factor if u.exponents is not None else 1.0}
        H = spec.master.step
        flush_rows = max(1, round(spec.output.flush_s / H))
        writer = ResultsWriter(files["results"], columns, units, buffer_rows=flush_rows)
        recording = TrialRecording(files["rrd"], spec.name, sysm.recorded, live=self.live)
        rec_idx = np.array([index[c] for c in sysm.recorded], dtype=int)

        y = np.zeros(n_y)
        y_prev = np.zeros(n_y)
        t0 = spec.master.start_time
        t = t0
        status, failure = "ok", None
        slots: list[_Slot] = []
        wall0 = wallclock.perf_counter()
        workdir = Path(tempfile.mkdtemp(prefix="hamr-cosim-"))
        pending_t: list[float] = []
        pending_rows: list[np.ndarray] = []
        clock = wallclock.perf_counter

        def ship():
            if pending_t:
                recording.send(np.array(pending_t), np.array(pending_rows))
                pending_t.clear()
                pending_rows.clear()

        stop = None
        try:
            for name in sysm.order:
                role = sysm.roles[name]
                t = t0
                fmu = open_fmu(role.path, role.md, role.interface, name, workdir, role.tolerance)
                slot_inputs = [(ln, index[(ln.src_role, ln.src)]) for ln in sysm.links if ln.dst_role == name]
                sl, out_names = slices[name]
                slot = _Slot(
                    role, fmu,
                    in_vrs=[role.vr(ln.dst) for ln, _ in slot_inputs],
                    src_idx=np.array([i for _, i in slot_inputs], dtype=int),
                    delayed=np.array([ln.delay for ln, _ in slot_inputs], dtype=bool),
                    factor=np.array([ln.factor for ln, _ in slot_inputs]),
                    out_vrs=[role.vr(n) for n in out_names], out_slice=sl,
                    extrapolated=[ln.extrapolate for ln, _ in slot_inputs],
                    src_ratio=[sysm.roles[ln.src_role].ratio for ln, _ in slot_inputs],
                )
                slots.append(slot)
                try:
                    starts = [(role.vr(n), "Real", v) for n, v in role.input_starts.items()]
                    fmu.instantiate(t0, role.parameters, starts)
                    fmu.bind_io(slot.in_vrs, slot.out_vrs)
                except Exception as err:  # noqa: BLE001 - any FMI/fmpy failure is reported, not raised
                    raise self._failure(slot, t0, err) from None
            step_order = [s for name in sysm.roles for s in slots if s.role.name == name]

            n_steps = self.sc.n_steps
            report_every = max(1, n_steps // 200)
            stop = _InterruptFlag()
            for k in range(n_steps + 1):
                if stop.raised:
                    raise KeyboardInterrupt
                t = t0 + k * H
                # 1. exchange, in feedthrough order
                y_prev[:] = y
                due = [s for s in slots if k % s.role.ratio == 0]
                for s in due:  # outputs that follow from the FMU's state at t_k
                    if s.out_vrs:
                        try:
                            y[s.out_slice] = s.fmu.pull_outputs()
                        except Exception as err:  # noqa: BLE001
                            raise self._failure(s, t, err) from None
                if k == 0:
                    y_prev[:] = y  # no earlier point: a delayed connection starts from the initial outputs
                for s in due:  # inputs, and the outputs they feed through, upstream first
                    try:
                        if s.in_vrs:
                            if s.any_delayed:
                                np.multiply(np.where(s.delayed, y_prev[s.src_idx], y[s.src_idx]), s.factor, out=s.fmu.in_values)
                            else:
                                np.multiply(y[s.src_idx], s.factor, out=s.fmu.in_values)
                            if len(s.ext_pos):
                                s.extrapolate(k, t)
                            s.fmu.push_inputs()
                            if len(s.ext_pos):
                                s.send_slopes()
                            if s.feedthrough and s.out_vrs:
                                y[s.out_slice] = s.fmu.pull_outputs()
                    except Exception as err:  # noqa: BLE001
                        raise self._failure(s, t, err) from None
                for s in due if not math.isfinite(y.sum()) else ():  # one cheap test per step; details on failure
                    block = y[s.out_slice]
                    if not np.all(np.isfinite(block)):
                        bad = slices[s.role.name][1][int(np.flatnonzero(~np.isfinite(block))[0])]
                        raise RunFailure(s.role.name, s.role.path.name, t, f"output '{bad}' is not finite ({block[~np.isfinite(block)][0]})")
                # 2. record
                row = y[rec_idx]
                writer.append(t, row)
                pending_t.append(t)
                pending_rows.append(row)
                if len(pending_t) >= flush_rows:
                    writer.flush()
                    ship()
                if k == n_steps:
                    if stop.raised:  # Ctrl-C during the last step's recording
                        raise KeyboardInterrupt
                    break
                # 3. step (Jacobi)
                for s in step_order:
                    if k % s.role.ratio:
                        continue
                    c0 = clock()
                    try:
                        s.fmu.step(t, s.role.step)
                    except Exception as err:  # noqa: BLE001
                        raise self._failure(s, t, err) from None
                    s.step_wall += clock() - c0
                if self.progress is not None and k % report_every == 0:
                    self.progress(t + H - t0, self.sc.duration)
        except RunFailure as err:
            status, failure = "failed", {"fmu": err.role, "fmu_file": err.fmu, "time": err.time, "message": err.message}
        except KeyboardInterrupt:
            status, failure = "interrupted", {"fmu": None, "time": t, "message": "stopped by the user (Ctrl-C)"}
        finally:
            # with the flag still installed, a Ctrl-C now only sets it: the clean-up always completes
            writer.close()
            ship()
            for s in slots:
                s.fmu.close()
            import shutil

            shutil.rmtree(workdir, ignore_errors=True)
            if stop is not None:
                stop.restore()

        wall = wallclock.perf_counter() - wall0
        sim_end = writer.last_time if writer.last_time is not None else t0
        if self.progress is not None and status == "ok":
            self.progress(self.sc.duration, self.sc.duration)
        try:
            metrics = trial_metrics(read_results(files["results"]), self.sc)
        except Exception as err:  # noqa: BLE001 - metrics of a partial run may be undefined
            metrics = {"error": f"metrics could not be computed: {err}"}
        text = "run completed" if status == "ok" else str(failure["message"])
        if failure and failure.get("fmu"):
            text = f"FMU '{failure['fmu']}' failed at t = {failure['time']:.6g} s: {failure['message']}"
        recording.status(sim_end, text, error=status != "ok")
        recording.close()
        doc = {
            "status": status,
            "scenario": spec.name,
            "file": str(self.sc.file),
            "failure": failure,
            "sim_time_s": sim_end - t0,
            "duration_s": self.sc.duration,
            "wall_time_s": wall,
            "real_time_factor": (sim_end - t0) / wall if wall > 0 else None,
            "rows": writer.rows_written,
            "live_viewer": None if not self.live else (recording.live_error or "streamed"),
            "fmus": {n: {"fmu": str(r.path), "interface": r.interface, "fmi": r.fmi_major, "step_s": r.step,
                         "step_wall_s": next((s.step_wall for s in slots if s.role.name == n), 0.0)}
                     for n, r in sysm.roles.items()},
            "metrics": metrics,
            "notes": list(sysm.notes),
        }
        self._write_metrics(files["metrics"], doc)
        return RunResult(status, self.out, sim_end - t0, wall, metrics, failure, files, list(sysm.notes))

    def _failure(self, slot: _Slot, t: float, err: Exception) -> RunFailure:
        msg = str(err) or type(err).__name__
        log = slot.fmu.log.messages
        if log:
            msg += " — FMU log: " + " | ".join(log[-3:])
        return RunFailure(slot.role.name, slot.role.path.name, t, msg)

    @staticmethod
    def _write_metrics(path: Path, doc: dict) -> None:
        def clean(v):
            if isinstance(v, float) and not math.isfinite(v):
                return None  # JSON has no NaN
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, list):
                return [clean(x) for x in v]
            return v

        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(clean(doc), indent=2))
        tmp.replace(path)
