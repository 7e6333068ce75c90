"""SSP 1.0 (System Structure and Parameterization): a scenario exported as an .ssp archive for
other FMI tools, and an .ssp archive (ours or another tool's) read as a scenario.

`export_ssp(scenario, out)` writes the archive; `load_ssp(path)` returns the `LoadedScenario`
(the scenario loader reads an .ssp path through `read_ssp_document`, so `run`, `validate`, the
planner and the recorder take an .ssp wherever they take a scenario TOML).
"""

from hamr_cosim.ssp.common import SCENARIO_ANNOTATION, MASTER_ANNOTATION
from hamr_cosim.ssp.read import load_ssp, read_ssp_document
from hamr_cosim.ssp.write import export_ssp

__all__ = ["MASTER_ANNOTATION", "SCENARIO_ANNOTATION", "export_ssp", "load_ssp", "read_ssp_document"]
