# The grasp the controller holds: built from the fingers' geometry, margin-shifted cones, Q-bar precomputed.
"""A held grasp for the tick loop.

A :class:`GraspPlan` is built once per grasp (at start-up and after a
regrasp, for the full grasp and each sub-grasp that lacks fingers) from the
fingers' :class:`hand_protocol.ContactGeometry`: the contact frames are
re-orthonormalised (the wire quantises them to 1/16384), W is formed, and
the reduced projector of (17) is computed for this constant W. A
:class:`HeldGrasp` is an iterate on a plan.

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

from hand_protocol import ContactGeometry, ForceSetpoint, wire_scales

from .arithmetic import ARITHMETICS, SQUEEZE_BITS, SQUEEZE_LIMIT, FixedIterate, FloatIterate, margin_word
from .fixedpoint import CompiledFixedPointRecursion, FixedPointRecursion, QFormat, parse_q_format
from .fixedpoint.check import IntegerSetpointCheck, SetpointLimits
from .fixedpoint.qformat import DEFAULT_Q_FORMAT, q_format_for
from .m68k.fpu_iterate import M68kFpuIterate
from .m68k.fpu_machine import FpuConstants, M68kFpuTick
from .m68k.iterate import M68kIterate
from .m68k.machine import M68kTick, StageConstants
from .optim import GraspProblem, InfeasibleGraspError, solve, starting_point
from .optim.compiled import CompiledRecursion, Workspace, resolve_kernel
from .optim.costs import Cost, make_cost
from .optim.grasp import Contact, build_grasp_matrix
from .optim.phase_one import strictly_feasible_forces
from .optim.projection import AffineSet
from .optim.recursion import ProjectedGradientRecursion


#: A sub-grasp of rank below 6 balances a wrench up to this part outside
#: its range (N, N m): the noise of the lost fingers' measured forces in it.
OUTSIDE_RANGE_N = 0.01


def contact_of(geometry: ContactGeometry) -> Contact:
    """An optimizer contact from wire geometry, frame re-orthonormalised."""
    normal = np.array(geometry.normal, float)
    normal /= np.linalg.norm(normal)
    tangent1 = np.array(geometry.tangent1, float)
    tangent1 -= (tangent1 @ normal) * normal
    tangent1 /= np.linalg.norm(tangent1)
    tangent2 = np.cross(normal, tangent1) * (-1.0 if geometry.left_handed else 1.0)
    return Contact(np.array(geometry.position, float), normal, tangent1, tangent2, float(geometry.mu))


class GraspPlan:
    """What stays constant while a grasp's W does, prepared once per grasp.

    geometries: node -> geometry of the fingers that this plan controls.
    margin: cone margin of every setpoint, N. wp, wi: weight scalars.
    projector: "reduced" or "literal" form of (17)'s precomputed Q-bar.
    arith: "float", "fixed", "m68k" (:mod:`controller.arithmetic`, the
    fixed-point tick on the grasp's emulated 68040: :mod:`controller.m68k`,
    made here, at start-up) or "m68k-fpu" (the float tick on that CPU's FPU,
    compiled kernel and reduced projector only); q_format: the
    fixed-point format, or "auto" (:func:`q_format_for` with max_force_n,
    the fingers' largest mu, wi and the margin). kernel: "compiled" (numba,
    compiled or loaded from the cache here, before any tick) or "numpy" (the
    reference); None: the process default (:func:`resolve_kernel`).
    setpoint_limits: what the emulated 68040's integer check of the
    setpoints enforces (arith m68k; default: ``margin`` and ``max_force_n``).

    Holds the nodes, mu, W, the affine set and projector of (17), the
    fixed-point recursion (fixed), and an internal force ``W e = 0`` strictly
    inside every cone (None without force closure). It takes no wrench:
    :func:`start_grasp` and :func:`enter_grasp` put an iterate on it.
    """

    def __init__(self, geometries: dict[int, ContactGeometry], *, margin: float, wp: float = 1.0,
                 wi: float = 0.512, projector: str = "reduced", arith: str = "float",
                 q_format: QFormat | str = DEFAULT_Q_FORMAT, max_force_n: float = 25.0, kernel: str | None = None,
                 setpoint_limits: SetpointLimits | None = None):
        kernel = resolve_kernel(kernel)
        if arith not in ARITHMETICS:
            raise ValueError(f"arith: must be one of {ARITHMETICS}, got {arith!r}")
        self.geometries = dict(geometries)
        self.nodes = sorted(geometries)
        self.versions = {node: geometries[node].version for node in self.nodes}
        self.contacts = tuple(contact_of(geometries[node]) for node in self.nodes)
        self.mu = np.array([contact.mu for contact in self.contacts])
        self.grasp_matrix = build_grasp_matrix(self.contacts)
        self.margin = margin
        blocks = np.tile(np.eye(3), (len(self.contacts), 1, 1))
        self.problem = GraspProblem(self.grasp_matrix, self.mu, np.zeros(6), wp * blocks, wi * blocks, None,
                                    self.contacts, "held")
        self.cost: Cost = make_cost("phi", self.problem)
        self.affine = AffineSet(self.problem)
        self.range = np.linalg.svd(self.grasp_matrix)[0][:, :self.affine.rank]  # orthonormal basis of W's range
        compiled = kernel == "compiled"
        #: The compiled cost and gradients of the grasp (None on the numpy kernel).
        self.workspace = Workspace(self.cost, self.affine) if compiled else None
        self.recursion = (CompiledRecursion(self.cost, self.affine, projector, self.workspace)
                          if compiled and arith in ("float", "m68k-fpu")
                          else ProjectedGradientRecursion(self.cost, self.affine, projector))
        self.internal_force = internal_force_of(self.problem)
        #: The emulated 68040's FPU with this grasp's doubles (arith m68k-fpu).
        self.m68k_fpu: M68kFpuTick | None = None
        if arith == "m68k-fpu":
            if not compiled or projector != "reduced":
                raise ValueError("arith m68k-fpu mirrors the compiled float tick with the reduced projector")
            self.m68k_fpu = M68kFpuTick(FpuConstants.of(self.cost, self.affine, self.recursion.projector,
                                                        self.internal_force, margin, SQUEEZE_BITS, SQUEEZE_LIMIT))
        self.fixed: FixedPointRecursion | None = None
        self.q: QFormat | None = None
        #: The emulated 68040 with this grasp's constants (arith m68k).
        self.m68k: M68kTick | None = None
        if arith in ("fixed", "m68k"):
            if projector != "reduced":
                raise ValueError(f"arith {arith} runs the reduced projector only")
            if q_format == "auto":
                q_format = q_format_for(max_force_n, float(np.max(self.mu)), wi, margin)
            self.q = parse_q_format(q_format) if isinstance(q_format, str) else q_format
            self.fixed = (CompiledFixedPointRecursion if compiled else FixedPointRecursion)(
                self.problem, self.recursion.projector, self.q)
            if arith == "m68k":
                limits = setpoint_limits or SetpointLimits(margin, max_force_n, max_force_n)
                internal = None if self.internal_force is None else self.q.from_float(self.internal_force)
                self.m68k = M68kTick(self.fixed, StageConstants(
                    internal, margin_word(self.q, margin),
                    IntegerSetpointCheck(self.mu, limits, wire_scales(ForceSetpoint))))
        self.kernel = kernel
        self.options = {"margin": margin, "wp": wp, "wi": wi, "projector": projector, "arith": arith,
                        "q_format": self.q or DEFAULT_Q_FORMAT, "max_force_n": max_force_n, "kernel": kernel,
                        "setpoint_limits": setpoint_limits}

    def without(self, lost: frozenset[int]) -> "GraspPlan":
        """The plan of the same grasp without the fingers ``lost`` (node ids),
        with the same options (and the same Q format)."""
        return GraspPlan({node: geometry for node, geometry in self.geometries.items() if node not in lost},
                         **self.options)

    def on_cpu(self) -> "GraspPlan":
        """A plan of the same grasp as the emulated 68040 runs it (arith m68k,
        the reduced projector, this plan's Q format, Q16.16 for float; m68k-fpu
        for m68k-fpu), apart from this one: counting its cycles leaves this
        plan's iterate alone."""
        arith = "m68k-fpu" if self.options["arith"] == "m68k-fpu" else "m68k"
        return GraspPlan(self.geometries, **self.options | {"arith": arith, "projector": "reduced"})

    def columns(self, node: int) -> np.ndarray:
        """The three columns (6, 3) of W that finger ``node``'s force multiplies."""
        index = self.nodes.index(node)
        return self.grasp_matrix[:, 3 * index:3 * index + 3]

    def can_balance(self, wrench: np.ndarray) -> bool:
        """Whether forces strictly inside the cones balance ``wrench`` (6,)
        (N, N m) on this plan (phase I; for set-up, not for the tick)."""
        try:
            strictly_feasible_forces(AffineSet(dataclasses.replace(self.problem, external_wrench=wrench)))
        except InfeasibleGraspError:
            return False
        return True

    def outside_range(self, wrench: np.ndarray) -> float:
        """|the part of ``wrench`` (6,) that no forces of these fingers
        balance| (N, N m): zero for a grasp of rank 6."""
        return float(np.linalg.norm(wrench - self.range @ (self.range.T @ wrench)))

    def memory_bytes(self) -> int:
        """Bytes of the plan's precomputed arrays (W, projectors, constants)."""
        arrays = [self.grasp_matrix, self.affine.constraint, self.affine.euclidean_projector,
                  self.affine.shift_matrix(), self.recursion.projector]
        if self.fixed is not None:
            arrays += [value for value in vars(self.fixed).values() if isinstance(value, np.ndarray)]
        return int(sum(array.nbytes for array in arrays))


