"""Variational contact-implicit trajectory planner (paper Sec. II-D, III): periodic gaits and the
vertical jump as NLPs (eq. 15) in CasADi, solved with IPOPT; plans as files for the controller FMU.

    from hamr_cosim.planner import plan_scenario
    plan, path = plan_scenario("scenarios/gait-10hz-cardstock.toml")
"""

from hamr_cosim.planner.api import make_plan, plan_scenario
from hamr_cosim.planner.spec import PlanScenario, PlanSpec, ScenarioError, load_scenario

__all__ = ["PlanScenario", "PlanSpec", "ScenarioError", "load_scenario", "make_plan", "plan_scenario"]
