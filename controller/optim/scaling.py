# Units for the solver: a grasp normalised so that its forces, lengths and costs are of order one.
"""Normalise a grasp before solving it, and map the result back.

With ``c = force * x`` (N), lengths in units of ``length`` (m) and the cost
in units of ``cost``, the normalised problem has the same form:

* W's torque rows and the external torque are divided by ``length``, the
  RMS moment arm of W (the affine set ``W c = -f_ext`` is unchanged);
* the wrench is divided by ``force`` as well, the larger of the RMS contact
  force of the least-norm balance and the force at which the weights alone
  balance (Phi: ``sqrt(wi / wp)``, Psi: ``1 / wp``, wp and wi the mean
  eigenvalues of the weight blocks);
* Phi (6): ``Phi(force x) = cost * Phi'(x)`` with ``Wp' = Wp / wp``,
  ``Wi' = Wi / (force^2 wp)`` and ``cost = force wp``;
* Psi (7): ``Psi(force x) = Psi'(x) - 3N log(force)`` with
  ``Wp' = force Wp`` (the log-det term fixes the cost unit).

Scaling the wrench by k together with Wi by k^2 (Phi) or Wp by 1/k (Psi),
both of Phi's weights by one factor, or all lengths by one factor gives the
same normalised problem, so the algorithms see one problem, not its units. The
paper's algorithms are invariant under these maps in exact arithmetic (an
exact line search along a rescaled direction finds the same point), so the
iterates are the same as without scaling, up to rounding; what changes is
that tolerances, rank and step-size thresholds meet numbers of order one.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .grasp import GraspProblem
from .projection import RANK_TOLERANCE
from .result import IterationRecord, OptimizerResult

#: How each method's step size changes with the units: alpha = alpha' * force^a / cost^b.
_STEP_SIZE_POWERS = {"rec17": (2, 1), "flow14": (2, 1), "flow15": (0, 1), "flow16": (0, 1), "dikin": (0, 0),
                     "newton": (0, 0)}


@dataclass(frozen=True)
class Scaling:
    """force: N per unit force; length: m per unit length; cost: cost units
    per unit cost; cost_offset: added to ``cost * normalised cost`` (Psi);
    wp_factor, wi_factor: ``Wp' = wp_factor Wp``, ``Wi' = wi_factor Wi``."""

    force: float
    length: float
    cost: float
    cost_offset: float
    wp_factor: float
    wi_factor: float

    def normalise(self, problem: GraspProblem) -> GraspProblem:
        """The problem in normalised units (contacts dropped: W carries them)."""
        rows = _row_units(self.length)
        initial = None if problem.initial_forces is None else problem.initial_forces / self.force
        return dataclasses.replace(problem, grasp_matrix=rows[:, None] * problem.grasp_matrix,
                                   external_wrench=rows * problem.external_wrench / self.force,
                                   wp=problem.wp * self.wp_factor, wi=problem.wi * self.wi_factor,
                                   initial_forces=initial, contacts=None)

    def result(self, result: OptimizerResult) -> OptimizerResult:
        """A result of the normalised problem in the problem's units."""
        force_power, cost_power = _STEP_SIZE_POWERS[result.method]
        step_unit = self.force ** force_power / self.cost ** cost_power
        history = [IterationRecord(self.cost * record.cost + self.cost_offset, record.alpha * step_unit,
                                   record.forces * self.force, record.stationarity)
                   for record in result.history]
        return dataclasses.replace(result, forces=result.forces * self.force,
                                   cost=self.cost * result.cost + self.cost_offset, history=history)


def scaling_for(problem: GraspProblem, cost: str) -> Scaling:
    """The units that normalise ``problem`` for ``cost`` ("phi" or "psi")."""
    grasp = problem.grasp_matrix
    force_rows, torque_rows = np.linalg.norm(grasp[:3]), np.linalg.norm(grasp[3:])
    length = float(torque_rows / force_rows) if torque_rows > 0 and force_rows > 0 else 1.0
    rows = _row_units(length)
    balance = np.linalg.lstsq(rows[:, None] * grasp, rows * problem.external_wrench, rcond=RANK_TOLERANCE)[0]
    balance_force = float(np.linalg.norm(balance)) / math.sqrt(problem.n_contacts)
    weight_p = float(np.mean(np.trace(problem.wp, axis1=1, axis2=2))) / 3
    weight_i = float(np.mean(np.trace(problem.wi, axis1=1, axis2=2))) / 3
    if cost == "psi":
        force = max(balance_force, 1.0 / weight_p)
        return Scaling(force, length, 1.0, -3 * problem.n_contacts * math.log(force), force, 1.0)
    force = max(balance_force, math.sqrt(weight_i / weight_p))
    return Scaling(force, length, force * weight_p, 0.0, 1.0 / weight_p, 1.0 / (force * force * weight_p))


def _row_units(length: float) -> np.ndarray:
    """(6,) factors of W's rows and the wrench: 1 for forces, 1 / length for torques."""
    return np.concatenate([np.ones(3), np.full(3, 1.0 / length)])