def internal_force_of(problem: GraspProblem) -> np.ndarray | None:
    """e with W e = 0 strictly inside every cone, scaled to unit mean
    normal force; None without force closure."""
    try:
        internal = strictly_feasible_forces(AffineSet(problem))
    except InfeasibleGraspError:
        return None
    return internal / np.mean(internal[:, 0])


def start_grasp(plan: GraspPlan, wrench: np.ndarray, *, initial_forces: np.ndarray | None = None,
                wrench_wire=None) -> "HeldGrasp":
    """The held grasp at start-up or after a regrasp: from ``initial_forces``
    (3N,) N if strictly feasible once balanced, else phase I and then the
    offline optimum (Dikin), so that it holds optimally from the first tick.
    Raises InfeasibleGraspError when no strictly feasible force exists."""
    problem = dataclasses.replace(plan.problem, external_wrench=np.array(wrench, float),
                                  initial_forces=None if initial_forces is None
                                  else np.asarray(initial_forces, float).ravel())
    forces = starting_point(problem, AffineSet(problem))
    if initial_forces is None:
        forces = solve(problem, "phi", "dikin", start=forces.ravel(), kernel=plan.kernel).forces.reshape(-1, 3)
    return HeldGrasp(plan, forces, wrench, wrench_wire)


def enter_grasp(plan: GraspPlan, forces: np.ndarray, wrench: np.ndarray, wrench_wire=None) -> "HeldGrasp":
    """A held grasp on ``plan`` from ``forces`` (N, 3) N that need not balance
    ``wrench``: the least shift that does, then the smallest squeeze that
    restores the margin (bounded, fits a tick). Raises InfeasibleGraspError
    when the plan cannot balance the wrench within the margin."""
    forces = np.asarray(forces, float).reshape(-1, 3)
    grasp = HeldGrasp(plan, forces, -(plan.grasp_matrix @ forces.ravel()), None)
    grasp.retarget(wrench, wrench_wire)
    return grasp


