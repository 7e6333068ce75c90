"""SSP 1.0 (System Structure and Parameterization): a scenario exported as an .ssp archive for
other FMI tools (`export_ssp`, here), and an .ssp archive (ours or another tool's) read as a
scenario (`hamr_cosim.scenario.ssp_archive`: the scenario loader reads an .ssp path through it, so
`run`, `validate`, the planner and the recorder take an .ssp wherever they take a scenario TOML).

`load_ssp(path)` returns the checked `LoadedScenario` of an archive.
"""

from pathlib import Path

from hamr_cosim.scenario.loader import LoadedScenario, load_scenario
from hamr_cosim.scenario.ssp_archive import MASTER_ANNOTATION, SCENARIO_ANNOTATION, read_ssp_document
from hamr_cosim.ssp.write import export_ssp


def load_ssp(path: str | Path) -> LoadedScenario:
    """The scenario an SSP archive describes, every check of a scenario file done (ScenarioError)."""
    return load_scenario(path)


__all__ = ["MASTER_ANNOTATION", "SCENARIO_ANNOTATION", "export_ssp", "load_ssp", "read_ssp_document"]
