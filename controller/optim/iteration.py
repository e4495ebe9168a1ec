# The shared loop of the recursions (17), (25) and (26): stop tests and history.
"""Drive a step map ``c_k -> c_{k+1}`` until it converges, runs out of
iterations or passes a deadline, recording every iterate."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from . import cone
from .costs import Cost
from .metric import constrained_gradient
from .projection import AffineSet
from .result import CONVERGED_REASONS, IterationRecord, OptimizerResult

#: A step: (forces (N, 3), gradient blocks (N, 3, 3), force gradient (N, 3))
#: -> (new forces (N, 3), step size alpha, cost change).
StepMap = Callable[[np.ndarray, np.ndarray, np.ndarray], "tuple[np.ndarray, float, float]"]
#: A method's floor test: forces (N, 3) -> whether a step from them that fails
#: to lower the cost failed on rounding (the point is at the method's floor).
FloorTest = Callable[[np.ndarray], bool]


def stop_reason(measure, tolerance: float, iterations: int, max_iterations: int, deadline: float | None,
                clock: Callable[[], float]) -> str | None:
    """Why the loop stops before another step ("converged", "max_iterations"
    or "time_limit"), or None to go on; ``measure`` has ``converged(tolerance)``."""
    if measure.converged(tolerance):
        return "converged"
    if iterations >= max_iterations:
        return "max_iterations"
    if deadline is not None and clock() >= deadline:
        return "time_limit"
    return None


def failed_step_reason(forces: np.ndarray, at_rounding_floor: FloorTest | None) -> str:
    """Why the loop stops when the step from forces (N, 3) does not lower
    the cost: "rounding_floor" if the method's floor test says that its
    descent there is below the rounding of its own slope, else "stalled"."""
    return "rounding_floor" if at_rounding_floor is not None and at_rounding_floor(forces) else "stalled"


def iterate(step: StepMap, cost: Cost, affine: AffineSet, start: np.ndarray, *,
            tolerance: float, max_iterations: int, method: str,
            deadline: float | None = None, at_rounding_floor: FloorTest | None = None,
            clock: Callable[[], float] = time.perf_counter) -> OptimizerResult:
    """Run ``step`` from a strictly feasible ``start`` (N, 3).

    Converged when the stationarity (:mod:`metric`, relative) is at most
    ``tolerance``, or the iterate's rounding floor if that is larger; a step
    that does not lower the cost is refused, so the cost never increases,
    and ends the run: "rounding_floor" (converged) when
    ``at_rounding_floor`` (the method's floor test, e.g.
    :meth:`recursion.ProjectedGradientRecursion.at_rounding_floor`; None:
    the method has none) holds at the iterate, else "stalled".
    ``deadline`` is a time on ``clock`` (s) after which no new step starts
    ("time_limit").
    """
    forces = start
    value = cost.value(forces)
    gradient = cost.euclidean_gradient(forces)
    force_gradient = cone.force_gradient(gradient, cost.mu)
    measure = constrained_gradient(cost, affine, forces)
    history = [IterationRecord(value, 0.0, forces.copy(), measure.stationarity)]
    iterations = 0
    while True:
        reason = stop_reason(measure, tolerance, iterations, max_iterations, deadline, clock)
        if reason is not None:
            break
        candidate, alpha, change = step(forces, gradient, force_gradient)
        if not change < 0:
            reason = failed_step_reason(forces, at_rounding_floor)
            break
        forces, value = candidate, value + change
        iterations += 1
        gradient = cost.euclidean_gradient(forces)
        force_gradient = cone.force_gradient(gradient, cost.mu)
        measure = constrained_gradient(cost, affine, forces)
        history.append(IterationRecord(value, alpha, forces.copy(), measure.stationarity))
    return OptimizerResult(forces.ravel().copy(), cost.value(forces), iterations, reason in CONVERGED_REASONS,
                           reason, method, cost.name, history)
