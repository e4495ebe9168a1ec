# The gradient flows (14), (15), (16), integrated with an adaptive Dormand-Prince Runge-Kutta method.
"""Gradient flows on the affine set, in force coordinates.

    (14)  vec(dP/dt) = Q-bar vec(P^-1 Wi P^-1 - Wp)   Phi, Euclidean metric
    (15)  vec(dP/dt) = Q vec(Wi - P Wp P)             Phi, metric (8)
    (16)  vec(dP/dt) = Q vec(P - P Wp P)              Psi, metric (8)

Each is integrated by an embedded Runge-Kutta 5(4) pair (Dormand-Prince)
with error control; a step whose stages leave the open cones is rejected
and retried shorter, so every accepted point is strictly feasible. The
flows are tangent to the affine set, so every RK combination stays on it.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from . import cone
from .costs import Cost
from .errors import MethodError
from .metric import ConstrainedGradient, constrained_gradient
from .projection import AffineSet
from .result import IterationRecord, OptimizerResult

#: Flow name -> (cost it minimises, metric).
FLOWS = {"flow14": ("phi", "euclidean"), "flow15": ("phi", "riemannian"),
         "flow16": ("psi", "riemannian")}

#: Local error tolerance of the integrator (relative, and absolute in
#: normalised force units), as a fraction of the stopping tolerance: at 1,
#: the integration noise near the equilibrium stays above the stopping
#: tolerance (flow14 on the paper example never stops); at 1e-2, twice the
#: steps of 1e-1 for the same answer.
INTEGRATION_TOLERANCE_RATIO = 1e-1

_STAGES = [
    [],
    [1 / 5],
    [3 / 40, 9 / 40],
    [44 / 45, -56 / 15, 32 / 9],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84],
]
_FIFTH = np.array(_STAGES[6] + [0.0])
_FOURTH = np.array([5179 / 57600, 0.0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])


class GradientFlow:
    """One of the flows (14), (15), (16) for a grasp; ``cost`` must match."""

    def __init__(self, name: str, cost: Cost, affine: AffineSet):
        if name not in FLOWS:
            raise MethodError(f"method: flow must be one of {sorted(FLOWS)}, got {name!r}")
        expected, self.metric = FLOWS[name]
        if cost.name != expected:
            raise MethodError(f"{name} minimises {expected}, not {cost.name}")
        self.name = name
        self.cost = cost
        self.affine = affine

    def velocity(self, forces: np.ndarray) -> np.ndarray:
        """dc/dt (N, 3) in N/s at strictly feasible forces (N, 3)."""
        if self.metric == "euclidean":
            return self.affine.euclidean_direction(self.cost.force_gradient(forces))
        return -constrained_gradient(self.cost, self.affine, forces).gradient

    def measure(self, forces: np.ndarray) -> ConstrainedGradient:
        """The stopping measure (:mod:`metric`) at forces (N, 3)."""
        return constrained_gradient(self.cost, self.affine, forces)

    def value(self, forces: np.ndarray) -> float:
        """The cost at forces (N, 3)."""
        return self.cost.value(forces)

    def run(self, start: np.ndarray, *, tolerance: float, max_steps: int, deadline: float | None = None,
            clock: Callable[[], float] = time.perf_counter) -> OptimizerResult:
        """Integrate from start (N, 3) until the stationarity (:mod:`metric`)
        is at most ``tolerance`` (or the iterate's rounding floor), until
        ``max_steps`` steps have been accepted ("max_iterations"), or until
        the time on ``clock`` (s) passes ``deadline`` ("time_limit")."""
        mu = self.cost.mu
        local_tolerance = INTEGRATION_TOLERANCE_RATIO * tolerance
        forces = start
        rate = self.velocity(forces)
        measure = self.measure(forces)
        history = [IterationRecord(self.value(forces), 0.0, forces.copy(), measure.stationarity)]
        step = 0.01 * np.linalg.norm(forces) / max(np.linalg.norm(rate), 1e-300)
        accepted = 0
        reason = "max_iterations"
        while accepted < max_steps:
            if measure.converged(tolerance):
                reason = "converged"
                break
            if deadline is not None and clock() >= deadline:
                reason = "time_limit"
                break
            stages = [rate]
            for row in _STAGES[1:]:
                point = forces + step * sum(weight * k for weight, k in zip(row, stages))
                if not cone.is_strictly_feasible(point, mu):
                    break
                stages.append(self.velocity(point))
            if len(stages) < len(_STAGES):
                step *= 0.25
                continue
            candidate = forces + step * sum(w * k for w, k in zip(_FIFTH, stages))
            error = step * sum(w * k for w, k in zip(_FIFTH - _FOURTH, stages))
            scale = local_tolerance * (1.0 + np.maximum(np.abs(forces), np.abs(candidate)))
            error_norm = float(np.sqrt(np.mean((error / scale) ** 2)))
            if error_norm <= 1.0:
                accepted += 1
                forces, rate = candidate, stages[-1]
                measure = self.measure(forces)
                history.append(IterationRecord(self.value(forces), step, forces.copy(),
                                               measure.stationarity))
            step *= min(5.0, max(0.2, 0.9 * error_norm ** -0.2 if error_norm > 0 else 5.0))
        return OptimizerResult(forces.ravel().copy(), history[-1].cost, accepted,
                               reason == "converged", reason, self.name, self.cost.name, history)
