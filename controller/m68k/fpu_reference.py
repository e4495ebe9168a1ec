# The oracle of the FPU kernel: the host's float tick with its BLAS products as index-order loops and hypot as a square root.
"""``--arith m68k-fpu`` runs the float tick (:class:`controller.arithmetic.FloatIterate`
on a :class:`~controller.optim.compiled.CompiledRecursion`:
:func:`kernels.recursion_step` with the reduced projector and Phi,
:func:`kernels.float_retarget`, :func:`kernels.squeezed`) as C doubles on the
68040's FPU (:file:`tick_fpu.c`). Three of that tick's operations have no
fixed order of IEEE operations that another machine can repeat: the
product with Q-bar and the line's slope (numba's BLAS gemv and ddot) and
the retarget's shift (numpy's OpenBLAS gemv) run OpenBLAS kernels chosen
for the host's CPU, which block the sums and fuse multiply-adds; and the
cone test's ``math.hypot`` is libm's own algorithm. This module is that
tick with those three spelled out — each sum in index order from 0.0, and
``sqrt(x * x + y * y)`` — and every other operation the float tick's own
kernel (called, not copied). The C kernel is this module, operation for
operation, so it is bit-identical to it (tests/controller/test_m68k_fpu.py);
this module agrees with the float tick to rounding (the same test bounds
the difference).

numba compiles without fastmath, so LLVM neither contracts a multiply and
an add into an FMA nor reorders a sum: each operation rounds once to
double, as the FPU's do at the precision the kernel sets.
"""

from __future__ import annotations

import numpy as np

from ..optim import kernels
from ..optim.jit import kernel, warm_up


@kernel
def reduced_direction(projector, force_gradient_, out):
    """``-Q-bar vec(grad)`` (N, 3) into ``out``: each row's sum in index order from 0.0."""
    flat_gradient = force_gradient_.reshape(force_gradient_.size)
    flat = out.reshape(out.size)
    for row in range(flat.size):
        total = 0.0
        for col in range(flat.size):
            total += projector[row, col] * flat_gradient[col]
        flat[row] = -total


@kernel
def recursion_step(forces, mu, wp, wi, scale, linear_gradient, forms, projector, p_inverse, gradient,
                   force_gradient_, direction, terms, candidate):
    """:func:`kernels.recursion_step` (reduced, Phi) with the product and the slope as loops:
    candidate (N, 3) the new forces (may be ``forces``); returns (alpha, cost change)."""
    kernels.euclidean_gradient(forces, mu, wp, wi, True, p_inverse, gradient)
    kernels.force_gradient(gradient, mu, force_gradient_)
    reduced_direction(projector, force_gradient_, direction)
    _, max_step = kernels.line_function(forces, direction, scale, linear_gradient, forms, terms)
    slope = 0.0
    for i in range(forces.shape[0]):
        for j in range(3):
            slope += direction[i, j] * linear_gradient[3 * i + j]
    alpha = kernels.minimize_on_line(terms, False, slope, max_step, np.inf)
    for i in range(forces.shape[0]):
        for j in range(3):
            candidate[i, j] = forces[i, j] + alpha * direction[i, j]
    return alpha, kernels.line_change(terms, False, slope, max_step, alpha)


@kernel
def float_retarget(forces, shift_matrix, old_wrench, new_wrench, unit, squeeze, mu, margin, limit, one,
                   change, moved, trial):
    """:func:`kernels.float_retarget` with the shift ``S (new - old)`` as a loop per row and
    :func:`kernels.margins_above` in its plain form: forces (N, 3) moved in place; returns the squeeze
    j (0: none) or -1 (forces unchanged)."""
    for r in range(6):
        change[r] = new_wrench[r] - old_wrench[r]
    for i in range(forces.shape[0]):
        for j in range(3):
            total = 0.0
            for r in range(6):
                total += shift_matrix[3 * i + j, r] * change[r]
            moved[i, j] = forces[i, j] + total
    return kernels.squeeze_moved(forces, moved, unit, squeeze, mu, margin, limit, one, True, trial)


class FpuReference:
    """The oracle for one grasp: the constants of :class:`controller.m68k.fpu_machine.FpuConstants`
    and the buffers allocated (and the kernels compiled or loaded) here."""

    def __init__(self, constants):
        self.constants = c = constants
        n = c.mu.shape[0]
        self._buffers = (np.empty((n, 3, 3)), np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3)),
                         np.empty((n, 8)))
        self._retarget_buffers = (np.empty(6), np.empty((n, 3)), np.empty((n, 3)))
        probe = np.tile([1.0, 0.0, 0.0], (n, 1))
        warm_up([(recursion_step, (probe.copy(), *self._step_constants(), probe.copy())),
                 (float_retarget, (probe.copy(), c.shift_matrix, np.zeros(6), np.zeros(6), *self._retarget_constants()))])

    def _step_constants(self) -> tuple:
        c = self.constants
        return (c.mu, c.wp, c.wi, c.scale, c.linear_gradient, c.forms, c.projector, *self._buffers)

    def _retarget_constants(self) -> tuple:
        c = self.constants
        return (c.unit, c.internal is not None, c.mu, c.margin, c.limit, c.one, *self._retarget_buffers)

    def step(self, forces: np.ndarray) -> tuple[float, float]:
        """One step of (17) on forces (N, 3) N, C-contiguous, in place; (alpha, cost change)."""
        return recursion_step(forces, *self._step_constants(), forces)

    def retarget(self, forces: np.ndarray, old_wrench: np.ndarray, new_wrench: np.ndarray) -> int:
        """:meth:`CompiledRetarget.retarget` of the oracle: forces moved in place; the squeeze or -1."""
        return float_retarget(forces, self.constants.shift_matrix, np.ascontiguousarray(old_wrench, float),
                              np.ascontiguousarray(new_wrench, float), *self._retarget_constants())

    def squeezed(self, forces: np.ndarray, normal_force: float) -> np.ndarray:
        """``forces + normal_force internal_force`` (N, 3) N (:func:`kernels.squeezed`, a new array)."""
        out = np.empty_like(forces)
        kernels.squeezed(forces, self.constants.internal_or_zero, float(normal_force), out)
        return out
