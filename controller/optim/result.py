# Result and per-iteration history of an optimizer run.
"""What every algorithm returns, in the manner of pymanopt's OptimizerResult."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Why a solve stopped: "converged" (the tolerance reached), "rounding_floor"
#: (no step lowers the cost, at a point whose stationarity the method cannot
#: resolve in floating point: converged too), "stalled" (no step lowers the
#: cost, above that floor), "max_iterations", "time_limit".
STOP_REASONS = ("converged", "rounding_floor", "stalled", "max_iterations", "time_limit")
#: The stop reasons of a converged result.
CONVERGED_REASONS = ("converged", "rounding_floor")
#: Where a solve started: "phase_one" (phase I's point), "given" (the
#: problem's initial forces or the caller's start, as they were), "pulled_in"
#: (the initial forces, far above phase I's point in cost, first moved
#: towards it: :func:`solve.starting_point`).
START_ORIGINS = ("phase_one", "given", "pulled_in")


@dataclass(frozen=True)
class IterationRecord:
    """One iterate (iteration 0 is the start point).

    cost: cost value at the iterate.
    alpha: step size that produced it (0 for the start; the integration
    step in s for the flows).
    forces: (N, 3) contact forces in N, normal first.
    stationarity: the relative stationarity there (:mod:`metric`), the
    quantity the stopping rule compares with the tolerance.
    """

    cost: float
    alpha: float
    forces: np.ndarray
    stationarity: float

    @property
    def normal_forces(self) -> np.ndarray:
        """(N,) normal forces c_i1 in N."""
        return self.forces[:, 0]


@dataclass
class OptimizerResult:
    """Outcome of one solve.

    forces: (3N,) contact forces in N, contact by contact, normal first.
    iterations: recursion steps, or accepted integration steps for a flow.
    stopping_reason: one of STOP_REASONS: "converged" (stationarity at most
    the tolerance), "rounding_floor" (no step lowers the cost, and the
    method's own stationarity is at its rounding floor: converged),
    "stalled" (no step lowers the cost, above that floor),
    "max_iterations" or "time_limit".
    start: one of START_ORIGINS.
    """

    forces: np.ndarray
    cost: float
    iterations: int
    converged: bool
    stopping_reason: str
    method: str
    cost_name: str
    history: list[IterationRecord] = field(default_factory=list)
    start: str = "phase_one"
