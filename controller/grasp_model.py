# The grasp the controller holds: built from the fingers' geometry, margin-shifted cones, Q-bar precomputed.
"""A held grasp for the tick loop.

Built once per grasp (at start-up and after a regrasp) from the fingers'
:class:`hand_protocol.ContactGeometry`: the contact frames are
re-orthonormalised (the wire quantises them to 1/16384), W is formed, and
the reduced projector of (17) is computed for this constant W.

The optimization is the paper's, Phi on the open cones; the setpoint check
(:mod:`controller.safety`) enforces the configured cone margin on what is
sent. A new wrench moves the affine set (:mod:`controller.arithmetic`):
the least shift that balances it, then if needed the smallest internal
squeeze that restores the margin; both are closed-form or bounded
bisections, so this fits in a tick. The iterate lives in float64 or in
Q-format integers (``arith``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hand_protocol import ContactGeometry

from .arithmetic import ARITHMETICS, FixedIterate, FloatIterate
from .fixedpoint import FixedPointRecursion, QFormat, parse_q_format
from .fixedpoint.qformat import DEFAULT_Q_FORMAT, q_format_for
from .optim import GraspProblem, InfeasibleGraspError, solve, starting_point
from .optim.costs import Cost, make_cost
from .optim.grasp import Contact, build_grasp_matrix
from .optim.phase_one import strictly_feasible_forces
from .optim.projection import AffineSet
from .optim.recursion import ProjectedGradientRecursion


def contact_of(geometry: ContactGeometry) -> Contact:
    """An optimizer contact from wire geometry, frame re-orthonormalised."""
    normal = np.array(geometry.normal, float)
    normal /= np.linalg.norm(normal)
    tangent1 = np.array(geometry.tangent1, float)
    tangent1 -= (tangent1 @ normal) * normal
    tangent1 /= np.linalg.norm(tangent1)
    tangent2 = np.cross(normal, tangent1) * (-1.0 if geometry.left_handed else 1.0)
    return Contact(np.array(geometry.position, float), normal, tangent1, tangent2, float(geometry.mu))


class HeldGrasp:
    """The grasp of ``geometries`` (node -> geometry) under ``wrench`` (6,).

    margin: cone margin of every setpoint, N. wp, wi: weight scalars.
    projector: "reduced" or "literal" form of (17)'s precomputed Q-bar.
    arith: "float" or "fixed" (:mod:`controller.arithmetic`); q_format: the
    fixed-point format, or "auto" (:func:`q_format_for` with max_force_n,
    the fingers' largest mu, wi and the margin); wrench_wire: the wrench's
    wire integers (fixed).
    Raises InfeasibleGraspError when no strictly feasible force exists.
    """

    def __init__(self, geometries: dict[int, ContactGeometry], wrench: np.ndarray, *, margin: float,
                 wp: float = 1.0, wi: float = 0.512, initial_forces: np.ndarray | None = None,
                 projector: str = "reduced", arith: str = "float", q_format: QFormat | str = DEFAULT_Q_FORMAT,
                 wrench_wire=None, max_force_n: float = 25.0):
        if arith not in ARITHMETICS:
            raise ValueError(f"arith: must be one of {ARITHMETICS}, got {arith!r}")
        self.nodes = sorted(geometries)
        self.versions = {node: geometries[node].version for node in self.nodes}
        contacts = tuple(contact_of(geometries[node]) for node in self.nodes)
        self.mu = np.array([contact.mu for contact in contacts])
        self.grasp_matrix = build_grasp_matrix(contacts)
        self.margin = margin
        blocks = np.tile(np.eye(3), (len(contacts), 1, 1))
        self.wrench = np.array(wrench, float)
        self.wrench_wire = wrench_wire
        problem = GraspProblem(self.grasp_matrix, self.mu, self.wrench, wp * blocks, wi * blocks,
                               None if initial_forces is None else np.asarray(initial_forces, float).ravel(),
                               contacts, "held")
        self.problem = problem
        self.cost: Cost = make_cost("phi", problem)
        affine = AffineSet(problem)
        recursion = ProjectedGradientRecursion(self.cost, affine, projector)
        internal_force = self._internal_force(problem)
        forces = starting_point(problem, affine)
        if initial_forces is None:  # hold optimally from the first tick
            forces = solve(problem, "phi", "dikin", start=forces.ravel()).forces.reshape(-1, 3)
        if arith == "fixed":
            if projector != "reduced":
                raise ValueError("arith fixed runs the reduced projector only")
            if q_format == "auto":
                q_format = q_format_for(max_force_n, float(np.max(self.mu)), wi, margin)
            elif isinstance(q_format, str):
                q_format = parse_q_format(q_format)
            fixed = FixedPointRecursion(problem, recursion.projector, q_format)
            self.state = FixedIterate(fixed, forces, wrench_wire, internal_force, margin)
        else:
            self.state = FloatIterate(self.cost, affine, recursion, forces, internal_force, margin)

    def _internal_force(self, problem: GraspProblem) -> np.ndarray | None:
        """e with W e = 0 strictly inside every cone, scaled to unit mean
        normal force; None without force closure."""
        zero = GraspProblem(problem.grasp_matrix, problem.mu, np.zeros(6), problem.wp, problem.wi)
        try:
            internal = strictly_feasible_forces(AffineSet(zero))
        except InfeasibleGraspError:
            return None
        return internal / np.mean(internal[:, 0])

    @property
    def forces(self) -> np.ndarray:
        """The iterate (N, 3) in N (a float view of the fixed-point words)."""
        return self.state.forces

    @property
    def overflow_steps(self) -> int:
        """Fixed-point steps and retargets refused because the arithmetic saturated."""
        return self.state.overflow_steps

    def current_problem(self) -> GraspProblem:
        """The problem under the current wrench (for offline checks)."""
        return dataclasses.replace(self.problem, external_wrench=self.wrench, initial_forces=None)

    def setpoints(self) -> np.ndarray:
        """Setpoints (N, 3) in N: the current iterate."""
        return self.state.setpoints()

    def iterate(self) -> None:
        """One step of (17) from the current iterate (keeps it strictly feasible)."""
        self.state.iterate()

    def cost_value(self) -> float:
        """Phi of the current iterate (for reports)."""
        return self.cost.value(self.state.forces)

    def retarget(self, wrench: np.ndarray, wire=None) -> None:
        """Move the iterate onto the affine set of a new wrench (N, N m; its
        wire integers for fixed point), strictly inside the cones by the
        margin; raises InfeasibleGraspError (state unchanged) when the grasp
        cannot balance it."""
        new = np.array(wrench, float)
        self.state.retarget(self.wrench, new, wire)
        self.wrench, self.wrench_wire = new, wire

    def squeezed(self, normal_force: float) -> np.ndarray:
        """Setpoints (N, 3) with ``normal_force`` N of internal squeeze added
        to the current ones (the safe grip); the current ones without force closure."""
        return self.state.squeezed(normal_force)
