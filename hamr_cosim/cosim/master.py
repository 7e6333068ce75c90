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

Inputs are held constant over each step (or extrapolated, per connection). Runs are
deterministic: no wall-clock, threads or randomness enter the loop (`cosim/stepping.py`).

Faults: the loop runs in a supervised worker process (`cosim/supervisor.py`; `[master] isolation`),
so an FMU's failure (an FMI error status, an exception inside fmpy or CVODE, a non-finite
output), its crash (segfault, abort, exit) or its hang (no return within `step_timeout_s`) stops
the trial as "failed", reported with the FMU, the call and the simulated time, and the rows up to
it kept.  Ctrl-C, SIGTERM and SIGHUP stop it as "interrupted" (`cosim/stop.py`); a full disk
fails it.  The results, the recording and metrics.json are written in every case; only a kill -9
leaves metrics.json "running", which the next run or validate of the folder settles as "killed"
(`cosim/runfolder.py`).
"""

from __future__ import annotations

import errno
import shutil
import signal
import tempfile
import threading
import time as wallclock
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from hamr_cosim import stop
from hamr_cosim.fmitypes import is_float
from hamr_cosim.cosim.observer import Observers, TrialEnd, TrialObserver, TrialStart
from hamr_cosim.cosim.results import Results, ResultsWriter, export_csv
from hamr_cosim.cosim.runfolder import run_owner, settle_killed, write_metrics_json
from hamr_cosim.cosim.stepping import Layout, RunFailure, Watch, step_loop  # noqa: F401 - RunFailure re-exported
from hamr_cosim.cosim.supervisor import Supervised
from hamr_cosim.cosim.system import System, build_system
from hamr_cosim.cosim.trial_metrics import TrialMetrics
from hamr_cosim.scenario.errors import ScenarioError
from hamr_cosim.scenario.loader import LoadedScenario, load_scenario


@dataclass
class RunResult:
    status: str  # "ok" | "failed" | "interrupted" (metrics.json may also say "running", "killed")
    out_dir: Path
    sim_time: float
    wall_time: float
    metrics: dict
    failure: dict | None = None
    files: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)  # System.notes: what the run did differently from what was asked


def validate_scenario(path: str | Path) -> System:
    """Every check that needs no simulation: schema, files, FMUs, ports, units, loops, and a
    heuristic gait's options (the gait is made, not written: the run makes it again)."""
    sc = load_scenario(path)
    system = build_system(sc, plan_file=None)
    if sc.spec.plan.source == "heuristic":
        heuristic_gait(sc)
    return system


def default_run_folder(sc: LoadedScenario) -> Path:
    return Path("runs") / sc.spec.name


def settle_run_folder(sc: LoadedScenario, out_dir: str | Path | None = None) -> dict | None:
    """A run folder left "running" by a killed process is marked "killed" (see cosim/runfolder.py);
    returns that document, or None."""
    out = Path(out_dir) if out_dir is not None else default_run_folder(sc)
    return settle_killed(out / sc.spec.output.metrics, out / sc.spec.output.results)


def run_cosimulation(path: str | Path, out_dir: str | Path | None = None, *, observers: Sequence[TrialObserver] = (),
                     progress: Callable[[float, float], None] | None = None, isolation: str | None = None) -> RunResult:
    """Run a scenario file and write metrics.json and the results (Parquet) into out_dir (default
    runs/<scenario name>), showing the trial to each observer (`cosim/observer.py`; the Rerun
    recording is one: `hamr_cosim.trial.run_scenario` adds it). Raises ScenarioError before anything
    runs for a bad scenario, `stop.Interrupted` for a stop request before the trial starts."""
    with stop.stop_signals():
        sc = load_scenario(path)
        build_system(sc, plan_file=None)  # every check first: a bad scenario leaves nothing behind
        stop.check()
        out = Path(out_dir) if out_dir is not None else default_run_folder(sc)
        killed = settle_run_folder(sc, out)
        made = [p for p in (out, *out.parents) if not p.exists()]
        out.mkdir(parents=True, exist_ok=True)
        try:
            with stop.raising():  # planning never looks at the flag: a Ctrl-C stops it at once
                plan_file = resolve_plan(sc, out)
        except ScenarioError:  # refused by the gait generator or the planner: leave no run folder behind
            if made:
                shutil.rmtree(made[-1], ignore_errors=True)  # the outermost folder this call made
            raise
        system = build_system(sc, plan_file)
        stop.check()
        result = Master(system, out, observers=observers, progress=progress, isolation=isolation).run()
    if killed is not None:
        result.notes.insert(0, f"the previous run in {out} had been killed ({killed['rows']} rows kept); this run replaced it")
    return result


