"""Scenario files: schema, loading and the checks that need no FMU."""

from hamr_cosim.scenario.errors import ScenarioError
from hamr_cosim.scenario.loader import LoadedScenario, load_scenario, load_scenario_data
from hamr_cosim.scenario.schema import Scenario

__all__ = ["LoadedScenario", "Scenario", "ScenarioError", "load_scenario", "load_scenario_data"]
