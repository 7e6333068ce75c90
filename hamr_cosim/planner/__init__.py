"""Variational contact-implicit trajectory planner (paper Sec. II-D, III): periodic gaits and the
vertical jump as NLPs (eq. 15) in CasADi, solved with IPOPT; plans as files for the controller FMU.

    from hamr_cosim.planner import plan_scenario
    from hamr_cosim.scenario import load_scenario

    problem = load_scenario("scenarios/gait-10hz-cardstock.toml").planning_problem()
    plan, path = plan_scenario(problem)

The problem's schema (`PlanSpec`, `PlanScenario`) is the scenario package's: the planner reads no files.
"""

from hamr_cosim.planner.api import make_plan, plan_scenario

__all__ = ["make_plan", "plan_scenario"]