def resolve_plan(sc: LoadedScenario, out: Path) -> Path | None:
    """The plan CSV the controller plays: a file, the planner's plan, or the heuristic gait written
    into the run folder (its module loads the robot model: imported only for a run that plays it)."""
    plan = sc.spec.plan
    if plan.source == "file":
        return sc.plan_file
    if plan.source == "planned":
        return _planned(sc, out)
    if plan.source != "heuristic":
        return None
    gait = heuristic_gait(sc)
    target = out / "plan.plan.csv"
    try:
        gait.write_csv(target)
    except (TypeError, ValueError) as err:
        raise ScenarioError(sc.file, "plan", f"the heuristic gait could not be written as a plan ({err}).",
                            "check [plan] frequency_hz and options against heuristic_trot's arguments.") from None
    return target.resolve()


def heuristic_gait(sc: LoadedScenario):
    """The scenario's heuristic trot (`[plan] source = "heuristic"`), its options checked by the gait
    generator itself (an amplitude past the actuators' travel is refused there)."""
    from hamr_cosim.gaits.heuristic import heuristic_trot

    plan = sc.spec.plan
    try:
        return heuristic_trot(plan.frequency_hz, **plan.options)
    except (TypeError, ValueError) as err:
        raise ScenarioError(sc.file, "plan.options", f"heuristic_trot does not accept these options ({err}).",
                            "use the keyword arguments of hamr_cosim.gaits.heuristic.heuristic_trot.") from None


def _planned(sc: LoadedScenario, out: Path) -> Path:
    """The scenario's own plan from the planner (its cache, or planned now), copied into the run folder."""
    from hamr_cosim.planner import plan_scenario

    plan, _ = plan_scenario(sc.planning_problem(), out=out / "plan.plan.json")
    if not plan.solver["success"]:
        raise ScenarioError(sc.file, "plan", f"the planner did not converge ({plan.solver['status']}).",
                            "change the plan's knots or weights, or play a plan file with source = \"file\".")
    return (out / "plan.plan.csv").resolve()


class _Batch:
    """Blocks cut into batches of exactly `rows` rows, counted from the trial's first row: for
    consumers whose cost is per call (the metrics) or per call and entity (the recording: a Rerun
    chunk each).  The flushes follow the wall clock too; the batches do not, so the metrics' sums
    (and their last bits) are the same in every run of a scenario."""

    def __init__(self, rows: int):
        self.rows, self._blocks, self._n = rows, [], 0

    def add(self, block: np.ndarray) -> list[np.ndarray]:
        """The batches the block completes."""
        self._blocks.append(block)
        self._n += len(block)
        if self._n < self.rows:
            return []
        rows = self.take()
        full = len(rows) // self.rows * self.rows
        if full < len(rows):
            self._blocks, self._n = [rows[full:]], len(rows) - full
        return [rows[k:k + self.rows] for k in range(0, full, self.rows)]

    def take(self) -> np.ndarray | None:
        """What is gathered (the trial's last, partial batch), or None."""
        if not self._blocks:
            return None
        rows = np.concatenate(self._blocks) if len(self._blocks) > 1 else self._blocks[0]
        self._blocks, self._n = [], 0
        return rows


