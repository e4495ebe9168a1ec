# Phase I: a strictly feasible start point, or a proof-backed report that none exists.
"""Find forces with ``W c = -f_ext`` strictly inside every friction cone.

Homogenised and normalised, the question becomes the compact problem

    maximise s  over (c, t, s)
    subject to  W c + t f_ext = 0,   sum_i c_i1 + t = 1,
                P_i(c) - s I > 0 (the cone with margin s),   t - s > 0,

whose optimum s* is positive exactly when a strictly feasible force exists
(then c / t is one). It is solved by a barrier method on
``-tau s - sum_i log det(P_i(c) - s I) - log(t - s)``: a feasible-start
equality-constrained Newton method, tau growing tenfold per centring. After
each centring ``s* <= s + nu / tau`` (nu = 3N + 1), which proves
infeasibility once that bound drops to zero. The number of Newton steps is
bounded, so the answer comes in bounded time.

Numerically: f_ext is taken in units of its least-norm balance, so t is of
order one for a 1e-4 N and a 1e3 N wrench alike; the Newton steps are taken
in an orthonormal basis of the equality system's null space (Cholesky of
the reduced Hessian, equilibrated, with an SVD fallback), so the iterates
keep ``W c + t f_ext = 0`` to rounding however ill-conditioned the barrier
gets next to the edge of feasibility (solving the full KKT system lost it
there by 1e-8, more than the margin); and every centring's c / t is tried,
so a strictly feasible point once seen is returned rather than lost.

``kernel="compiled"`` runs each centring's Newton steps in
:func:`kernels.phase_one_centre` (:class:`_CompiledCentring`: buffers
allocated once per call, BLAS and LAPACK from numpy's own library through
:mod:`numpy_lapack`, so every product and factor is this reference's to the
bit); the rest (the start, the candidates, tau) stays here, as does the rare
SVD fallback of :func:`_newton_step` (taken in numpy where the kernel's
Cholesky fails). Without numpy's library the reference runs.
"""

from __future__ import annotations

import numpy as np

from . import cone
from .errors import InfeasibleGraspError
from .projection import AffineSet

MAX_NEWTON_STEPS = 400
#: Newton steps of one centring; a centring that needs more (rounding near the
#: edge) stops there and tau grows anyway.
MAX_CENTRING_STEPS = 50
#: Normalised margins (the normal forces and t sum to 1) below this count as
#: none: a wrench whose best margin is smaller may be refused.
MARGIN_FLOOR = 1e-12
CENTRING_TOLERANCE = 1e-9
#: Singular values of the equality system below this, relative, are dependent rows.
RANK_TOLERANCE = 1e-12


def strictly_feasible_forces(affine: AffineSet, kernel: str | None = None) -> np.ndarray:
    """Forces (N, 3) in N with W c = -f_ext strictly inside every cone.

    The wrench is taken in units of its least-norm balance (so t is of
    order one whatever the magnitude), every Newton step lies in the null
    space of the equality system (so the balance holds to rounding however
    ill-conditioned the barrier's Hessian), and the point ``c / t`` of every
    centring is tried: the first well-centred strictly feasible one is
    returned, else the best strictly feasible one seen. Raises
    InfeasibleGraspError when the wrench cannot be balanced with a
    normalised cone margin above MARGIN_FLOOR, or in MAX_NEWTON_STEPS steps.
    kernel: "compiled" (the Newton steps in numba, the same points and
    verdicts) or "numpy"; None: the process default (:func:`compiled.resolve_kernel`).
    """
    from .compiled import resolve_kernel  # (compiled imports the optimizer; phase I is imported by it)

    mu = affine.mu
    n = mu.shape[0]
    unit = _force_unit(affine)
    point, null_basis = _start(affine, unit)
    centre = _centre
    if resolve_kernel(kernel) == "compiled" and _CompiledCentring.available():
        centre = _CompiledCentring(mu, null_basis).centre
    barrier_parameter = 3 * n + 1
    tau = 1.0
    steps = 0
    best, best_margin = None, 0.0
    while steps < MAX_NEWTON_STEPS:
        steps += centre(point, null_basis, mu, tau, min(MAX_CENTRING_STEPS, MAX_NEWTON_STEPS - steps))
        margin = point[-1]
        upper_bound = margin + barrier_parameter / tau
        candidate, candidate_margin = _candidate(affine, point, unit)
        if candidate_margin > 0 and margin > 0 and margin >= 0.25 * upper_bound:
            return candidate
        if candidate_margin > best_margin:
            best, best_margin = candidate, candidate_margin
        if upper_bound <= MARGIN_FLOOR or barrier_parameter / tau <= MARGIN_FLOOR:
            # no margin, or one so small (the bound is as tight as the floor) that rounding
            # takes it away: its forces fail the strict test above
            reason = f"cannot be balanced inside the friction cones (best normalised cone margin <= {upper_bound:.3g})"
            break
        tau *= 10.0
    else:
        reason = f"no strictly feasible forces found in {MAX_NEWTON_STEPS} Newton steps"
    if best is None:
        raise InfeasibleGraspError(f"external_wrench: {reason}")
    return best


