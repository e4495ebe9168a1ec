# One entry point to every algorithm: start point, method dispatch, result.
"""``solve(problem, cost, method)`` for the methods of the paper.

methods: flow14, flow15, flow16 (gradient flows), rec17 (recursion (17)),
dikin (recursions (25) for Phi and (26) for Psi), newton (projected Newton
with the exact Hessian, both costs; beyond the paper, :mod:`newton`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from . import cone
from .compiled import CompiledDikin, CompiledFlow, CompiledNewton, CompiledRecursion, resolve_kernel
from .compiled import iterate as compiled_iterate
from .costs import COSTS, Cost, make_cost
from .dikin import DikinRecursion
from .errors import MethodError
from .flows import FLOWS, GradientFlow
from .grasp import GraspProblem
from .iteration import iterate
from .line_search import minimize_on_line
from .newton import NewtonRecursion
from .phase_one import strictly_feasible_forces
from .projection import AffineSet
from .recursion import ProjectedGradientRecursion
from .result import OptimizerResult
from .scaling import scaling_for

METHODS = ("flow14", "flow15", "flow16", "rec17", "dikin", "newton")
#: Default stop: relative stationarity (:mod:`metric`), dimensionless.
DEFAULT_TOLERANCE = 1e-8
#: Default step limits: (17) converges linearly and slowly on ill-conditioned
#: weights; Dikin's damped steps need a few hundred iterations on them; the
#: flows' steps each cost six gradient evaluations; Newton converges
#: quadratically once close (a few tens of steps at most).
DEFAULT_MAX_ITERATIONS = {"rec17": 20000, "dikin": 5000, "flow14": 5000,
                          "flow15": 5000, "flow16": 5000, "newton": 500}
#: Default wall-clock limit of one solve, s: no new step starts after it.
DEFAULT_TIME_LIMIT = 10.0
#: Initial forces whose cost is this many times (|phase I's cost| + 1) above
#: phase I's are pulled in first (:func:`start_with_origin`); the first-order
#: methods would need tens of thousands of steps to come in from them.
PULL_IN_FACTOR = 1e3


def starting_point(problem: GraspProblem, affine: AffineSet, kernel: str | None = None,
                   cost: Cost | None = None) -> np.ndarray:
    """Strictly feasible forces (N, 3): :func:`start_with_origin`'s point."""
    return start_with_origin(problem, affine, kernel, cost)[0]


def start_with_origin(problem: GraspProblem, affine: AffineSet, kernel: str | None = None,
                      cost: Cost | None = None) -> tuple[np.ndarray, str]:
    """Strictly feasible forces (N, 3) and where they come from
    (:data:`result.START_ORIGINS`): the problem's initial forces moved onto
    the affine set (W c = -f_ext) if they are then strictly inside the
    cones, else the phase I point (its Newton steps on ``kernel``, None: the
    process default). Given ``cost``, initial forces whose cost exceeds
    that of the phase I point c0 by more than PULL_IN_FACTOR times
    ``|cost(c0)| + 1`` are pulled in: moved along the line towards c0 to
    its lowest cost (:func:`line_search.minimize_on_line`; the direction
    descends, the cost being convex), "pulled_in"."""
    if problem.initial_forces is not None:
        projected = affine.project(problem.initial_forces.reshape(-1, 3))
        if cone.is_strictly_feasible(projected, problem.mu):
            if cost is None:
                return projected, "given"
            start_cost = cost.value(projected)
            # the test below implies start_cost > PULL_IN_FACTOR (c + F (|c| + 1) >= F for every c and F >= 1):
            # a start under it keeps phase I's solve out of the warm path
            if not start_cost > PULL_IN_FACTOR:
                return projected, "given"
            centre = strictly_feasible_forces(affine, kernel)
            centre_cost = cost.value(centre)
            if not start_cost - centre_cost > PULL_IN_FACTOR * (abs(centre_cost) + 1.0):
                return projected, "given"
            direction = centre - projected
            return projected + minimize_on_line(cost.line(projected, direction)) * direction, "pulled_in"
    return strictly_feasible_forces(affine, kernel), "phase_one"