class _TrialSink:
    """Where the rows go in the master's process: the results file (handed to the OS every
    `flush_rows` rows and at least every FLUSH_WALL_S of wall time, so a kill -9 loses at most
    that), the observers (the same rows, in blocks of at least `flush_rows`: the flushes a slow
    trial makes by the wall clock would otherwise each be a Rerun chunk per entity) and the trial's
    metrics (the rows that reached the file, at full precision: nothing is read back).  A write that fails (a full disk) is kept as
    `error` and stops the trial; nothing after it is written.

    Once the worker has ended (`hold`), the rows that follow go to the file at once and to the
    observers and the metrics only when `show` is called: the master shows them while the results
    file is being completed (Arrow encodes it without Python's lock), not after."""

    FLUSH_WALL_S = 0.5
    METRICS_ROWS = 4096  # the metrics take the blocks this many rows at a time: their cost is per call

    def __init__(self, writer: ResultsWriter, observers: Observers, flush_rows: int, on_flush=None,
                 metrics: TrialMetrics | None = None, units: dict | None = None):
        self.writer, self.observers, self.on_flush = writer, observers, on_flush
        self.metrics, self.units = metrics, units or {}
        self._for_recording, self._for_metrics = _Batch(flush_rows), _Batch(self.METRICS_ROWS)
        self.metrics_error: Exception | None = None
        self._buf = np.empty((flush_rows, len(writer.columns)))
        self._n = 0
        self._last = wallclock.monotonic()
        self.error: OSError | None = None
        self._unshown: list[np.ndarray] = []  # written, not yet given to the observers and the metrics
        self._holding = False

    def hold(self) -> None:
        """The worker has ended: from now on the rows are shown only by `show`."""
        self._holding = True

    def append(self, t: float, row: np.ndarray) -> None:
        """One row (the loop in this process)."""
        self._buf[self._n, 0] = t
        self._buf[self._n, 1:] = row
        self._n += 1
        if self._n == len(self._buf) or (self._n % 64 == 0 and wallclock.monotonic() - self._last >= self.FLUSH_WALL_S):
            self.flush()

    def add_block(self, times: np.ndarray, rows: np.ndarray) -> None:
        """Rows from the supervised worker."""
        done = 0
        while done < len(times):
            n = min(len(times) - done, len(self._buf) - self._n)
            self._buf[self._n:self._n + n, 0] = times[done:done + n]
            self._buf[self._n:self._n + n, 1:] = rows[done:done + n]
            self._n += n
            done += n
            if self._n == len(self._buf):
                self.flush()
        self.tick()

    def tick(self) -> None:
        """Flush what waits if it has waited FLUSH_WALL_S (the supervisor calls this while the
        worker is busy or hung, so the rows before a hang reach the disk too)."""
        if self._n and wallclock.monotonic() - self._last >= self.FLUSH_WALL_S:
            self.flush()

    def flush(self) -> None:
        self._last = wallclock.monotonic()
        if self.error is not None or not self._n:
            self._n = 0
            return
        block, self._n = self._buf[:self._n].copy(), 0
        try:
            self.writer.extend(block[:, 0], block[:, 1:])
            self.writer.flush()
        except OSError as err:
            self.error = err
            return
        self._unshown.append(block)
        if not self._holding:
            self.show()
        if self.on_flush is not None:
            self.on_flush(float(block[-1, 0]))

    def show(self) -> None:
        """The blocks written since the last call, to the observers and the metrics."""
        blocks, self._unshown = self._unshown, []
        for block in blocks:
            for rows in self._for_recording.add(block):
                self._record(rows)
            for rows in self._for_metrics.add(block):
                self._measure(rows)

    def _record(self, rows: np.ndarray) -> None:
        self.observers.rows(rows[:, 0], rows[:, 1:])

    def _measure(self, rows: np.ndarray) -> None:
        if self.metrics is None:
            return
        try:
            self.metrics.add(Results(rows[:, 0], {c: rows[:, j] for j, c in enumerate(self.writer.columns) if j}, self.units))
        except Exception as err:  # noqa: BLE001 - metrics of odd signals may be undefined; the trial goes on
            self.metrics_error, self.metrics = err, None

    def finish(self) -> None:
        """The rows written and still gathered, to the observers and the metrics (the trial's end)."""
        for take, consume in ((self._for_recording.take, self._record), (self._for_metrics.take, self._measure)):
            rows = take()
            if rows is not None:
                consume(rows)


