"""A whole trial: the co-simulation (`hamr_cosim.cosim`) with its Rerun recording (`hamr_cosim.viz`).

    from hamr_cosim import trial
    result = trial.run_scenario("scenarios/trot_10hz_cardstock.toml", "runs/trot")
    result.files["rrd"]       # runs/trot/trial.rrd: `rerun runs/trot/trial.rrd`

The co-simulation master knows no recorder; this is where the recorder is handed to it as an
observer (`hamr_cosim.cosim.observer`), with its options given explicitly.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

from hamr_cosim.cosim.master import RunResult, run_cosimulation
from hamr_cosim.cosim.observer import TrialObserver
from hamr_cosim.viz.recorder import RerunRecorder, VizOptions


def run_scenario(path: str | Path, out_dir: str | Path | None = None, *, live: bool | str = False,
                 viz: VizOptions | None = None, observers: Sequence[TrialObserver] = (),
                 progress: Callable[[float, float], None] | None = None, isolation: str | None = None) -> RunResult:
    """Run a scenario file (TOML or .ssp): metrics.json, the results (Parquet) and trial.rrd in
    out_dir (default runs/<scenario name>).

    live: False (trial.rrd only), True (spawn a local Rerun viewer too) or a running viewer's gRPC
    URL; viz: the recording's options (3-D frame rate, plan ghost, robot description); observers:
    more consumers of the trial, after the recorder.  Raises ScenarioError before anything runs for a
    bad scenario, `stop.Interrupted` for a stop request before the trial starts."""
    recorder = RerunRecorder(viz, live=live)
    return run_cosimulation(path, out_dir, observers=[recorder, *observers], progress=progress, isolation=isolation)
