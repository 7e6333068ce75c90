"""Gait generators: heuristic open-loop drives (the planner's initial guesses and the baselines)."""

from hamr_cosim.gaits.heuristic import (
    HeuristicTrajectory,
    actuator_gains,
    heuristic_jump,
    heuristic_trot,
    read_plan_csv,
    write_plan_csv,
)

__all__ = ["HeuristicTrajectory", "actuator_gains", "heuristic_jump", "heuristic_trot", "read_plan_csv", "write_plan_csv"]