def _close_showing(writer: ResultsWriter, sink: _TrialSink) -> OSError | None:
    """Complete the results file (in a thread: Arrow's encoding) while the observers and the
    metrics take the rows the sink holds (in this one); the OSError of the close, if any."""
    raised: list[BaseException] = []

    def close() -> None:
        try:
            writer.close()
        except BaseException as err:  # noqa: BLE001 - handed to the caller's thread below
            raised.append(err)

    closing = threading.Thread(target=close, name="hamr-cosim-results-close")
    closing.start()
    try:
        sink.show()
    finally:
        closing.join()
    if raised and not isinstance(raised[0], OSError):
        raise raised[0]
    return raised[0] if raised else None


class Master:
    def __init__(self, system: System, out_dir: Path, *, observers: Sequence[TrialObserver] = (),
                 progress: Callable[[float, float], None] | None = None, isolation: str | None = None):
        self.system, self.out, self.progress = system, Path(out_dir), progress
        self.observers = Observers(list(observers))
        self.sc = system.scenario
        self.isolation = isolation or self.sc.spec.master.isolation  # "process" (supervised) or "none"

    def run(self) -> RunResult:
        with stop.stop_signals():
            return self._run()

    def _run(self) -> RunResult:
        spec = self.sc.spec
        files = {"results": self.out / spec.output.results, "metrics": self.out / spec.output.metrics}
        write_metrics_json(files["metrics"], {"status": "running", "scenario": spec.name, "file": str(self.sc.file),
                                              **run_owner()}, reserve=True)
        units = self._units()
        writer = self._open_results(files["results"], units)
        self.observers.start(TrialStart(spec.name, self.out, self.sc, list(self.system.recorded), units,
                                        self.system.plan_file))
        sink = _TrialSink(writer, self.observers, max(1, round(spec.output.flush_s / spec.master.step)),
                          self._on_flush, TrialMetrics(self.sc), units)
        wall0 = wallclock.perf_counter()
        outcome = self._step(sink)
        status, failure = self._ending(outcome, sink, writer, files["results"])
        wall = wallclock.perf_counter() - wall0
        t0, duration = spec.master.start_time, self.sc.duration
        sim_end = writer.last_time if writer.last_time is not None else t0
        if self.progress is not None and status == "ok":
            self.progress(duration, duration)
        metrics = self._metrics(sink)
        notes = list(self.system.notes) + self._csv_export(files)
        full_disk = sink.error is not None
        self.observers.finish(TrialEnd(status, self._status_text(status, failure), sim_end, metrics, hurry=full_disk),
                              timeout_s=5.0 if full_disk else 120.0)  # a full disk: do not wait long
        files.update(self.observers.files())
        notes += self.observers.notes()
        doc = {
            "status": status,
            "scenario": spec.name,
            "file": str(self.sc.file),
            "failure": failure,
            "sim_time_s": sim_end - t0,
            "duration_s": duration,
            "wall_time_s": wall,
            "real_time_factor": (sim_end - t0) / wall if wall > 0 else None,
            "rows": writer.rows_written,
            "isolation": self.isolation,
            "loop": outcome.loop,
            **self.observers.summary(),
            "fmus": {n: {"fmu": str(r.path), "interface": r.interface, "fmi": r.fmi_major, "step_s": r.step,
                         "step_wall_s": outcome.step_wall.get(n, 0.0)}
                     for n, r in self.system.roles.items()},
            "metrics": metrics,
            "notes": notes,
        }
        try:
            write_metrics_json(files["metrics"], doc)
        except OSError as err:
            notes.append(f"metrics.json could not be written: {err.strerror or err}")
        return RunResult(status, self.out, sim_end - t0, wall, metrics, failure, files, notes)

    def _open_results(self, path: Path, units: dict) -> ResultsWriter:
        """The results file, its Real columns rounded to output.mantissa_bits, the others exact."""
        sysm = self.system
        exact = {f"{r}.{v}" for r, v in sysm.recorded if not is_float(sysm.roles[r].fmi_major, sysm.roles[r].variables[v].type)}
        return ResultsWriter(path, [f"{r}.{v}" for r, v in sysm.recorded], units,
                             mantissa_bits=self.sc.spec.output.mantissa_bits, exact=exact)

    def _on_flush(self, t: float) -> None:
        if self.progress is not None:
            self.progress(t - self.sc.spec.master.start_time, self.sc.duration)

    def _step(self, sink: _TrialSink):
        """The stepping loop, in a supervised worker or in this process, until the end, a failure or a stop."""
        workdir = Path(tempfile.mkdtemp(prefix="hamr-cosim-"))
        try:
            if self.isolation == "process":
                outcome = Supervised(self.system, Layout.of(self.system), sink, workdir,
                                     self.sc.spec.master.step_timeout_s).run()
            else:
                watch = Watch(lambda: stop.requested() is not None or sink.error is not None)
                outcome = step_loop(self.system, Layout.of(self.system), sink, watch, workdir)
            sink.hold()
            sink.flush()
        finally:
            # the stop flag is still installed: a Ctrl-C now only sets it, the clean-up completes
            shutil.rmtree(workdir, ignore_errors=True)
        return outcome

    @staticmethod
    def _ending(outcome, sink: _TrialSink, writer: ResultsWriter, results: Path) -> tuple[str, dict | None]:
        """The trial's status and failure: the loop's, unless the results could not be written
        (that fails it) or a stop signal ended it; the results file closed."""
        status, failure = outcome.status, outcome.failure
        if sink.error is not None:
            full = sink.error.errno == errno.ENOSPC or "errno 28" in str(sink.error)  # Arrow words it its own way
            reason = "no space left on the device" if full else (sink.error.strerror or str(sink.error))
            status, failure = "failed", {"fmu": None, "time": writer.last_time,
                                         "message": f"could not write {results}: {reason}. Fix: free space "
                                                    "there, or give the run another folder (--out)."}
        elif status == "interrupted":
            signum = stop.requested() or signal.SIGINT
            name = signal.Signals(signum).name
            failure = {"fmu": None, "time": writer.last_time, "signal": name,
                       "message": f"stopped by {'the user (Ctrl-C)' if signum == signal.SIGINT else name}",
                       **({"worker": failure["message"]} if failure else {})}
        error = _close_showing(writer, sink)
        if error is not None and status == "ok":
            status, failure = "failed", {"fmu": None, "time": writer.last_time,
                                         "message": f"could not write {results}: {error.strerror or error}"}
        return status, failure

    @staticmethod
    def _metrics(sink: _TrialSink) -> dict:
        """The trial's metrics from every row that reached the file (or why there are none)."""
        try:
            sink.finish()
            if sink.metrics_error is not None:
                raise sink.metrics_error
            return sink.metrics.result()
        except Exception as err:  # noqa: BLE001 - metrics of a partial run may be undefined
            return {"error": f"metrics could not be computed: {err}"}

    def _csv_export(self, files: dict) -> list[str]:
        """results.csv beside the Parquet file when [output] csv asks for it; the note if it failed."""
        if not (self.sc.spec.output.csv and files["results"].is_file()):
            return []
        try:
            files["csv"] = export_csv(files["results"])
        except (OSError, ValueError) as err:
            return [f"the CSV export could not be written: {getattr(err, 'strerror', None) or err}"]
        return []

    @staticmethod
    def _status_text(status: str, failure: dict | None) -> str:
        if status == "ok":
            return "run completed"
        if failure and failure.get("fmu"):
            return f"FMU '{failure['fmu']}' failed at t = {failure['time']:.6g} s: {failure['message']}"
        return str(failure["message"])

    def _units(self) -> dict:
        units = {}
        for r, v in self.system.recorded:
            u = self.system.roles[r].unit(v)
            units[f"{r}.{v}"] = {"unit": u.name, "si_factor": u.factor if u.exponents is not None else 1.0}
        return units