def _candidate(affine: AffineSet, point: np.ndarray, unit: float) -> tuple[np.ndarray | None, float]:
    """The forces (N, 3) N of ``c / t`` at a phase I point, moved onto the
    affine set, and their smallest cone margin in the normalised units of
    the point (positive: strictly feasible); (None, -inf) when t <= 0."""
    n = affine.mu.shape[0]
    total = point[3 * n]
    if not total > 0:
        return None, -np.inf
    candidate = affine.project(point[:3 * n].reshape(n, 3) * (unit / total))
    return candidate, float(np.min(cone.cone_margin(candidate, affine.mu))) * total / unit


def _force_unit(affine: AffineSet) -> float:
    """The RMS contact force (N) of the least-norm balance, 1 N for none."""
    least_norm = float(np.linalg.norm(affine.target)) / np.sqrt(affine.mu.shape[0])
    return least_norm if least_norm > 0 else 1.0


def _start(affine: AffineSet, unit: float) -> tuple[np.ndarray, np.ndarray]:
    """A point (3N + 2,) = (c / unit, t, s) of the equality system
    ``constraint c = t target / unit``, ``sum_i c_i1 + t = 1`` inside the
    barrier's domain, and an orthonormal basis (3N + 2, k) of the system's
    null space. Raises InfeasibleGraspError when the system has no solution
    (the wrench needs a negative total normal force)."""
    n = affine.mu.shape[0]
    equality = np.zeros((affine.rank + 1, 3 * n + 2))
    equality[:affine.rank, :3 * n] = affine.constraint
    equality[:affine.rank, 3 * n] = -affine.target / unit
    equality[affine.rank, 0:3 * n:3] = 1.0
    equality[affine.rank, 3 * n] = 1.0
    rhs = np.zeros(affine.rank + 1)
    rhs[-1] = 1.0
    left, singular, right = np.linalg.svd(equality)
    rank = int(np.sum(singular > RANK_TOLERANCE * singular[0]))
    point = right[:rank].T @ ((left[:, :rank].T @ rhs) / singular[:rank])
    if np.linalg.norm(equality @ point - rhs) > 1e-9:
        raise InfeasibleGraspError("external_wrench: cannot be balanced by forces with a positive "
                                   "total normal force")
    forces = point[:3 * n].reshape(n, 3)
    point[-1] = min(np.min(cone.cone_margin(forces, affine.mu)), point[3 * n]) - 1.0
    return point, right[rank:].T


