"""Gait generators: heuristic open-loop drives (the planner's initial guesses and the baselines).
Their plan files are read and written by hamr_cosim.planfile."""

from hamr_cosim.gaits.heuristic import (
    HeuristicTrajectory,
    actuator_gains,
    heuristic_jump,
    heuristic_trot,
)

__all__ = ["HeuristicTrajectory", "actuator_gains", "heuristic_jump", "heuristic_trot"]
