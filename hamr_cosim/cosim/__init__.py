"""The co-simulation master: scenario -> checked system -> stepped FMUs -> results, recording, metrics."""

from hamr_cosim.cosim.master import Master, RunFailure, RunResult, run_scenario, validate_scenario
from hamr_cosim.cosim.results import Results, read_results
from hamr_cosim.cosim.system import System, build_system

__all__ = ["Master", "Results", "RunFailure", "RunResult", "System", "build_system", "read_results",
           "run_scenario", "validate_scenario"]
