"""Scenario files: schema (the co-simulation's and the planner's problem), loading and the checks
that need no FMU."""

from hamr_cosim.scenario.errors import ScenarioError
from hamr_cosim.scenario.loader import LoadedScenario, load_scenario, load_scenario_data
from hamr_cosim.scenario.schema import PlanScenario, PlanSpec, Scenario

__all__ = ["LoadedScenario", "PlanScenario", "PlanSpec", "Scenario", "ScenarioError", "load_scenario", "load_scenario_data"]
