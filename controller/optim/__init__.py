# The grasp-force optimizer: the paper's formulation and all of its algorithms (numpy and numba, no CAN).
"""Grasp force optimization by semidefinite embedding of friction cones."""

from .errors import GraspError, GraspFormatError, InfeasibleGraspError, MethodError
from .grasp import Contact, GraspProblem, build_grasp_matrix, grasp_from_dict, load_grasp
from .result import IterationRecord, OptimizerResult
from .solve import METHODS, solve, starting_point

__all__ = [
    "Contact", "GraspError", "GraspFormatError", "GraspProblem", "InfeasibleGraspError",
    "IterationRecord", "METHODS", "MethodError", "OptimizerResult", "build_grasp_matrix",
    "grasp_from_dict", "load_grasp", "solve", "starting_point",
]
