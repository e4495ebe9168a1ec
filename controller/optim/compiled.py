# The optimizer's step maps and iteration loop on the compiled kernels, with buffers allocated once per grasp.
"""``kernel="compiled"``: the classes of :mod:`recursion`, :mod:`dikin`,
:mod:`newton` and :mod:`flows` with their steps (the flows: their right-hand sides) run by
:mod:`kernels`, and :func:`iterate`, the loop of :mod:`iteration` on the
recursions. Every buffer is allocated in the constructor (once
per grasp); a step allocates nothing. The kernels are compiled, or loaded
from numba's cache, in the constructor (:func:`jit.warm_up`), never in a
step.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from . import kernels
from .costs import Cost
from .dikin import DikinRecursion
from .flows import GradientFlow
from .iteration import failed_step_reason, stop_reason
from .jit import warm_up
from .metric import ConstrainedGradient
from .newton import NewtonRecursion
from .projection import AffineSet
from .recursion import ProjectedGradientRecursion
from .result import CONVERGED_REASONS, IterationRecord, OptimizerResult

KERNELS = ("compiled", "numpy")
#: The kernel of a solve or plan that names none (``--kernel`` of the command line sets it).
default_kernel = "compiled"


def check_kernel(kernel: str) -> None:
    """Refuse a kernel other than "compiled" or "numpy"."""
    if kernel not in KERNELS:
        raise ValueError(f"kernel: must be one of {KERNELS}, got {kernel!r}")


def resolve_kernel(kernel: str | None) -> str:
    """``kernel``, or the process default for None; refuses an unknown one."""
    kernel = default_kernel if kernel is None else kernel
    check_kernel(kernel)
    return kernel


def set_default_kernel(kernel: str) -> None:
    """The kernel of every later solve and plan that names none."""
    global default_kernel
    check_kernel(kernel)
    default_kernel = kernel


class Workspace:
    """The grasp's constants as contiguous arrays and the scratch buffers of
    the kernels, for N contacts and a null space of dimension k = 3N - rank W."""

    def __init__(self, cost: Cost, affine: AffineSet):
        n = cost.mu.shape[0]
        self.n_contacts = n
        self.mu = np.ascontiguousarray(cost.mu, float)
        self.wp = np.ascontiguousarray(cost.wp, float)
        self.wi = np.ascontiguousarray(cost.wi, float)
        self.inverse_barrier = bool(cost.inverse_barrier)
        self.scale = np.ascontiguousarray(cost.scale, float)
        self.linear_gradient = np.ascontiguousarray(cost.linear_gradient, float)
        self.forms = np.ascontiguousarray(cost.forms, float)
        self.null_basis = np.ascontiguousarray(affine.null_basis, float)
        k = self.null_basis.shape[1]
        self.p_inverse = np.empty((n, 3, 3))
        self.gradient = np.empty((n, 3, 3))
        self.force_gradient = np.empty((n, 3))
        self.direction = np.empty((n, 3))
        self.terms = np.empty((n, 8))
        self.root, self.inverse_root = np.empty((n, 3, 3)), np.empty((n, 3, 3))
        self.linear, self.barrier = np.empty((n, 3, 3)), np.empty((n, 3, 3))
        self.basis = np.empty((n, 3, 3, 3))
        self.matrix = np.empty((9 * n, k))
        self.rhs = np.empty(9 * n)
        self.coefficients = np.empty(k)
        self.riemannian = np.empty((n, 3))  # V of (13) at the last measured point
        self.probe = np.tile([1.0, 0.0, 0.0], (n, 1))  # P = mu I: strictly feasible, for the warm-up
        # the kernels' arguments after the forces, fixed for the grasp
        self._value_arguments = (self.mu, self.wi, self.linear_gradient, self.inverse_barrier, self.p_inverse)
        self._measure_arguments = (self.mu, self.wp, self.wi, self.inverse_barrier, self.null_basis, self.root,
                                   self.inverse_root, self.linear, self.barrier, self.basis, self.matrix, self.rhs,
                                   self.coefficients, self.riemannian)
        warm_up([(kernels.cost_value, (self.probe, *self._value_arguments)),
                 (kernels.constrained_gradient, (self.probe, *self._measure_arguments))])

    def value(self, forces: np.ndarray) -> float:
        """The cost at forces (N, 3) (C-contiguous float64); +inf outside the cones."""
        return kernels.cost_value(forces, *self._value_arguments)

    def measure(self, forces: np.ndarray) -> ConstrainedGradient:
        """:func:`metric.constrained_gradient` at forces (N, 3); its gradient
        is this workspace's buffer, overwritten by the next measure."""
        norm, scale, floor, limit = kernels.constrained_gradient(forces, *self._measure_arguments)
        return ConstrainedGradient(self.riemannian, norm, scale, floor, limit)


