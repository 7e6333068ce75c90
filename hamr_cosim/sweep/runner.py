"""Run a sweep's trials on dask.distributed and keep its table.

    SWEEP/sweep.json              the sweep: base, sets, zip, perturbations, the trial list
    SWEEP/sweep.parquet           one row per finished trial (`hamr_cosim.sweep.table`)
    SWEEP/trials/<hash>/          each trial's run folder: scenario.toml (the expanded scenario),
                                  metrics.json, results.parquet, trial.rrd (as `hamr-cosim run` writes)

Trials run on a LocalCluster of worker processes (one thread each) or on the cluster of a
scheduler address.  A trial whose run folder already holds a final metrics.json ("ok" or
"failed") is not run again; "running" (its process killed), "killed" and "interrupted" ones are.
A failed trial is a row, never the end of the sweep: an FMU that crashes or hangs fails its trial
in the supervised process; a task that raises is retried once (`retries=1`); a Dask worker that
dies under a trial has the scheduler run it again elsewhere (up to
`distributed.scheduler.allowed-failures`, default 3, times), after which it is a "failed" row
saying so.  A stop request (Ctrl-C, SIGTERM, SIGHUP through `hamr_cosim.stop`, or a
KeyboardInterrupt) cancels the trials not started, asks the running ones to stop (they end
"interrupted", rows kept, and run again next time), writes the table of what finished and raises.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from hamr_cosim import stop
from hamr_cosim.atomic import write_atomic
from hamr_cosim.sweep.expand import SCENARIO_FILE, SweepSpec, Trial, expand, sweep_spec
from hamr_cosim.sweep.table import SWEEP_FILE, TABLE_FILE, SweepTable, trial_row, write_sweep_json
from hamr_cosim.sweep.worker import FINAL, run_trial

POLL_S = 0.25  # how often the client looks at the stop flag while it waits for trials
STOP_GRACE_S = 10.0  # running trials this long to end "interrupted" after a stop request, then killed (LocalCluster)
WORKER_CHECK_S = 2.0


class SweepError(Exception):
    """A sweep that cannot start (its folder is in use, the scheduler cannot be reached)."""


@dataclass
class SweepProgress:
    total: int  # trials in the sweep
    skipped: int  # finished in an earlier run of the sweep, not run again
    done: int = 0  # finished in this run
    ok: int = 0  # of all finished (skipped + done)
    failed: int = 0

    @property
    def to_run(self) -> int:
        return self.total - self.skipped


@dataclass
class SweepResult:
    out_dir: Path
    table: Path
    rows: list[dict]  # in the sweep's trial order
    ran: int
    skipped: int
    wall_time_s: float
    notes: list[str] = field(default_factory=list)

    @property
    def failed(self) -> int:
        return sum(r["status"] != "ok" for r in self.rows)

    @property
    def ok(self) -> bool:
        return self.failed == 0


def trial_dir(out_dir: str | Path, trial: Trial) -> Path:
    return (Path(out_dir) / "trials" / trial.hash).absolute()


def finished_document(run_dir: Path, trial: Trial) -> dict | None:
    """The trial's metrics.json if it is final ("ok"/"failed") and the folder holds this trial."""
    try:
        doc = json.loads((run_dir / trial.metrics_file).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("status") not in FINAL:
        return None
    return doc


def run_sweep(spec: SweepSpec | str | Path, out_dir: str | Path, *, workers: int = 2, scheduler: str | None = None,
              progress: Callable[[SweepProgress], None] | None = None, check_fmus: bool = True,
              no_worker_timeout_s: float = 120.0) -> SweepResult:
    """Expand and check the sweep (a ScenarioError before anything runs), run the trials that
    have not finished yet, and keep SWEEP/sweep.parquet and sweep.json up to date.  `workers`:
    the LocalCluster's worker processes; `scheduler`: the address of a running Dask scheduler
    (`tcp://HOST:8786`) to use instead.  Raises `stop.Interrupted` (KeyboardInterrupt as it
    came) after writing the table, if stopped."""
    wall0 = time.perf_counter()
    if not isinstance(spec, SweepSpec):
        spec = sweep_spec(spec)
    trials = expand(spec, check_fmus=check_fmus)
    out = Path(out_dir).absolute()
    keys = list(spec.sets) + [k for k in spec.perturb if k not in spec.sets]
    with _sweep_lock(out):
        table = SweepTable(out / TABLE_FILE, keys, {k: [t.values.get(k) for t in trials] for k in keys},
                           perturbed=list(spec.perturb))
        order = [t.hash for t in trials]
        status = {t.hash: "pending" for t in trials}
        todo: list[Trial] = []
        for t in trials:
            run_dir = trial_dir(out, t)
            doc = finished_document(run_dir, t)
            if doc is not None:
                table.add(trial_row(t.hash, run_dir, t.values, doc))
                status[t.hash] = doc["status"]
            else:
                todo.append(t)
                text = t.toml()
                path = run_dir / SCENARIO_FILE
                if not path.is_file() or path.read_text() != text:
                    write_atomic(path, text)
        counts = SweepProgress(len(trials), len(trials) - len(todo))
        counts.ok = sum(r["status"] == "ok" for r in table.rows.values())
        counts.failed = len(table.rows) - counts.ok
        meta = {"version": 1, **spec.to_json(), "created_utc": _now(), "out_dir": str(out),
                "trials": [{**t.to_json(), "run_dir": str(trial_dir(out, t))} for t in trials]}

        def save(final: dict | None = None) -> None:
            table.write(order)
            for entry in meta["trials"]:
                entry["status"] = status[entry["trial"]]
            doc = {**meta, "summary": {"trials": len(trials), "skipped": counts.skipped, "ran": counts.done,
                                       "ok": counts.ok, "failed": counts.failed,
                                       "not_finished": len(trials) - len(table.rows), **(final or {})}}
            write_sweep_json(out / SWEEP_FILE, doc)

        save()
        if progress is not None:
            progress(counts)
        notes: list[str] = []
        if todo:
            try:
                _run_trials(todo, out, table, status, counts, save, progress, workers, scheduler, no_worker_timeout_s, notes)
            except BaseException as err:
                save({"stopped_by": type(err).__name__, "wall_time_s": time.perf_counter() - wall0})
                raise
        save({"wall_time_s": time.perf_counter() - wall0})
        rows = [table.rows[h] for h in order if h in table.rows]
        return SweepResult(out, out / TABLE_FILE, rows, counts.done, counts.skipped, time.perf_counter() - wall0, notes)


def _run_trials(todo, out, table, status, counts, save, progress, workers, scheduler, no_worker_timeout_s, notes) -> None:
    stop.check()  # a stop requested while the sweep was checked: no cluster is started
    with _dask(workers, scheduler) as (client, local):
        futures = {}
        for t in todo:
            run_dir = trial_dir(out, t)
            # the key names the trial and the folder: two sweeps of the same trial on one cluster are two tasks
            key = f"hamr-trial-{t.hash}-{hashlib.sha256(str(run_dir).encode()).hexdigest()[:8]}"
            futures[client.submit(run_trial, t.toml(), str(run_dir), t.metrics_file, key=key, retries=1, pure=False)] = t
        pending = set(futures)
        workers_seen = next_check = time.monotonic()

        def finish(t: Trial, doc: dict) -> None:
            table.add(trial_row(t.hash, trial_dir(out, t), t.values, doc))
            status[t.hash] = doc["status"]
            counts.done += 1
            counts.ok += doc["status"] == "ok"
            counts.failed += doc["status"] != "ok"

        try:
            while pending:
                done = {f for f in pending if f.done()}  # the futures' state, kept by the client's own thread
                pending -= done
                for fut in done:
                    t = futures[fut]
                    doc = _outcome(fut, trial_dir(out, t), t)
                    if doc.get("status") in FINAL:
                        _keep_metrics(trial_dir(out, t) / t.metrics_file, doc)
                        finish(t, doc)
                    else:  # "interrupted": not finished, run again next time
                        status[t.hash] = str(doc.get("status"))
                if done:
                    save()
                    if progress is not None:
                        progress(counts)
                now = time.monotonic()
                if pending and now >= next_check:
                    next_check = now + WORKER_CHECK_S
                    if client.nthreads():
                        workers_seen = now
                    elif now - workers_seen > no_worker_timeout_s:  # nothing will ever run them
                        client.cancel(list(pending))
                        for fut in pending:
                            finish(futures[fut], _failed(f"no Dask worker was connected for {no_worker_timeout_s:g} s: "
                                                         "the trial never ran"))
                        notes.append(f"no Dask worker for {no_worker_timeout_s:g} s: {len(pending)} trials not run")
                        pending = set()
                        save()
                        if progress is not None:
                            progress(counts)
                stop.check()
                if not done:
                    time.sleep(POLL_S)
        except BaseException:
            _stop_running(client, local, [f for f in pending if not f.done()])
            for fut in pending:  # what finished before the stop, or within its grace, is kept
                t = futures[fut]
                doc = fut.result() if fut.status == "finished" else finished_document(trial_dir(out, t), t)
                if doc is not None and doc.get("status") in FINAL:
                    finish(t, doc)
            raise


def _outcome(fut, run_dir: Path, trial: Trial) -> dict:
    """The trial's metrics.json document, or a "failed" one saying why there is none."""
    if fut.status == "finished":
        try:
            return fut.result()
        except Exception as err:  # noqa: BLE001 - a result that cannot be fetched
            return _failed(f"the trial's result could not be fetched: {type(err).__name__}: {err}")
    try:
        err = fut.exception()
    except Exception as e:  # noqa: BLE001 - cancelled or lost by the scheduler
        err = e
    from distributed import KilledWorker

    if isinstance(err, KilledWorker):
        from hamr_cosim.cosim.runfolder import settle_killed

        settle_killed(run_dir / trial.metrics_file, run_dir / trial.scenario.spec.output.results)
        return _failed("the Dask worker process running the trial died, as many times as the scheduler tries a task "
                       f"again (distributed.scheduler.allowed-failures): {err}")
    return _failed(f"the trial raised {type(err).__name__}: {err} (also when retried)")


def _keep_metrics(path: Path, doc: dict) -> None:
    """A worker on another machine without the sweep folder shared wrote metrics.json there: the
    client keeps a copy where it sees the folder, so a rerun skips the trial (and a report finds it).
    A "failed" document of a dead worker is not written: the trial's own ("running", "killed") stays."""
    if path.is_file() or not doc.get("file"):  # "file": a document of the trial itself, not of its absence
        return
    from hamr_cosim.cosim.runfolder import write_metrics_json

    try:
        write_metrics_json(path, doc)
    except OSError:
        pass


def _failed(message: str) -> dict:
    return {"status": "failed", "metrics": {}, "failure": {"fmu": None, "time": None, "message": message}}


def _stop_running(client, local, pending) -> None:
    """Cancel the trials not started; ask the running ones to stop (they end "interrupted",
    rows kept); on a LocalCluster, kill the workers whose trial has not stopped within
    STOP_GRACE_S (the cluster is closed next)."""
    from hamr_cosim.sweep import worker as w

    keys = {f.key for f in pending}
    try:
        busy = [addr for addr, ks in client.processing().items() if keys & set(ks)]
        client.cancel(pending)
        if busy:
            client.run(w.request_stop, workers=busy, on_error="ignore")
            deadline = time.monotonic() + STOP_GRACE_S
            while busy and time.monotonic() < deadline:
                time.sleep(0.2)
                state = client.run(w.busy, workers=busy, on_error="ignore")
                busy = [addr for addr, b in state.items() if b is True]
            if busy and local:
                client.run(w.kill_self, workers=busy, wait=False, on_error="ignore")
    except Exception:  # noqa: BLE001 - the cluster is going away: closing it ends what is left
        pass


@contextmanager
def _dask(workers: int, scheduler: str | None):
    """A Client of the given scheduler, or of a new LocalCluster (closed after)."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="10s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as err:
            raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: {err}. Fix: start it (`dask scheduler`) "
                             "and its workers (`dask worker ADDRESS --nthreads 1`), or drop --scheduler for a local "
                             "cluster.") from None
        try:
            yield client, False
        finally:
            client.close()
        return
    if workers < 1:
        raise SweepError(f"--workers {workers}: a sweep needs at least one worker process.")
    with _sigint_ignored_by_children():
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.CRITICAL, preload=["hamr_cosim.sweep.worker"])
    try:
        client = Client(cluster, set_as_default=False)
        try:
            yield client, True
        finally:
            client.close()
    finally:
        cluster.close()


@contextmanager
def _sigint_ignored_by_children():
    """SIGINT ignored while the LocalCluster starts its worker processes: they inherit that (an
    ignored signal survives exec), so a terminal's Ctrl-C, which reaches the whole process group,
    does not kill them with a traceback each; a worker the nanny restarts later ignores it from
    the preload (`worker.dask_setup`).  A Ctrl-C in the second this takes is lost."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous if previous is not None else signal.SIG_DFL)


@contextmanager
def _sweep_lock(out: Path):
    """One sweep at a time in a sweep folder (two would run, and write, the same trials)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / ".sweep.lock"
    f = open(path, "a+")
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            raise SweepError(f"another sweep is running in {out} ({f.read().strip() or 'unknown process'}). Fix: wait for "
                             "it, or give this sweep another --out folder.") from None
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()}\n")
        f.flush()
        yield
    finally:
        f.close()


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")
