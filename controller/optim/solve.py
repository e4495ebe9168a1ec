# One entry point to every algorithm: start point, method dispatch, result.
"""``solve(problem, cost, method)`` for the methods of the paper.

methods: flow14, flow15, flow16 (gradient flows), rec17 (recursion (17)),
dikin (recursions (25) for Phi and (26) for Psi).
"""

from __future__ import annotations

import time

import numpy as np

from . import cone
from .compiled import CompiledDikin, CompiledFlow, CompiledRecursion, resolve_kernel
from .compiled import iterate as compiled_iterate
from .costs import make_cost
from .dikin import DikinRecursion
from .errors import MethodError
from .flows import FLOWS, GradientFlow
from .grasp import GraspProblem
from .iteration import iterate
from .phase_one import strictly_feasible_forces
from .projection import AffineSet
from .recursion import ProjectedGradientRecursion
from .result import OptimizerResult
from .scaling import scaling_for

METHODS = ("flow14", "flow15", "flow16", "rec17", "dikin")
#: Default stop: relative stationarity (:mod:`metric`), dimensionless.
DEFAULT_TOLERANCE = 1e-8
#: Default step limits: (17) converges linearly and slowly on ill-conditioned
#: weights; Dikin's damped steps need a few hundred iterations on them; the
#: flows' steps each cost six gradient evaluations.
DEFAULT_MAX_ITERATIONS = {"rec17": 20000, "dikin": 5000, "flow14": 5000,
                          "flow15": 5000, "flow16": 5000}
#: Default wall-clock limit of one solve, s: no new step starts after it.
DEFAULT_TIME_LIMIT = 10.0


def starting_point(problem: GraspProblem, affine: AffineSet) -> np.ndarray:
    """Strictly feasible forces (N, 3): the problem's initial forces moved
    onto the affine set (W c = -f_ext) if they are then strictly inside the
    cones, else the phase I point."""
    if problem.initial_forces is not None:
        projected = affine.project(problem.initial_forces.reshape(-1, 3))
        if cone.is_strictly_feasible(projected, problem.mu):
            return projected
    return strictly_feasible_forces(affine)


def solve(problem: GraspProblem, cost: str = "phi", method: str = "dikin", *,
          tolerance: float = DEFAULT_TOLERANCE, max_iterations: int | None = None,
          time_limit: float | None = DEFAULT_TIME_LIMIT, form: str = "reduced",
          start: np.ndarray | None = None, kernel: str | None = None) -> OptimizerResult:
    """Minimise ``cost`` ("phi" or "psi") over the grasp with ``method``.

    The problem is solved in normalised units (:mod:`scaling`) and the
    result given in the problem's. tolerance: relative stationarity
    (:mod:`metric`); time_limit: s of wall clock after which no new step
    starts (None: none). start: (3N,) strictly feasible forces in N; default
    :func:`starting_point`. form: "reduced" or "literal" projector (rec17
    and dikin). kernel: "compiled" (:mod:`compiled`: rec17, reduced dikin
    and the flows' right-hand sides; literal dikin runs the numpy reference
    either way) or "numpy" (the reference); None:
    :data:`compiled.default_kernel`. The kernels are compiled or loaded
    before the clock of ``time_limit`` starts. The result's stopping_reason
    says why it stopped.
    Raises GraspError subclasses for bad pairings or infeasible grasps.
    """
    if method not in METHODS:
        raise MethodError(f"method: must be one of {list(METHODS)}, got {method!r}")
    make_cost(cost, problem)  # refuses an unknown cost before any work
    kernel = resolve_kernel(kernel)
    scaling = scaling_for(problem, cost)
    normalised = scaling.normalise(problem)
    objective = make_cost(cost, normalised)
    affine = AffineSet(normalised)
    if method in FLOWS:
        flow = (CompiledFlow if kernel == "compiled" else GradientFlow)(method, objective, affine)
    initial = (starting_point(normalised, affine) if start is None
               else np.asarray(start, float).reshape(-1, 3) / scaling.force)
    limit = DEFAULT_MAX_ITERATIONS[method] if max_iterations is None else max_iterations
    compiled = kernel == "compiled" and (method == "rec17" or (method == "dikin" and form == "reduced"))
    if compiled:
        algorithm = (CompiledRecursion if method == "rec17" else CompiledDikin)(objective, affine, form)
    deadline = None if time_limit is None else time.perf_counter() + time_limit
    if method in FLOWS:
        return scaling.result(flow.run(initial, tolerance=tolerance, max_steps=limit, deadline=deadline))
    if compiled:
        return scaling.result(compiled_iterate(algorithm, initial, tolerance=tolerance, max_iterations=limit,
                                               method=method, deadline=deadline))
    algorithm = (ProjectedGradientRecursion if method == "rec17" else DikinRecursion)(objective, affine, form)
    return scaling.result(iterate(algorithm.step, objective, affine, initial, tolerance=tolerance,
                                  max_iterations=limit, method=method, deadline=deadline))
