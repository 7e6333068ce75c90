"""The co-simulation master: scenario -> checked system -> stepped FMUs -> results, metrics, observers
(a whole trial, with its Rerun recording: `hamr_cosim.trial.run_scenario`)."""

from hamr_cosim.cosim.master import Master, RunFailure, RunResult, run_cosimulation, validate_scenario
from hamr_cosim.cosim.results import Results, read_results
from hamr_cosim.cosim.system import System, build_system

__all__ = ["Master", "Results", "RunFailure", "RunResult", "System", "build_system", "read_results",
           "run_cosimulation", "validate_scenario"]