def solve(problem: GraspProblem, cost: str = "phi", method: str = "dikin", *,
          tolerance: float = DEFAULT_TOLERANCE, max_iterations: int | None = None,
          time_limit: float | None = DEFAULT_TIME_LIMIT, form: str = "reduced",
          start: np.ndarray | None = None, kernel: str | None = None) -> OptimizerResult:
    """Minimise ``cost`` ("phi" or "psi") over the grasp with ``method``.

    The problem is solved in normalised units (:mod:`scaling`) and the
    result given in the problem's. tolerance: relative stationarity
    (:mod:`metric`); time_limit: s of wall clock after which no new step
    starts (None: none). start: (3N,) strictly feasible forces in N; default
    :func:`start_with_origin` (which pulls in initial forces far above
    phase I's point; the result's ``start`` says where it began). form: "reduced" or "literal" projector (rec17
    and dikin; newton: reduced only). kernel: "compiled" (:mod:`compiled`:
    rec17, reduced dikin, newton and the flows' right-hand sides; literal
    dikin runs the numpy reference either way) or "numpy" (the reference); None:
    :data:`compiled.default_kernel`. The kernels are compiled or loaded
    before the clock of ``time_limit`` starts. The result's stopping_reason
    says why it stopped.
    Raises GraspError subclasses for bad pairings or infeasible grasps.
    """
    return prepare(problem, cost, method, form=form, start=start, kernel=kernel).run(
        tolerance=tolerance, max_iterations=max_iterations, time_limit=time_limit)


class PreparedSolve:
    """A solve's set-up done (units, affine set, cost, start point, the
    algorithm with its buffers): :meth:`run` is the iterations alone."""

    def __init__(self, problem: GraspProblem, cost: str, method: str, form: str, start: np.ndarray | None,
                 kernel: str | None):
        if method not in METHODS:
            raise MethodError(f"method: must be one of {list(METHODS)}, got {method!r}")
        if cost not in COSTS:  # refused before any work
            raise MethodError(f"cost: must be one of {sorted(COSTS)}, got {cost!r}")
        kernel = resolve_kernel(kernel)
        self.method = method
        self.scaling = scaling_for(problem, cost)
        normalised = self.scaling.normalise(problem)
        self.objective = objective = make_cost(cost, normalised)
        self.affine = affine = AffineSet(normalised)
        if method in FLOWS:
            self.flow = (CompiledFlow if kernel == "compiled" else GradientFlow)(method, objective, affine)
        if start is None:
            self.initial, self.start = start_with_origin(normalised, affine, kernel, objective)
        else:
            self.initial, self.start = np.asarray(start, float).reshape(-1, 3) / self.scaling.force, "given"
        self.compiled = kernel == "compiled" and (method in ("rec17", "newton")
                                                  or (method == "dikin" and form == "reduced"))
        if self.compiled:
            self.algorithm = {"rec17": CompiledRecursion, "dikin": CompiledDikin,
                              "newton": CompiledNewton}[method](objective, affine, form)
        elif method not in FLOWS:
            self.algorithm = {"rec17": ProjectedGradientRecursion, "dikin": DikinRecursion,
                              "newton": NewtonRecursion}[method](objective, affine, form)

    def run(self, *, tolerance: float = DEFAULT_TOLERANCE, max_iterations: int | None = None,
            time_limit: float | None = DEFAULT_TIME_LIMIT) -> OptimizerResult:
        """Iterate from the start point (as :func:`solve`); the result in the problem's units."""
        method = self.method
        limit = DEFAULT_MAX_ITERATIONS[method] if max_iterations is None else max_iterations
        deadline = None if time_limit is None else time.perf_counter() + time_limit
        if method in FLOWS:
            result = self.flow.run(self.initial, tolerance=tolerance, max_steps=limit, deadline=deadline)
        elif self.compiled:
            result = compiled_iterate(self.algorithm, self.initial, tolerance=tolerance, max_iterations=limit,
                                      method=method, deadline=deadline)
        else:
            floor_test = self.algorithm.at_rounding_floor if method == "rec17" else None
            result = iterate(self.algorithm.step, self.objective, self.affine, self.initial, tolerance=tolerance,
                             max_iterations=limit, method=method, deadline=deadline, at_rounding_floor=floor_test)
        return dataclasses.replace(self.scaling.result(result), start=self.start)


def prepare(problem: GraspProblem, cost: str = "phi", method: str = "dikin", *, form: str = "reduced",
            start: np.ndarray | None = None, kernel: str | None = None) -> PreparedSolve:
    """The set-up of :func:`solve` (same arguments), to run or time apart from it."""
    return PreparedSolve(problem, cost, method, form, start, kernel)