class HeldGrasp:
    """An iterate of (17) on ``plan`` balancing ``wrench`` (6,) N, N m.

    forces: (N, 3) N, balancing the wrench and strictly inside the cones by
    the plan's margin (use :func:`start_grasp` or :func:`enter_grasp`);
    wrench_wire: the wrench's wire integers (fixed point).
    """

    def __init__(self, plan: GraspPlan, forces: np.ndarray, wrench: np.ndarray, wrench_wire=None):
        self.plan = plan
        self.nodes, self.versions, self.mu = plan.nodes, plan.versions, plan.mu
        self.grasp_matrix, self.margin, self.cost = plan.grasp_matrix, plan.margin, plan.cost
        self.wrench = np.array(wrench, float)
        self.wrench_wire = wrench_wire
        if plan.fixed is not None:
            if wrench_wire is None:  # no wire integers: the float wrench, rounded to the format
                plan.fixed.set_wrench(plan.q.from_float(self.wrench))
            if plan.m68k is not None:
                self.state = M68kIterate(plan.fixed, plan.m68k, forces, wrench_wire, plan.internal_force,
                                         plan.margin)
            else:
                self.state = FixedIterate(plan.fixed, forces, wrench_wire, plan.internal_force, plan.margin)
        elif plan.m68k_fpu is not None:
            self.state = M68kFpuIterate(plan.cost, plan.affine, plan.recursion, plan.m68k_fpu, forces,
                                        plan.internal_force, plan.margin)
        else:
            self.state = FloatIterate(plan.cost, plan.affine, plan.recursion, forces, plan.internal_force,
                                      plan.margin)

    @property
    def forces(self) -> np.ndarray:
        """The iterate (N, 3) in N (a float view of the fixed-point words)."""
        return self.state.forces

    @property
    def overflow_steps(self) -> int:
        """Fixed-point steps and retargets refused because the arithmetic saturated."""
        return self.state.overflow_steps

    def current_problem(self) -> GraspProblem:
        """The problem under the current wrench (for offline checks); on a
        sub-grasp of rank below 6, the part of it in W's range (what the
        iterate balances)."""
        wrench = self.wrench if self.plan.affine.rank == 6 else self.plan.range @ (self.plan.range.T @ self.wrench)
        return dataclasses.replace(self.plan.problem, external_wrench=wrench, initial_forces=None)

    def setpoints(self) -> np.ndarray:
        """Setpoints (N, 3) in N: the current iterate."""
        return self.state.setpoints()

    def iterate(self) -> None:
        """One step of (17) from the current iterate (keeps it strictly feasible)."""
        self.state.iterate()

    def cost_value(self) -> float:
        """Phi of the current iterate (for reports)."""
        if self.plan.workspace is None:
            return self.cost.value(self.state.forces)
        return self.plan.workspace.value(np.ascontiguousarray(self.state.forces, float))

    def retarget(self, wrench: np.ndarray, wire=None) -> None:
        """Move the iterate onto the affine set of a new wrench (N, N m; its
        wire integers for fixed point), strictly inside the cones by the
        margin; raises InfeasibleGraspError (state unchanged) when the grasp
        cannot balance it."""
        new = np.array(wrench, float)
        outside = self.plan.outside_range(new)
        if outside > OUTSIDE_RANGE_N:
            raise InfeasibleGraspError(f"a wrench component of {outside:.3g} lies outside the range of W: "
                                       f"fingers {self.nodes} cannot balance it")
        self.state.retarget(self.wrench, new, wire)
        self.wrench, self.wrench_wire = new, wire

    def squeezed(self, normal_force: float) -> np.ndarray:
        """Setpoints (N, 3) with ``normal_force`` N of internal squeeze added
        to the current ones (the safe grip); the current ones without force closure."""
        return self.state.squeezed(normal_force)
