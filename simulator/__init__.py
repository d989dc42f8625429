"""softbend simulator: the reduced nonlinear FE model of the actuator. Knows nothing of the rig.

Public API: Design, DesignError, solve_path, blocking_force, PathResult, PathPoint.
"""

from simulator.design import Design, DesignError
from simulator.path import PathPoint, PathResult, blocking_force, solve_path

__all__ = ["Design", "DesignError", "PathPoint", "PathResult", "blocking_force", "solve_path"]
