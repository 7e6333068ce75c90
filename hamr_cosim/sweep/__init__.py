"""Parameter sweeps and robustness sweeps of a scenario on dask.distributed (`hamr-cosim sweep`).

From Python (a notebook)::

    from hamr_cosim.sweep import sweep_spec, run_sweep, read_table

    spec = sweep_spec("scenarios/trot_10hz_cardstock_heuristic.toml",
                      sets=["gains.Kp_swing=0,2.5,5", "surface.mu=0.29,0.51"])
    result = run_sweep(spec, "runs/sweep_kp_mu", workers=2)   # or scheduler="tcp://HOST:8786"
    read_table("runs/sweep_kp_mu").to_pandas()

`expand(spec)` lists the trials (each checked like a scenario) without running them.
"""

from hamr_cosim.sweep.expand import SweepSpec, Trial, expand, read_sweep_file, scenario_with, sweep_spec, write_scenario_with
from hamr_cosim.sweep.runner import SweepError, SweepProgress, SweepResult, run_sweep
from hamr_cosim.sweep.table import read_table

__all__ = ["SweepError", "SweepProgress", "SweepResult", "SweepSpec", "Trial", "expand", "read_sweep_file",
           "read_table", "run_sweep", "scenario_with", "sweep_spec", "write_scenario_with"]