class CompiledRecursion(ProjectedGradientRecursion):
    """:class:`ProjectedGradientRecursion` ((17), the same projector) with
    its step compiled."""

    def __init__(self, cost: Cost, affine: AffineSet, form: str = "reduced", workspace: Workspace | None = None):
        super().__init__(cost, affine, form)
        self.workspace = workspace or Workspace(cost, affine)
        self.projector = np.ascontiguousarray(self.projector)
        size = (3 * cost.mu.shape[0]) ** 2 if form == "literal" else 0
        self._vec, self._projected = np.empty(size), np.empty(size)
        self._candidate = np.empty((cost.mu.shape[0], 3))
        w = self.workspace
        self._constants = (w.mu, w.wp, w.wi, w.inverse_barrier, w.scale, w.linear_gradient, w.forms, self.projector,
                           self.form == "literal", w.p_inverse, w.gradient, w.force_gradient, w.direction, w.terms,
                           self._vec, self._projected)
        warm_up([(kernels.recursion_step, (w.probe, *self._constants, self._candidate))])

    def advance(self, forces: np.ndarray, candidate: np.ndarray) -> tuple[float, float]:
        """One step of (17) from forces (N, 3) into ``candidate`` (N, 3; may
        be ``forces`` itself, for a step in place); returns (alpha, cost change)."""
        return kernels.recursion_step(forces, *self._constants, candidate)

    def step(self, forces: np.ndarray, gradient: np.ndarray | None = None,
             force_gradient: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
        """The reference's step map (the gradients are recomputed inside the kernel)."""
        alpha, change = self.advance(np.ascontiguousarray(forces, float), self._candidate)
        return self._candidate.copy(), alpha, change


class CompiledDikin(DikinRecursion):
    """:class:`DikinRecursion` ((25), (26)), reduced form, with its step
    compiled; the literal form rebuilds the paper's n^2 projector every step
    and stays on the numpy reference."""

    def __init__(self, cost: Cost, affine: AffineSet, form: str = "reduced", workspace: Workspace | None = None):
        if form != "reduced":
            raise ValueError("kernel compiled: Dikin runs the reduced form (the literal one is the numpy reference)")
        super().__init__(cost, affine, form)
        self.workspace = workspace or Workspace(cost, affine)
        probe = self.workspace.probe
        warm_up([(kernels.dikin_step, self._arguments(probe, np.empty_like(probe), 1.0))])

    def _arguments(self, forces: np.ndarray, candidate: np.ndarray, norm: float) -> tuple:
        w = self.workspace
        return (forces, w.riemannian, norm, w.scale, w.linear_gradient, w.forms, w.direction, w.terms, candidate)

    def advance(self, forces: np.ndarray, candidate: np.ndarray, measured: ConstrainedGradient) -> tuple[float, float]:
        """One Dikin step from forces (N, 3), given the measure at them
        (:meth:`Workspace.measure`), into ``candidate``; (alpha, cost change)."""
        return kernels.dikin_step(*self._arguments(forces, candidate, measured.norm))


class CompiledNewton(NewtonRecursion):
    """:class:`NewtonRecursion` (projected Newton, reduced form) with its step
    compiled: one kernel call per step, into buffers allocated here (the
    Hessian blocks, the reduced k x k system and its Cholesky factor)."""

    def __init__(self, cost: Cost, affine: AffineSet, form: str = "reduced", workspace: Workspace | None = None):
        super().__init__(cost, affine, form)
        self.workspace = w = workspace or Workspace(cost, affine)
        n, k = w.n_contacts, w.null_basis.shape[1]
        self._candidate = np.empty((n, 3))
        self._constants = (w.mu, w.wp, w.wi, w.inverse_barrier, w.scale, w.linear_gradient, w.forms, w.null_basis,
                           w.p_inverse, np.empty((n, 3, 3)), w.gradient, w.force_gradient, np.empty((n, 3, 3, 3)),
                           np.empty((n, 3, 3, 3)), np.empty((n, 3, 3)), np.empty((3 * n, k)), np.empty((k, k)),
                           np.empty(k), np.empty(k), w.direction, w.terms)
        warm_up([(kernels.newton_step, (w.probe, *self._constants, self._candidate))])

    def advance(self, forces: np.ndarray, candidate: np.ndarray) -> tuple[float, float]:
        """One Newton step from forces (N, 3) into ``candidate`` (N, 3, not
        ``forces`` itself); returns (alpha, cost change)."""
        return kernels.newton_step(forces, *self._constants, candidate)

    def step(self, forces: np.ndarray, gradient: np.ndarray | None = None,
             force_gradient: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
        """The reference's step map (the gradients are recomputed inside the kernel)."""
        alpha, change = self.advance(np.ascontiguousarray(forces, float), self._candidate)
        return self._candidate.copy(), alpha, change


class CompiledFlow(GradientFlow):
    """:class:`GradientFlow` ((14), (15), (16)) with its right-hand side, its
    stopping measure and the cost compiled; the Runge-Kutta integration stays
    the reference's."""

    def __init__(self, name: str, cost: Cost, affine: AffineSet, workspace: Workspace | None = None):
        super().__init__(name, cost, affine)
        self.workspace = w = workspace or Workspace(cost, affine)
        self._velocity_constants = (w.mu, w.wp, w.wi, w.inverse_barrier,
                                    np.ascontiguousarray(affine.euclidean_projector), w.p_inverse, w.gradient,
                                    w.force_gradient)
        warm_up([(kernels.euclidean_velocity, (w.probe, *self._velocity_constants, w.direction))])

    def velocity(self, forces: np.ndarray) -> np.ndarray:
        """dc/dt (N, 3) in N/s: a new array (the integrator keeps its stages)."""
        forces = np.ascontiguousarray(forces, float)
        if self.metric == "euclidean":
            rate = np.empty_like(forces)
            kernels.euclidean_velocity(forces, *self._velocity_constants, rate)
            return rate
        return -self.workspace.measure(forces).gradient  # the negation is a new array

    def measure(self, forces: np.ndarray) -> ConstrainedGradient:
        return self.workspace.measure(np.ascontiguousarray(forces, float))

    def value(self, forces: np.ndarray) -> float:
        return self.workspace.value(np.ascontiguousarray(forces, float))


def iterate(algorithm: CompiledRecursion | CompiledDikin | CompiledNewton, start: np.ndarray, *, tolerance: float,
            max_iterations: int, method: str, deadline: float | None = None,
            clock: Callable[[], float] = time.perf_counter) -> OptimizerResult:
    """:func:`iteration.iterate` on compiled steps: the same stop tests and
    history, from a strictly feasible ``start`` (N, 3); after a failed step
    of (17) the same floor test (the reference's, on the same iterate)."""
    workspace, cost = algorithm.workspace, algorithm.cost
    forces = np.array(start, float, order="C").reshape(-1, 3)
    candidate = np.empty_like(forces)
    dikin = isinstance(algorithm, CompiledDikin)
    floor_test = algorithm.at_rounding_floor if isinstance(algorithm, CompiledRecursion) else None
    value = workspace.value(forces)
    measure = workspace.measure(forces)
    history = [IterationRecord(value, 0.0, forces.copy(), measure.stationarity)]
    iterations = 0
    while True:
        reason = stop_reason(measure, tolerance, iterations, max_iterations, deadline, clock)
        if reason is not None:
            break
        alpha, change = (algorithm.advance(forces, candidate, measure) if dikin
                         else algorithm.advance(forces, candidate))
        if not change < 0:
            reason = failed_step_reason(forces, floor_test)
            break
        forces, candidate = candidate, forces
        value = value + change
        iterations += 1
        measure = workspace.measure(forces)
        history.append(IterationRecord(value, alpha, forces.copy(), measure.stationarity))
    return OptimizerResult(forces.ravel().copy(), workspace.value(forces), iterations, reason in CONVERGED_REASONS,
                           reason, method, cost.name, history)


def warm_up_solver() -> None:
    """Compile (or load from the cache) every float kernel, on a small grasp,
    and run a short solve of each compiled method there, so that a process's
    first timed solve pays no first-call costs (numpy's and the interpreter's
    caches) either: for a caller that times its first solve."""
    from .costs import make_cost
    from .phase_one import strictly_feasible_forces
    from .random_grasp import random_grasp
    from .solve import solve

    problem = random_grasp(np.random.default_rng(0), 3)
    affine = AffineSet(problem)
    cost = make_cost("phi", problem)
    workspace = Workspace(cost, affine)
    CompiledRecursion(cost, affine, "reduced", workspace)
    CompiledDikin(cost, affine, "reduced", workspace)
    CompiledNewton(cost, affine, "reduced", workspace)
    CompiledFlow("flow14", cost, affine, workspace)
    start = strictly_feasible_forces(affine, kernel="compiled")  # phase I's kernels
    if CompiledRetarget.available():
        CompiledRetarget(affine, problem.mu, start, 0.01)  # (any forces serve as the internal force here)
    warm_up_setpoint_check()
    for method in ("rec17", "dikin", "newton"):
        for cost_name in ("phi", "psi"):
            solve(problem, cost_name, method, max_iterations=3, kernel="compiled")


# --- the held grasp's tick: the float retarget and squeeze, the setpoint check --------------------

class CompiledRetarget:
    """:meth:`arithmetic.FloatIterate.retarget` (the least shift, then the
    squeeze search) and :meth:`~arithmetic.FloatIterate.squeezed` on
    :func:`kernels.float_retarget` and :func:`kernels.squeezed`, for one
    grasp: the shift matrix (3N, 6), the squeeze grid's unit and the buffers
    allocated (and the kernels compiled or loaded) here, once.

    internal_force: (N, 3) the plan's internal force (mean normal 1 N), or
    None; margin: N; squeeze_bits, limit: the grid (2**-bits of the internal
    force) and the largest squeeze searched, in grid steps.
    """

    #: :meth:`retarget`'s answer when no squeeze restores the margin.
    NONE = -1

    def __init__(self, affine: AffineSet, mu: np.ndarray, internal_force: np.ndarray | None, margin: float,
                 squeeze_bits: int = 16, limit: int = 1 << 36):
        n = mu.shape[0]
        self.shift_matrix = np.ascontiguousarray(affine.shift_matrix(), float)
        self.mu = np.ascontiguousarray(mu, float)
        self.squeeze = internal_force is not None
        self.one = 1 << squeeze_bits
        self.internal = np.zeros((n, 3)) if internal_force is None else np.array(internal_force, float, order="C")
        self.unit = self.internal / self.one
        self.margin, self.limit = float(margin), int(limit)
        self._change, self._moved, self._trial = np.empty(6), np.empty((n, 3)), np.empty((n, 3))
        self._squeezed = np.empty((n, 3))
        probe, zero = np.zeros((n, 3)), np.zeros(6)
        warm_up([(kernels.float_retarget, (probe, self.shift_matrix, zero, zero, *self._constants())),
                 (kernels.squeezed, (probe, self.internal, 0.0, self._squeezed))])

    @staticmethod
    def available() -> bool:
        """Whether numpy's BLAS could be bound (:mod:`numpy_lapack`: the shift is its gemv)."""
        from . import numpy_lapack

        return numpy_lapack.available()

    def _constants(self) -> tuple:
        return (self.unit, self.squeeze, self.mu, self.margin, self.limit, self.one, self._change, self._moved,
                self._trial)

    def retarget(self, forces: np.ndarray, old_wrench: np.ndarray, new_wrench: np.ndarray) -> int:
        """Forces (N, 3) N, C-contiguous, moved in place from a balance of
        ``old_wrench`` (6,) to one of ``new_wrench`` (6,) inside the margin;
        returns the squeeze in grid steps (0: none needed), or NONE (forces
        unchanged) when no squeeze up to the limit (or no internal force)
        restores the margin."""
        return kernels.float_retarget(forces, self.shift_matrix, np.ascontiguousarray(old_wrench, float),
                                      np.ascontiguousarray(new_wrench, float), *self._constants())

    def squeezed(self, forces: np.ndarray, normal_force: float) -> np.ndarray:
        """``forces + normal_force internal_force`` (N, 3) N: this object's
        buffer, overwritten by the next call."""
        kernels.squeezed(forces, self.internal, float(normal_force), self._squeezed)
        return self._squeezed


def setpoint_problem_found(setpoints: np.ndarray, mu: np.ndarray, margin: float, max_normal: float,
                           max_tangential: float) -> bool:
    """Whether :func:`safety.setpoint_problems` lists anything for setpoints
    (N, 3) N (:func:`kernels.setpoint_problem_found`; call
    :func:`warm_up_setpoint_check` first, outside the tick)."""
    return kernels.setpoint_problem_found(np.ascontiguousarray(setpoints, float), np.ascontiguousarray(mu, float),
                                          float(margin), float(max_normal), float(max_tangential))


def warm_up_setpoint_check() -> None:
    """Compile or load :func:`kernels.setpoint_problem_found`."""
    warm_up([(kernels.setpoint_problem_found, (np.zeros((1, 3)), np.ones(1), 0.0, 1.0, 1.0))])