def _barrier_terms(point: np.ndarray, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The barrier's arguments at point: per contact ``a = mu c1 - s``, the
    tangential forces u (N, 2) and ``q = a^2 - |u|^2``; and ``t - s``."""
    n = mu.shape[0]
    forces = point[:3 * n].reshape(n, 3)
    a = mu * forces[:, 0] - point[-1]
    u = forces[:, 1:]
    return a, u, a * a - np.sum(u * u, axis=1), point[3 * n] - point[-1]


def _barrier_value(point: np.ndarray, mu: np.ndarray, tau: float) -> float:
    """``-tau s - sum_i log det(P_i(c) - s I) - log(t - s)``; +inf outside its domain."""
    a, _, q, slack = _barrier_terms(point, mu)
    if not (np.all(a > 0) and np.all(q > 0) and slack > 0):  # NaN (an overflow) fails too
        return np.inf
    return float(-tau * point[-1] - np.sum(np.log(a) + np.log(q)) - np.log(slack))


def _barrier_derivatives(point: np.ndarray, mu: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Gradient (3N + 2,) and Hessian of the barrier inside its domain."""
    a, u, q, slack = _barrier_terms(point, mu)
    n = mu.shape[0]
    d_a = -1 / a - 2 * a / q
    d_aa = 1 / a ** 2 - 2 / q + 4 * a * a / q ** 2
    d_au = -4 * a[:, None] * u / q[:, None] ** 2
    # per contact, in (c1, c2, c3): the chain rule through a = mu c1 - s
    gradient_c = np.column_stack([mu * d_a, 2 * u / q[:, None]])
    blocks = np.empty((n, 3, 3))
    blocks[:, 0, 0] = mu ** 2 * d_aa
    blocks[:, 0, 1:] = blocks[:, 1:, 0] = mu[:, None] * d_au
    blocks[:, 1:, 1:] = 2 * np.eye(2) / q[:, None, None] + 4 * u[:, :, None] * u[:, None, :] / q[:, None, None] ** 2
    with_margin = -np.column_stack([mu * d_aa, d_au])  # second derivatives in (c, s)
    gradient = np.concatenate([gradient_c.ravel(), [-1 / slack, -tau - np.sum(d_a) + 1 / slack]])
    hessian = np.zeros((3 * n + 2, 3 * n + 2))
    for i in range(n):
        hessian[3 * i:3 * i + 3, 3 * i:3 * i + 3] = blocks[i]
    hessian[:3 * n, -1] = hessian[-1, :3 * n] = with_margin.ravel()
    hessian[-1, -1] = np.sum(d_aa) + 1 / slack ** 2
    hessian[-2, -2] = 1 / slack ** 2
    hessian[-2, -1] = hessian[-1, -2] = -1 / slack ** 2
    return gradient, hessian


def _centre(point: np.ndarray, null_basis: np.ndarray, mu: np.ndarray, tau: float,
            budget: int) -> int:
    """Newton steps towards the centre for tau, in place, each in the span
    of ``null_basis`` (so the equality system keeps holding); returns steps used."""
    value = _barrier_value(point, mu, tau)
    for used in range(1, budget + 1):
        gradient, hessian = _barrier_derivatives(point, mu, tau)
        step = null_basis @ _newton_step(null_basis.T @ hessian @ null_basis, null_basis.T @ gradient)
        value = _damped_step(point, step, gradient, mu, tau, value)
        if value is None:
            return used
    return budget


def _damped_step(point: np.ndarray, step: np.ndarray, gradient: np.ndarray, mu: np.ndarray, tau: float,
                 value: float) -> float | None:
    """The backtracking line search along a Newton step (3N + 2,) from
    point, which it moves in place; returns the barrier value there, or None
    when the centring ends: centred (or a NaN step), or no step length
    lowers the barrier enough (point unchanged)."""
    decrement = -gradient @ step
    if not decrement / 2 > CENTRING_TOLERANCE:  # centred (or a NaN step)
        return None
    alpha = 1.0
    while not (trial := _barrier_value(point + alpha * step, mu, tau)) <= value - 0.25 * alpha * decrement:
        alpha *= 0.5
        if alpha < 1e-12:
            return None
    point += alpha * step
    return trial


def _newton_step(hessian: np.ndarray, gradient: np.ndarray) -> np.ndarray:
    """``-hessian^-1 gradient`` for a symmetric positive definite hessian
    (k, k): Cholesky of its diagonally equilibrated form, SVD least squares
    when that is not positive definite to working precision."""
    diagonal = np.sqrt(np.abs(np.diag(hessian)))
    equilibrated = hessian / diagonal[:, None] / diagonal[None, :]
    try:
        factor = np.linalg.cholesky(equilibrated)
        return -np.linalg.solve(factor.T, np.linalg.solve(factor, gradient / diagonal)) / diagonal
    except np.linalg.LinAlgError:
        return -np.linalg.lstsq(equilibrated, gradient / diagonal, rcond=None)[0] / diagonal


class _CompiledCentring:
    """:func:`_centre` on :func:`kernels.phase_one_centre`, for one phase I:
    the buffers of N contacts and a null space of dimension k, allocated
    once; a step allocates nothing (but the rare SVD fallback, in numpy)."""

    def __init__(self, mu: np.ndarray, null_basis: np.ndarray):
        from . import kernels
        from .jit import warm_up

        n, (m, k) = mu.shape[0], null_basis.shape
        self.kernel = kernels.phase_one_centre
        self.mu = np.ascontiguousarray(mu, float)
        self.transposed_basis = np.ascontiguousarray(null_basis.T)  # the reference's Z' (Z is F-ordered)
        self.logs, self.first, self.second = np.empty(n), np.empty(n), np.empty(n)
        self.gradient, self.step, self.trial = np.empty(m), np.empty(m), np.empty(m)
        self.hessian = np.zeros((m, m))
        self.projected = np.empty((k, m))
        self.reduced = np.empty((k, k))
        self.reduced_gradient, self.diagonal, self.newton = np.empty(k), np.empty(k), np.empty(k)
        self.factor, self.system = np.empty(k * k), np.empty(k * k)
        self.pivots, self.integers = np.empty(k, np.int64), np.zeros(4, np.int64)
        self._buffers = (self.logs, self.first, self.second, self.gradient, self.hessian, self.projected,
                         self.reduced, self.reduced_gradient, self.diagonal, self.factor, self.system,
                         self.pivots, self.integers, self.newton, self.step, self.trial)
        probe = np.zeros(m)  # outside the barrier's domain: no step is taken
        warm_up([(self.kernel, (probe, self.transposed_basis, self.mu, 1.0, 2.0, 1, *self._buffers))])

    @staticmethod
    def available() -> bool:
        """Whether numpy's BLAS and LAPACK could be bound (:mod:`numpy_lapack`)."""
        from . import numpy_lapack

        return numpy_lapack.available()

    def centre(self, point: np.ndarray, null_basis: np.ndarray, mu: np.ndarray, tau: float, budget: int) -> int:
        """:func:`_centre` (the same arguments): the steps in the kernel; a
        step whose Cholesky fails is finished here, as the reference does it."""
        used = 0
        while True:
            steps, fallback = self.kernel(point, self.transposed_basis, self.mu, tau, 2.0, budget - used,
                                          *self._buffers)
            used += steps
            if not fallback:
                return used
            # the kernel left this step's gradient and reduced system in its buffers
            step = null_basis @ _newton_step(self.reduced, self.reduced_gradient)
            if _damped_step(point, step, self.gradient, mu, tau, _barrier_value(point, mu, tau)) is None:
                return used
            if used == budget:
                return used
