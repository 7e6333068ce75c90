"""What runs on a Dask worker: one trial (`run_trial`), and the worker's set-up (`dask_setup`,
loaded with `--preload hamr_cosim.sweep.worker`; our LocalCluster preloads it).

A trial is `hamr_cosim.trial.run_scenario` of the trial's expanded scenario in its own run
folder, so it is the same as `hamr-cosim run` of that file: the FMUs run in a supervised child
process (a crash or hang of an FMU is a "failed" trial), metrics.json is written in every case.
"""

from __future__ import annotations

import json
import multiprocessing
import signal
import threading
from pathlib import Path

# Trials in one worker process run one at a time: the master's stop flag and the FMUs' working
# folders are per process (start workers with one thread: `dask worker ADDRESS --nthreads 1`).
_ONE_TRIAL = threading.Lock()
FINAL = ("ok", "failed")  # statuses a rerun keeps; "running", "killed", "interrupted" are run again


def dask_setup(worker) -> None:  # pragma: no cover - runs in the worker processes
    """Dask's preload hook.  A terminal's Ctrl-C reaches the whole process group, the workers of
    a LocalCluster too: they ignore it, and the client stops the sweep (cancels, asks running
    trials to stop, closes the cluster)."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: nothing to change
        pass


def _allow_children() -> None:
    """Dask's worker processes are daemonic, and a daemonic process may not start a
    multiprocessing child — the supervised process that runs the trial's FMUs.  That child is
    killed with this process anyway (PR_SET_PDEATHSIG, `cosim/supervisor.py`), which is what the
    daemonic flag is for."""
    process = multiprocessing.current_process()
    if process.daemon:
        process._config["daemon"] = False  # the documented `daemon` setter refuses a started process


def run_trial(scenario_text: str, run_dir: str, metrics_file: str = "metrics.json") -> dict:
    """Run one trial (its expanded scenario TOML) in `run_dir` and return its metrics.json
    document.  A scenario the run refuses (a heuristic gait or a plan that cannot be made) is a
    "failed" document, written to metrics.json like any failure."""
    from hamr_cosim import stop
    from hamr_cosim.atomic import write_atomic
    from hamr_cosim.trial import run_scenario
    from hamr_cosim.cosim.runfolder import write_metrics_json
    from hamr_cosim.scenario.errors import ScenarioError
    from hamr_cosim.sweep.expand import SCENARIO_FILE

    with _ONE_TRIAL:
        _allow_children()
        stop.clear()  # a stop request of an earlier sweep (see runner._ask_to_stop) is not this trial's
        out = Path(run_dir)
        out.mkdir(parents=True, exist_ok=True)
        path = out / SCENARIO_FILE
        try:
            same = path.read_text() == scenario_text
        except OSError:
            same = False
        if not same:  # the client wrote it already where the folder is shared
            write_atomic(path, scenario_text)
        metrics = out / metrics_file
        try:
            result = run_scenario(path, out)
        except ScenarioError as err:
            doc = {"status": "failed", "scenario": None, "file": str(path), "metrics": {},
                   "failure": {"fmu": None, "time": None, "message": str(err)}}
            write_metrics_json(metrics, doc)
            return doc
        except stop.Interrupted as err:  # asked to stop before the trial started
            return {"status": "interrupted", "file": str(path), "metrics": {},
                    "failure": {"fmu": None, "time": None, "message": f"stopped ({err.name}) before it started"}}
        try:
            return json.loads(metrics.read_text())
        except (OSError, ValueError):
            return {"status": result.status, "file": str(path), "metrics": result.metrics, "failure": result.failure,
                    "notes": list(result.notes)}


def request_stop() -> bool:
    """Run on a worker (`Client.run`): the trial it is running stops at its next master step, as
    after Ctrl-C (status "interrupted", rows kept)."""
    from hamr_cosim import stop

    stop.request(signal.SIGINT)
    return True


def busy() -> bool:
    """Run on a worker (`Client.run`, in its event loop, beside the trial's thread): whether a
    trial is running in this process."""
    return _ONE_TRIAL.locked()


def kill_self() -> None:  # pragma: no cover - ends the process it runs in
    """Run on a LocalCluster worker whose trial did not stop when asked: end the process now
    (the trial's FMU process dies with it; its run folder is settled as "killed" and run again
    by the next sweep)."""
    import os

    os.kill(os.getpid(), signal.SIGKILL)
