# Compiled (numba) kernels of the float optimizer, named after the numpy reference functions they mirror.
"""The hot paths of :mod:`cone`, :mod:`costs`, :mod:`line_search`,
:mod:`recursion`, :mod:`metric`, :mod:`dikin`, :mod:`newton` and
:mod:`phase_one`, and of the tick's float retarget, squeeze and setpoint
check (:mod:`controller.arithmetic`, :mod:`controller.safety`), compiled
with numba (:func:`controller.optim.jit.kernel`: nopython, cached). Phase I
calls numpy's own BLAS and LAPACK through :mod:`numpy_lapack`, so that its
products and factors round as the reference's do.

Each kernel has the name of the numpy function it mirrors and follows it
line by line, so the two read side by side; the numpy code stays the
reference and the test oracle (tests/controller/test_kernels.py). Kernels
write into buffers allocated once per grasp (:mod:`compiled`) and allocate
nothing themselves, except :func:`least_squares`, whose SVD fallback for a
rank-deficient Dikin system (never on a force-closure grasp) allocates.
They keep numba's reference counting (not ``leaf``): their products come
from BLAS through numba's ``np.dot``, which needs it.

Shapes: forces, directions (N, 3) in N; mu (N,); blocks (N, 3, 3);
``inverse_barrier`` selects Phi (6) (True) or Psi (7) (False).

The constants come from the reference modules; numba freezes them into the
cached code and does not see a later change of them (nor of a function in
another file): clear ``__pycache__`` after such an edit (the equality tests
would fail on a stale cache).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import kernel
from .line_search import MAX_LINE_ITERATIONS, STEP_TOLERANCE
from .metric import NEWTON_DECREMENT_LIMIT, ROUNDING_FACTOR

EPS = float(np.finfo(np.float64).eps)


# --- cone.py -------------------------------------------------------------------------------------

@kernel
def inverse(forces, mu, out):
    """Blocks of P^-1 (N, 3, 3) into ``out``, closed form (adjugate over determinant) of (3)."""
    for i in range(forces.shape[0]):
        a = mu[i] * forces[i, 0]
        x, y = forces[i, 1], forces[i, 2]
        determinant = a * (a * a - x * x - y * y)
        out[i, 0, 0] = (a * a - y * y) / determinant
        out[i, 1, 1] = (a * a - x * x) / determinant
        out[i, 2, 2] = (a * a) / determinant
        out[i, 0, 1] = out[i, 1, 0] = (x * y) / determinant
        out[i, 0, 2] = out[i, 2, 0] = (-a * x) / determinant
        out[i, 1, 2] = out[i, 2, 1] = (-a * y) / determinant


@kernel
def log_det(forces, mu):
    """``log det P`` summed over contacts; -inf outside the open cones."""
    total = 0.0
    for i in range(forces.shape[0]):
        a = mu[i] * forces[i, 0]
        radial = a * a - forces[i, 1] ** 2 - forces[i, 2] ** 2
        if a <= 0 or radial <= 0:
            return -np.inf
        total += math.log(a) + math.log(radial)
    return total


@kernel
def is_strictly_feasible(forces, mu):
    """True when every contact is strictly inside its cone (P > 0)."""
    for i in range(forces.shape[0]):
        if not mu[i] * forces[i, 0] - math.hypot(forces[i, 1], forces[i, 2]) > 0:
            return False
    return True


@kernel
def force_gradient(blocks, mu, out):
    """Adjoint of the embedding (N, 3) into ``out``: a gradient in P to one in c."""
    for i in range(blocks.shape[0]):
        out[i, 0] = mu[i] * (blocks[i, 0, 0] + blocks[i, 1, 1] + blocks[i, 2, 2])
        out[i, 1] = blocks[i, 0, 2] + blocks[i, 2, 0]
        out[i, 2] = blocks[i, 1, 2] + blocks[i, 2, 1]


@kernel
def power(forces, mu, exponent, out):
    """Blocks P^exponent (N, 3, 3) into ``out`` from the closed-form eigenvectors of (3)."""
    half = math.sqrt(0.5)
    for i in range(forces.shape[0]):
        a = mu[i] * forces[i, 0]
        radius = math.hypot(forces[i, 1], forces[i, 2])
        u1, u2 = (forces[i, 1] / radius, forces[i, 2] / radius) if radius > 0 else (1.0, 0.0)
        if exponent == 0.5:
            w0, w1, w2 = math.sqrt(a), math.sqrt(a + radius), math.sqrt(a - radius)
        elif exponent == -0.5:
            w0, w1, w2 = 1.0 / math.sqrt(a), 1.0 / math.sqrt(a + radius), 1.0 / math.sqrt(a - radius)
        else:
            w0, w1, w2 = a ** exponent, (a + radius) ** exponent, (a - radius) ** exponent
        first = (u2, -u1, 0.0)
        second = (half * u1, half * u2, half)
        third = (half * u1, half * u2, -half)
        for r in range(3):
            for c in range(3):
                out[i, r, c] = ((0.0 + w0 * first[r] * first[c]) + w1 * second[r] * second[c]) + w2 * third[r] * third[c]


@kernel
def whitened_basis(inverse_root, mu, out):
    """Blocks (N, 3, 3, 3) ``P^-1/2 E_k P^-1/2`` (k on axis 1) into ``out``."""
    for i in range(inverse_root.shape[0]):
        for r in range(3):
            for c in range(3):
                square = 0.0
                for j in range(3):
                    square += inverse_root[i, r, j] * inverse_root[i, j, c]
                out[i, 0, r, c] = mu[i] * square
                out[i, 1, r, c] = inverse_root[i, r, 0] * inverse_root[i, c, 2] + inverse_root[i, r, 2] * inverse_root[i, c, 0]
                out[i, 2, r, c] = inverse_root[i, r, 1] * inverse_root[i, c, 2] + inverse_root[i, r, 2] * inverse_root[i, c, 1]


@kernel
def sandwich(left, middle, right, out):
    """``left @ middle @ right`` per block (N, 3, 3) into ``out``."""
    for i in range(left.shape[0]):
        for r in range(3):
            row = (left[i, r, 0] * middle[i, 0, 0] + left[i, r, 1] * middle[i, 1, 0] + left[i, r, 2] * middle[i, 2, 0],
                   left[i, r, 0] * middle[i, 0, 1] + left[i, r, 1] * middle[i, 1, 1] + left[i, r, 2] * middle[i, 2, 1],
                   left[i, r, 0] * middle[i, 0, 2] + left[i, r, 1] * middle[i, 1, 2] + left[i, r, 2] * middle[i, 2, 2])
            for c in range(3):
                out[i, r, c] = row[0] * right[i, 0, c] + row[1] * right[i, 1, c] + row[2] * right[i, 2, c]


# --- costs.py ------------------------------------------------------------------------------------

@kernel
def cost_value(forces, mu, wi, linear_gradient, inverse_barrier, p_inverse):
    """Phi (6) or Psi (7) at forces (N, 3); +inf outside the open cones.
    ``p_inverse``: (N, 3, 3) scratch."""
    weight = np.dot(forces.reshape(forces.size), linear_gradient)  # BLAS, as the reference's
    if not inverse_barrier:
        value = log_det(forces, mu)
        return weight - value if np.isfinite(value) else np.inf
    if not is_strictly_feasible(forces, mu):
        return np.inf
    inverse(forces, mu, p_inverse)
    barrier = 0.0
    for i in range(forces.shape[0]):
        for r in range(3):
            for c in range(3):
                barrier += wi[i, r, c] * p_inverse[i, c, r]  # Tr(Wi P^-1)
    return weight + barrier


@kernel
def euclidean_gradient(forces, mu, wp, wi, inverse_barrier, p_inverse, out):
    """Euclidean gradient blocks (N, 3, 3) into ``out``: ``Wp - P^-1 Wi P^-1``
    (Phi) or ``Wp - P^-1`` (Psi), (9) and (10) before the metric."""
    inverse(forces, mu, p_inverse)
    if inverse_barrier:
        sandwich(p_inverse, wi, p_inverse, out)
    for i in range(forces.shape[0]):
        for r in range(3):
            for c in range(3):
                out[i, r, c] = wp[i, r, c] - (out[i, r, c] if inverse_barrier else p_inverse[i, r, c])


# --- line_search.py ------------------------------------------------------------------------------

@kernel
def _form(left, form, right):
    """left' F right for (3,) tuples and a 3x3 form."""
    total = 0.0
    for c in range(3):
        total += (left[0] * form[0, c] + left[1] * form[1, c] + left[2] * form[2, c]) * right[c]
    return total


@kernel
def line_function(forces, direction, scale, linear_gradient, forms, terms):
    """The closed-form line of :class:`line_search.LineFunction` along
    ``forces + alpha direction``: fills ``terms`` (N, 8) — for Psi (one
    form) the three eigenvalues in columns 0-2, for Phi (two forms)
    ``(n0, 2 n1, n2, a0, da, q0, 2 q1, q2)`` — and returns (slope, max_step)."""
    slope = np.dot(direction.reshape(direction.size), linear_gradient)  # BLAS, as the reference's
    is_log_det = forms.shape[1] == 1
    max_step = np.inf
    for i in range(forces.shape[0]):
        v = (forces[i, 0] * scale[i, 0], forces[i, 1] * scale[i, 1], forces[i, 2] * scale[i, 2])
        dv = (direction[i, 0] * scale[i, 0], direction[i, 1] * scale[i, 1], direction[i, 2] * scale[i, 2])
        a0, da = v[0], dv[0]
        q0, q1, q2 = _form(v, forms[i, 0], v), _form(v, forms[i, 0], dv), _form(dv, forms[i, 0], dv)
        # roots of 1 + 2 h alpha + p alpha^2 = (1 + l1 alpha)(1 + l2 alpha)
        half, product = q1 / q0, q2 / q0
        larger = half + math.copysign(math.sqrt(max(half * half - product, 0.0)), half)
        eigenvalues = (da / a0, larger, product / larger if larger else 0.0)
        for value in eigenvalues:
            if value < 0:
                max_step = min(max_step, -1.0 / value)
        if is_log_det:
            terms[i, 0], terms[i, 1], terms[i, 2] = eigenvalues
        else:
            n0, n1, n2 = _form(v, forms[i, 1], v), _form(v, forms[i, 1], dv), _form(dv, forms[i, 1], dv)
            terms[i, 0], terms[i, 1], terms[i, 2], terms[i, 3] = n0, 2 * n1, n2, a0
            terms[i, 4], terms[i, 5], terms[i, 6], terms[i, 7] = da, q0, 2 * q1, q2
    return slope, max_step


@kernel
def line_change(terms, is_log_det, slope, max_step, alpha):
    """Cost change phi(alpha) - phi(0); +inf at or beyond the boundary."""
    if not (0 <= alpha < max_step):
        return np.inf
    total = 0.0
    if is_log_det:
        for i in range(terms.shape[0]):
            for j in range(3):
                total += math.log1p(alpha * terms[i, j])
        return slope * alpha - total
    for i in range(terms.shape[0]):
        n0, n1, n2, a0, da, q0, q1, q2 = (terms[i, 0], terms[i, 1], terms[i, 2], terms[i, 3],
                                          terms[i, 4], terms[i, 5], terms[i, 6], terms[i, 7])
        d0 = a0 * q0
        numerator = alpha * ((n1 * d0 - n0 * (da * q0 + a0 * q1))
                             + alpha * ((n2 * d0 - n0 * (da * q1 + a0 * q2)) - alpha * n0 * da * q2))
        total += numerator / ((a0 + alpha * da) * (q0 + alpha * (q1 + alpha * q2)) * d0)
    return slope * alpha + total


@kernel
def line_derivatives(terms, is_log_det, slope, alpha):
    """First and second derivative of phi at alpha (inside the cones)."""
    first = slope
    second = 0.0
    if is_log_det:
        for i in range(terms.shape[0]):
            for j in range(3):
                value = terms[i, j]
                ratio = value / (1.0 + alpha * value)
                first -= ratio
                second += ratio * ratio
        return first, second
    for i in range(terms.shape[0]):
        n0, n1, n2, a0, da, q0, q1, q2 = (terms[i, 0], terms[i, 1], terms[i, 2], terms[i, 3],
                                          terms[i, 4], terms[i, 5], terms[i, 6], terms[i, 7])
        a = a0 + alpha * da
        q = q0 + alpha * (q1 + alpha * q2)
        dq = q1 + 2 * alpha * q2
        d = a * q
        dd = da * q + a * dq
        ddd = 2 * da * dq + 2 * a * q2
        n = n0 + alpha * (n1 + alpha * n2)
        dn = n1 + 2 * alpha * n2
        term = (dn * d - n * dd) / (d * d)
        first += term
        second += (2 * n2 * d - n * ddd) / (d * d) - 2 * dd * term / d
    return first, second


@kernel
def minimize_on_line(terms, is_log_det, slope, max_step, upper):
    """The alpha in [0, upper] minimising the convex cost along the line
    (the safeguarded Newton of :func:`line_search.minimize_on_line`)."""
    boundary = max_step
    high = min(upper, boundary)
    if high < boundary and line_derivatives(terms, is_log_det, slope, high)[0] <= 0:
        return high
    if not np.isfinite(high):
        high = 1.0
        for _ in range(MAX_LINE_ITERATIONS):
            if not line_derivatives(terms, is_log_det, slope, high)[0] < 0:
                break
            high *= 2.0
    low, alpha = 0.0, 0.0
    for _ in range(MAX_LINE_ITERATIONS):
        derivative, curvature = line_derivatives(terms, is_log_det, slope, alpha)
        if derivative == 0:
            break
        if derivative < 0:
            low = alpha
        else:
            high = alpha
        candidate = alpha - derivative / curvature if curvature > 0 else -1.0
        if abs(candidate - alpha) <= STEP_TOLERANCE * alpha:
            break
        if not low < candidate < high:
            candidate = 0.5 * (low + high)
        converged = abs(candidate - alpha) <= STEP_TOLERANCE * candidate
        alpha = candidate
        if converged or high - low <= STEP_TOLERANCE * high:
            break
    return alpha


# --- recursion.py: (17) --------------------------------------------------------------------------

@kernel
def reduced_direction(projector, force_gradient_, out):
    """``-Q-bar vec(grad)`` with the (3N, 3N) reduced projector, into ``out``
    (N, 3). The product is BLAS's (as numpy's ``@``): the direction is a
    small difference of large terms near the optimum, so the summation order
    must be the reference's for the iterates to agree to rounding."""
    flat = out.reshape(out.size)
    np.dot(projector, force_gradient_.reshape(force_gradient_.size), flat)
    for row in range(flat.size):
        flat[row] = -flat[row]


@kernel
def literal_direction(projector, gradient, mu, vec, projected, out):
    """``-Q-bar vec(grad)`` with the paper's (n^2, n^2) Q-bar on the full
    vec(P) (column-major, n = 3N), read back to forces (N, 3) in ``out``;
    ``vec``, ``projected``: (n^2,) scratch."""
    count = gradient.shape[0]
    n = 3 * count
    vec[:] = 0.0
    for i in range(count):
        for r in range(3):
            for c in range(3):
                vec[3 * i + r + n * (3 * i + c)] = -gradient[i, r, c]
    np.dot(projector, vec, projected)
    for i in range(count):
        o = 3 * i
        out[i, 0] = projected[o + n * o] / mu[i]
        out[i, 1] = projected[o + n * (o + 2)]
        out[i, 2] = projected[o + 1 + n * (o + 2)]


@kernel
def recursion_step(forces, mu, wp, wi, inverse_barrier, scale, linear_gradient, forms, projector, literal,
                   p_inverse, gradient, force_gradient_, direction, terms, vec, projected, candidate):
    """One step of (17) from forces (N, 3): the gradient, the projected
    direction (reduced or ``literal``) and the exact line search; writes the
    new forces into ``candidate`` and returns (alpha, cost change)."""
    euclidean_gradient(forces, mu, wp, wi, inverse_barrier, p_inverse, gradient)
    if literal:
        literal_direction(projector, gradient, mu, vec, projected, direction)
    else:
        force_gradient(gradient, mu, force_gradient_)
        reduced_direction(projector, force_gradient_, direction)
    slope, max_step = line_function(forces, direction, scale, linear_gradient, forms, terms)
    is_log_det = forms.shape[1] == 1
    alpha = minimize_on_line(terms, is_log_det, slope, max_step, np.inf)
    for i in range(forces.shape[0]):
        for j in range(3):
            candidate[i, j] = forces[i, j] + alpha * direction[i, j]
    return alpha, line_change(terms, is_log_det, slope, max_step, alpha)


# --- flows.py: the right-hand side of (14) -------------------------------------------------------

@kernel
def euclidean_velocity(forces, mu, wp, wi, inverse_barrier, projector, p_inverse, gradient, force_gradient_, out):
    """dc/dt (N, 3) of the Euclidean flow (14) into ``out``: ``-Q-bar`` of the
    force gradient (:meth:`GradientFlow.velocity`). The flows (15), (16) take
    theirs from :func:`constrained_gradient`."""
    euclidean_gradient(forces, mu, wp, wi, inverse_barrier, p_inverse, gradient)
    force_gradient(gradient, mu, force_gradient_)
    reduced_direction(projector, force_gradient_, out)


# --- metric.py and projection.py: V of (13) and the stopping measure -----------------------------

@kernel
def least_squares(matrix, rhs, coefficients):
    """x minimising ``|matrix x - rhs|`` (matrix (m, k), m >= k) into
    ``coefficients`` (k,), as :func:`projection._least_squares`: LAPACK's
    Householder QR (numba's, from scipy: the reference's routines, so the
    same rounding), or SVD least squares when R is singular to working
    precision. The only kernel that allocates (LAPACK's work arrays)."""
    m, k = matrix.shape
    orthogonal, triangular = np.linalg.qr(matrix)
    largest, smallest = 0.0, np.inf
    for j in range(k):
        largest = max(largest, abs(triangular[j, j]))
        smallest = min(smallest, abs(triangular[j, j]))
    if k and smallest > EPS * m * largest:
        # Q as numpy holds it (C order), so that Q' rhs is numpy's BLAS call, summed in the same order:
        # a dot product for one column (matmul's scalar case), gemv for more
        orthogonal = np.ascontiguousarray(orthogonal)
        if k == 1:
            projected = np.array([np.dot(orthogonal.reshape(m), rhs)])
        else:
            projected = np.dot(orthogonal.T, rhs)
        coefficients[:] = np.linalg.solve(triangular, projected)
    else:
        coefficients[:] = np.linalg.lstsq(matrix, rhs, EPS * max(m, k))[0]


@kernel
def constrained_gradient(forces, mu, wp, wi, inverse_barrier, null_basis,
                         root, inverse_root, linear, barrier, basis, matrix, rhs, coefficients, out):
    """V = Q vec(P grad P) of (13) in force coordinates (N, 3) into ``out``,
    and (|V|_P, scale, floor, norm limit) as :func:`metric.constrained_gradient`
    gives them. Scratch: root, inverse_root, linear, barrier (N, 3, 3);
    basis (N, 3, 3, 3); matrix (9N, k); rhs (9N,); coefficients (k,)."""
    count = forces.shape[0]
    power(forces, mu, 0.5, root)
    power(forces, mu, -0.5, inverse_root)
    sandwich(root, wp, root, linear)
    if inverse_barrier:
        sandwich(inverse_root, wi, inverse_root, barrier)
    else:
        barrier[:] = 0.0
        for i in range(count):
            barrier[i, 0, 0] = barrier[i, 1, 1] = barrier[i, 2, 2] = 1.0
    whitened_basis(inverse_root, mu, basis)
    norm = 0.0
    if null_basis.shape[1] == 0:  # one contact: the affine set is a point, V = 0
        out[:] = 0.0
    else:
        # the reference's products, from BLAS as numpy's: per contact F (9, 3) times Z_i (3, k) (for k = 1, a
        # two-finger grasp, numba's gemm and numpy's gemv agree because Z is C-contiguous on both sides: its
        # increment of 1 takes the same OpenBLAS path), then Z y and F Z y
        for i in range(count):
            np.dot(basis[i].reshape(3, 9).T, null_basis[3 * i:3 * i + 3], matrix[9 * i:9 * i + 9])
            for e in range(9):
                rhs[9 * i + e] = linear[i, e // 3, e % 3] - barrier[i, e // 3, e % 3]
        least_squares(matrix, rhs, coefficients)
        np.dot(null_basis, coefficients, out.reshape(out.size))
        np.dot(matrix, coefficients, rhs)  # rhs is free again: F Z y
        norm = math.sqrt(np.dot(rhs, rhs))
    change, largest_force = 0.0, 0.0
    for i in range(count):
        linear_i, barrier_i = 0.0, 0.0
        for r in range(3):
            for c in range(3):
                linear_i += linear[i, r, c] * linear[i, r, c]
                barrier_i += barrier[i, r, c] * barrier[i, r, c]
        radius = math.hypot(forces[i, 1], forces[i, 2])
        smallest, largest = mu[i] * forces[i, 0] - radius, mu[i] * forces[i, 0] + radius
        change_i = math.sqrt(linear_i) / math.sqrt(smallest * largest)
        if inverse_barrier:
            change_i = change_i + math.sqrt(barrier_i) / smallest
        change += change_i * change_i
        for j in range(3):
            largest_force = max(largest_force, abs(forces[i, j]))
    scale = math.sqrt(np.dot(linear.reshape(linear.size), linear.reshape(linear.size))) + math.sqrt(
        np.dot(barrier.reshape(barrier.size), barrier.reshape(barrier.size)))
    floor = EPS * largest_force * math.sqrt(change)
    limit = np.inf if inverse_barrier else NEWTON_DECREMENT_LIMIT
    return norm, scale, ROUNDING_FACTOR * floor / scale, limit


# --- newton.py: projected Newton (beyond the paper) ----------------------------------------------

@kernel
def times_embedding(blocks, mu, out):
    """``X E_k`` (N, 3, 3, 3) into ``out`` for blocks X (N, 3, 3), k on axis 1
    (:func:`newton._times_embedding`: mu X, then columns moved)."""
    for i in range(blocks.shape[0]):
        for r in range(3):
            out[i, 0, r, 0] = mu[i] * blocks[i, r, 0]
            out[i, 0, r, 1] = mu[i] * blocks[i, r, 1]
            out[i, 0, r, 2] = mu[i] * blocks[i, r, 2]
            out[i, 1, r, 0], out[i, 1, r, 1], out[i, 1, r, 2] = blocks[i, r, 2], 0.0, blocks[i, r, 0]
            out[i, 2, r, 0], out[i, 2, r, 1], out[i, 2, r, 2] = 0.0, blocks[i, r, 2], blocks[i, r, 1]


@kernel
def cost_hessian(forces, mu, wi, inverse_barrier, p_inverse, inner, left, right, out):
    """The Hessian blocks H_i (N, 3, 3) of Phi or Psi in the forces into
    ``out`` (:func:`newton.cost_hessian`). Scratch: p_inverse, inner (N, 3, 3);
    left, right (N, 3, 3, 3)."""
    inverse(forces, mu, p_inverse)
    times_embedding(p_inverse, mu, left)  # A_k = P^-1 E_k
    if inverse_barrier:
        sandwich(p_inverse, wi, p_inverse, inner)  # M = P^-1 Wi P^-1
        times_embedding(inner, mu, right)  # B_j = M E_j
    for i in range(forces.shape[0]):
        for j in range(3):
            for k in range(3):
                total = 0.0
                for r in range(3):
                    for c in range(3):
                        total += left[i, k, r, c] * (right[i, j, c, r] if inverse_barrier else left[i, j, c, r])
                out[i, j, k] = total  # Tr(A_k B_j), or Tr(A_k A_j)
        if inverse_barrier:
            for j in range(3):
                for k in range(j + 1, 3):
                    out[i, j, k] = out[i, k, j] = out[i, j, k] + out[i, k, j]
            for j in range(3):
                out[i, j, j] = out[i, j, j] + out[i, j, j]


@kernel
def cholesky_solve(matrix, rhs, solution):
    """x with ``matrix x = rhs`` (k, k) into ``solution`` by Cholesky, as
    :func:`newton.cholesky_solve`; overwrites ``matrix``'s lower triangle
    with the factor. Returns False (solution untouched) when a pivot is
    not positive."""
    k = matrix.shape[0]
    for j in range(k):
        pivot = matrix[j, j]
        if not (pivot > 0 and np.isfinite(pivot)):
            return False
        root = math.sqrt(pivot)
        matrix[j, j] = root
        for a in range(j + 1, k):
            matrix[a, j] = matrix[a, j] / root
        for a in range(j + 1, k):
            for b in range(j + 1, k):
                matrix[a, b] = matrix[a, b] - matrix[a, j] * matrix[b, j]
    for j in range(k):
        solution[j] = rhs[j]
    for j in range(k):  # L z = rhs
        solution[j] = solution[j] / matrix[j, j]
        for a in range(j + 1, k):
            solution[a] = solution[a] - matrix[a, j] * solution[j]
    for j in range(k - 1, -1, -1):  # L' x = z
        solution[j] = solution[j] / matrix[j, j]
        for a in range(j):
            solution[a] = solution[a] - matrix[j, a] * solution[j]
    return True


@kernel
def newton_step(forces, mu, wp, wi, inverse_barrier, scale, linear_gradient, forms, null_basis, p_inverse, inner,
                gradient, force_gradient_, left, right, hessian, product, reduced, reduced_gradient, solution,
                direction, terms, candidate):
    """One projected Newton step from forces (N, 3) (:meth:`NewtonRecursion.step`):
    the gradient g and Hessian blocks H_i, ``(Z' H Z) dy = -Z' g`` by Cholesky
    (the projected gradient ``-Z' g`` when a pivot is not positive), ``d = Z dy``
    and the exact line search on [0, inf), or on [0, 1 / |d|_P] when the
    step leaves the unit Dikin ellipsoid (:func:`newton.step_bound`). Writes the new forces into
    ``candidate``; returns (alpha, cost change). Scratch: product (3N, k),
    reduced (k, k), reduced_gradient and solution (k,), the rest as named."""
    count = forces.shape[0]
    k = null_basis.shape[1]
    euclidean_gradient(forces, mu, wp, wi, inverse_barrier, p_inverse, gradient)
    force_gradient(gradient, mu, force_gradient_)
    cost_hessian(forces, mu, wi, inverse_barrier, p_inverse, inner, left, right, hessian)
    for i in range(count):  # blockdiag(H_i) Z
        for r in range(3):
            for b in range(k):
                total = 0.0
                for j in range(3):
                    total += hessian[i, r, j] * null_basis[3 * i + j, b]
                product[3 * i + r, b] = total
    for a in range(k):  # Z' g and Z' H Z, summed over the rows in order
        total = 0.0
        for row in range(3 * count):
            total += null_basis[row, a] * force_gradient_[row // 3, row % 3]
        reduced_gradient[a] = -total
        for b in range(k):
            total = 0.0
            for row in range(3 * count):
                total += null_basis[row, a] * product[row, b]
            reduced[a, b] = total
    if not cholesky_solve(reduced, reduced_gradient, solution):
        for a in range(k):
            solution[a] = reduced_gradient[a]
    for row in range(3 * count):  # d = Z dy
        total = 0.0
        for a in range(k):
            total += null_basis[row, a] * solution[a]
        direction[row // 3, row % 3] = total
    if inverse_barrier:  # the Dikin ellipsoid is log det's: its Hessian blocks (Psi's are already there)
        cost_hessian(forces, mu, wi, False, p_inverse, inner, left, right, hessian)
    total = 0.0
    for i in range(count):
        for j in range(3):
            for r in range(3):
                total += direction[i, j] * hessian[i, j, r] * direction[i, r]
    norm = math.sqrt(total)
    slope, max_step = line_function(forces, direction, scale, linear_gradient, forms, terms)
    is_log_det = forms.shape[1] == 1
    alpha = minimize_on_line(terms, is_log_det, slope, max_step, 1.0 / norm if norm > 1.0 else np.inf)
    for i in range(count):
        for j in range(3):
            candidate[i, j] = forces[i, j] + alpha * direction[i, j]
    return alpha, line_change(terms, is_log_det, slope, max_step, alpha)


# --- dikin.py: (25), (26) ------------------------------------------------------------------------

@kernel
def dikin_step(forces, gradient_direction, norm, scale, linear_gradient, forms, direction, terms, candidate):
    """One Dikin step (25) / (26) from forces (N, 3), given V (N, 3) and
    |V|_P of :func:`constrained_gradient` at them: the step ``-V / |V|_P``,
    alpha = 1 when that lowers the cost, else the minimiser on [0, 1].
    Writes the new forces into ``candidate``; returns (alpha, cost change)."""
    for i in range(forces.shape[0]):
        for j in range(3):
            direction[i, j] = -gradient_direction[i, j] / norm if norm > 0 else 0.0
    slope, max_step = line_function(forces, direction, scale, linear_gradient, forms, terms)
    is_log_det = forms.shape[1] == 1
    change = line_change(terms, is_log_det, slope, max_step, 1.0)
    alpha = 1.0
    if not change < 0:
        alpha = minimize_on_line(terms, is_log_det, slope, max_step, 1.0)
        change = line_change(terms, is_log_det, slope, max_step, alpha)
    for i in range(forces.shape[0]):
        for j in range(3):
            candidate[i, j] = forces[i, j] + alpha * direction[i, j]
    return alpha, change


# --- imports of the blocks below (appended: the header is shared) ---------------------------------

from . import numpy_lapack  # noqa: E402
from .phase_one import CENTRING_TOLERANCE  # noqa: E402

#: uplo of numpy.linalg.cholesky (the lower factor), for LAPACK by reference.
_LOWER = np.array([ord("L")], np.uint8)


# --- phase_one.py: Phase I's Newton steps --------------------------------------------------------
# BLAS and LAPACK from numpy's own library (numpy_lapack), called as numpy calls them, so that every
# product and factor is the reference's to the bit; the logarithms are libm's (numpy's SIMD log
# differs in the last bit for about one argument in 10^4), which only the Armijo test reads.

@kernel
def _pairwise_block(values, start, count):
    """numpy's pairwise sum of ``values[start:start + count]`` for count <= 128 (the leaf of its
    ``pairwise_sum_DOUBLE``: eight accumulators); a plain eight-way sum beyond that."""
    if count < 8:
        total = 0.0
        for i in range(start, start + count):
            total += values[i]
        return total
    r0, r1, r2, r3 = values[start], values[start + 1], values[start + 2], values[start + 3]
    r4, r5, r6, r7 = values[start + 4], values[start + 5], values[start + 6], values[start + 7]
    i = 8
    while i < count - count % 8:
        r0 += values[start + i]
        r1 += values[start + i + 1]
        r2 += values[start + i + 2]
        r3 += values[start + i + 3]
        r4 += values[start + i + 4]
        r5 += values[start + i + 5]
        r6 += values[start + i + 6]
        r7 += values[start + i + 7]
        i += 8
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < count:
        total += values[start + i]
        i += 1
    return total


@kernel
def _pairwise_halves(values, start, count):
    """numpy's pairwise sum one split deep (count up to 240)."""
    if count <= 128:
        return _pairwise_block(values, start, count)
    half = count // 2 - (count // 2) % 8
    return _pairwise_block(values, start, half) + _pairwise_block(values, start + half, count - half)


@kernel
def numpy_sum(values, count):
    """``np.sum(values[:count])`` of contiguous float64 in numpy's pairwise order, to the bit for up
    to 480 values (numba caches no recursion, so the splits are spelled out)."""
    if count <= 128:
        return _pairwise_block(values, 0, count)
    half = count // 2 - (count // 2) % 8
    return _pairwise_halves(values, 0, half) + _pairwise_halves(values, half, count - half)


@kernel
def phase_one_barrier_value(point, mu, tau, logs):
    """:func:`phase_one._barrier_value` at point (3N + 2,) = (c, t, s):
    ``-tau s - sum_i log det(P_i(c) - s I) - log(t - s)``; +inf outside its domain (NaN too).
    ``logs``: (N,) scratch."""
    n = mu.shape[0]
    margin = point[point.shape[0] - 1]
    slack = point[3 * n] - margin
    inside = slack > 0
    for i in range(n):
        a = mu[i] * point[3 * i] - margin
        q = a * a - (point[3 * i + 1] * point[3 * i + 1] + point[3 * i + 2] * point[3 * i + 2])
        if not (a > 0 and q > 0):
            inside = False
        logs[i] = math.log(a) + math.log(q) if inside else 0.0
    if not inside:
        return np.inf
    return -tau * margin - numpy_sum(logs, n) - math.log(slack)


@kernel
def phase_one_barrier_derivatives(point, mu, tau, two, first, second, gradient, hessian):
    """:func:`phase_one._barrier_derivatives`: the gradient (3N + 2,) and Hessian (3N + 2, 3N + 2)
    into the buffers (the Hessian's structural zeros are never written: zero it once). ``two``: 2.0,
    the exponent of numpy's square of its scalar ``t - s`` (libm's pow, which is not ``x * x`` to the
    bit; an argument, so that LLVM cannot fold it into one). ``first``, ``second``: (N,) scratch."""
    n = mu.shape[0]
    last = point.shape[0] - 1
    margin = point[last]
    slack = point[3 * n] - margin
    for i in range(n):
        o = 3 * i
        a = mu[i] * point[o] - margin
        u1, u2 = point[o + 1], point[o + 2]
        q = a * a - (u1 * u1 + u2 * u2)
        qq = q * q
        d_a = -1 / a - 2 * a / q
        d_aa = 1 / (a * a) - 2 / q + 4 * a * a / qq
        d_au1, d_au2 = -4 * a * u1 / qq, -4 * a * u2 / qq
        first[i], second[i] = d_a, d_aa
        gradient[o], gradient[o + 1], gradient[o + 2] = mu[i] * d_a, 2 * u1 / q, 2 * u2 / q
        hessian[o, o] = mu[i] * mu[i] * d_aa
        hessian[o, o + 1] = hessian[o + 1, o] = mu[i] * d_au1
        hessian[o, o + 2] = hessian[o + 2, o] = mu[i] * d_au2
        hessian[o + 1, o + 1] = 2.0 / q + 4 * u1 * u1 / qq
        hessian[o + 2, o + 2] = 2.0 / q + 4 * u2 * u2 / qq
        hessian[o + 1, o + 2] = 0.0 / q + 4 * u1 * u2 / qq
        hessian[o + 2, o + 1] = 0.0 / q + 4 * u2 * u1 / qq
        hessian[o, last] = hessian[last, o] = -(mu[i] * d_aa)
        hessian[o + 1, last] = hessian[last, o + 1] = -d_au1
        hessian[o + 2, last] = hessian[last, o + 2] = -d_au2
    squared = slack ** two
    gradient[3 * n] = -1 / slack
    gradient[last] = -tau - numpy_sum(first, n) + 1 / slack
    hessian[last, last] = numpy_sum(second, n) + 1 / squared
    hessian[3 * n, 3 * n] = 1 / squared
    hessian[3 * n, last] = hessian[last, 3 * n] = -1 / squared


@kernel
def phase_one_newton_step(reduced, gradient, diagonal, factor, system, pivots, integers, out):
    """:func:`phase_one._newton_step`, its Cholesky branch: ``-reduced^-1 gradient`` (k,) into
    ``out``, by potrf ('L') of the equilibrated matrix and two gesv, as numpy.linalg's cholesky and
    solve call them. Returns False where the reference falls back to SVD least squares (not
    positive definite, or a singular factor); ``out`` is then undefined. Scratch: diagonal (k,),
    factor and system (k * k,) column-major, pivots (k,) int64, integers (4,) int64."""
    k = gradient.shape[0]
    for i in range(k):
        diagonal[i] = math.sqrt(abs(reduced[i, i]))
    for j in range(k):
        for i in range(k):
            factor[i + k * j] = reduced[i, j] / diagonal[i] / diagonal[j]
    integers[0], integers[1], integers[2], integers[3] = k, 1, k, 0
    lower = _LOWER
    numpy_lapack.dpotrf(lower.ctypes, integers[0:].ctypes, factor.ctypes, integers[2:].ctypes, integers[3:].ctypes)
    if integers[3] != 0:
        return False
    for j in range(k):  # L, its upper triangle zeroed (as numpy returns it)
        for i in range(k):
            system[i + k * j] = factor[i + k * j] if i >= j else 0.0
        out[j] = gradient[j] / diagonal[j]
    numpy_lapack.dgesv(integers[0:].ctypes, integers[1:].ctypes, system.ctypes, integers[2:].ctypes, pivots.ctypes,
                       out.ctypes, integers[2:].ctypes, integers[3:].ctypes)
    if integers[3] != 0:
        return False
    for j in range(k):  # L'
        for i in range(k):
            system[i + k * j] = factor[j + k * i] if i <= j else 0.0
    numpy_lapack.dgesv(integers[0:].ctypes, integers[1:].ctypes, system.ctypes, integers[2:].ctypes, pivots.ctypes,
                       out.ctypes, integers[2:].ctypes, integers[3:].ctypes)
    if integers[3] != 0:
        return False
    for j in range(k):
        out[j] = -out[j] / diagonal[j]
    return True


@kernel
def phase_one_centre(point, transposed_basis, mu, tau, two, budget, logs, first, second, gradient, hessian,
                     projected, reduced, reduced_gradient, diagonal, factor, system, pivots, integers, newton,
                     step, trial):
    """:func:`phase_one._centre`: up to ``budget`` Newton steps towards the centre for tau, in
    place on point (3N + 2,), each ``Z y`` in the null space of the equality system. The basis is
    given as Z' (k, 3N + 2), C-contiguous (the reference's Z is its F-ordered transpose), and every
    product is numpy's BLAS call for that layout. Returns (steps used, fallback): fallback True
    when the last step needs the reference's SVD least squares (point is as before that step, and
    ``gradient``, ``reduced``, ``reduced_gradient`` hold that step's values). Scratch: logs, first,
    second (N,); gradient, step, trial (3N + 2,); hessian (3N + 2, 3N + 2), zero outside the
    structure; projected (k, 3N + 2); reduced (k, k); reduced_gradient, diagonal, newton (k,);
    factor, system (k * k,); pivots (k,) and integers (4,) int64."""
    k, m = transposed_basis.shape
    value = phase_one_barrier_value(point, mu, tau, logs)
    for used in range(1, budget + 1):
        phase_one_barrier_derivatives(point, mu, tau, two, first, second, gradient, hessian)
        # Z' H Z as numpy's (Z' @ H) @ Z, and Z' g: numpy's cblas calls for these layouts
        numpy_lapack.dgemm(numpy_lapack.ROW_MAJOR, numpy_lapack.NO_TRANSPOSE, numpy_lapack.NO_TRANSPOSE, k, m, m,
                           1.0, transposed_basis.ctypes, m, hessian.ctypes, m, 0.0, projected.ctypes, m)
        numpy_lapack.dgemm(numpy_lapack.ROW_MAJOR, numpy_lapack.NO_TRANSPOSE, numpy_lapack.TRANSPOSE, k, k, m,
                           1.0, projected.ctypes, m, transposed_basis.ctypes, m, 0.0, reduced.ctypes, k)
        numpy_lapack.dgemv(numpy_lapack.COLUMN_MAJOR, numpy_lapack.TRANSPOSE, m, k, 1.0, transposed_basis.ctypes, m,
                           gradient.ctypes, 1, 0.0, reduced_gradient.ctypes, 1)
        if not phase_one_newton_step(reduced, reduced_gradient, diagonal, factor, system, pivots, integers, newton):
            return used, True
        numpy_lapack.dgemv(numpy_lapack.ROW_MAJOR, numpy_lapack.TRANSPOSE, k, m, 1.0, transposed_basis.ctypes, m,
                           newton.ctypes, 1, 0.0, step.ctypes, 1)
        decrement = -numpy_lapack.ddot(m, gradient.ctypes, 1, step.ctypes, 1)
        if not decrement / 2 > CENTRING_TOLERANCE:  # centred (or a NaN step)
            return used, False
        alpha = 1.0
        while True:
            for i in range(m):
                trial[i] = point[i] + alpha * step[i]
            trial_value = phase_one_barrier_value(trial, mu, tau, logs)
            if trial_value <= value - 0.25 * alpha * decrement:
                break
            alpha *= 0.5
            if alpha < 1e-12:
                return used, False
        point[:] = trial
        value = trial_value
    return budget, False


# --- arithmetic.py and safety.py: the float retarget, the squeeze, the setpoint check ------------

@kernel
def margins_above(forces, mu, margin, plain):
    """:meth:`FloatIterate._inside`: every cone margin ``mu c1 - |(c2, c3)|`` above margin (N); ``plain``:
    |(c2, c3)| as ``sqrt(c2 c2 + c3 c3)`` (the 68040's, :mod:`controller.m68k.fpu_reference`), else hypot."""
    for i in range(forces.shape[0]):
        radial = (math.sqrt(forces[i, 1] * forces[i, 1] + forces[i, 2] * forces[i, 2]) if plain
                  else math.hypot(forces[i, 1], forces[i, 2]))
        if not mu[i] * forces[i, 0] - radial > margin:
            return False
    return True


@kernel
def _squeeze_passes(moved, unit, steps, mu, margin, plain, trial):
    """``moved + steps unit`` (N, 3) into ``trial``, and whether it passes :func:`margins_above`."""
    for i in range(moved.shape[0]):
        for j in range(3):
            trial[i, j] = moved[i, j] + steps * unit[i, j]
    return margins_above(trial, mu, margin, plain)


@kernel
def squeeze_moved(forces, moved, unit, squeeze, mu, margin, limit, one, plain, trial):
    """:func:`float_retarget` after the shift: ``moved`` (N, 3) into forces if it passes
    :func:`margins_above` (``plain``), else with the least squeeze j of ``unit`` that restores the
    margin (doubling up to ``limit``, then bisection) and ``min(2 j, j + one)`` of it added; returns 0,
    j, or -1 (forces unchanged) when there is no squeeze or none up to limit."""
    steps = 0
    if not margins_above(moved, mu, margin, plain):
        if not squeeze:
            return -1
        high = 1
        while not _squeeze_passes(moved, unit, high, mu, margin, plain, trial):
            high *= 2
            if high > limit:
                return -1
        low = high // 2
        while high - low > 1:
            middle = (low + high) // 2
            if _squeeze_passes(moved, unit, middle, mu, margin, plain, trial):
                high = middle
            else:
                low = middle
        steps = high
        extra = min(2 * steps, steps + one)
        for i in range(moved.shape[0]):
            for j in range(3):
                moved[i, j] = moved[i, j] + extra * unit[i, j]
    for i in range(forces.shape[0]):
        for j in range(3):
            forces[i, j] = moved[i, j]
    return steps


@kernel
def float_retarget(forces, shift_matrix, old_wrench, new_wrench, unit, squeeze, mu, margin, limit, one,
                   change, moved, trial):
    """:meth:`FloatIterate.retarget`: forces (N, 3) plus the least shift ``S (new - old)`` (S the
    (3N, 6) shift matrix, C-contiguous: numpy's gemv call for it), then, if that leaves the margin
    and ``squeeze``, the least multiple j of ``unit`` (the internal force on the squeeze grid) that
    restores it, by doubling up to ``limit`` and bisection (:func:`arithmetic.smallest_passing`),
    and ``min(2 j, j + one)`` of it added (:func:`arithmetic._past_margin`). Writes forces in
    place and returns 0 (no squeeze) or j; returns -1, forces unchanged, when the shifted forces
    fail and there is no squeeze or none up to limit. Scratch: change (6,); moved, trial (N, 3)."""
    for r in range(6):
        change[r] = new_wrench[r] - old_wrench[r]
    rows = shift_matrix.shape[0]
    numpy_lapack.dgemv(numpy_lapack.COLUMN_MAJOR, numpy_lapack.TRANSPOSE, 6, rows, 1.0, shift_matrix.ctypes, 6,
                       change.ctypes, 1, 0.0, moved.ctypes, 1)
    for i in range(forces.shape[0]):
        for j in range(3):
            moved[i, j] = forces[i, j] + moved[i, j]
    return squeeze_moved(forces, moved, unit, squeeze, mu, margin, limit, one, False, trial)


@kernel
def squeezed(forces, internal_force, normal_force, out):
    """:meth:`FloatIterate.squeezed`: ``forces + normal_force internal_force`` (N, 3) into ``out``."""
    for i in range(forces.shape[0]):
        for j in range(3):
            out[i, j] = forces[i, j] + normal_force * internal_force[i, j]


@kernel
def setpoint_problem_found(setpoints, mu, margin, max_normal, max_tangential):
    """Whether :func:`safety.setpoint_problems` finds any problem in setpoints (N, 3) N: a
    non-finite value, a cone margin below ``margin - 1e-12``, a normal above max_normal or a
    tangential component above max_tangential (the same tests, in the same arithmetic)."""
    count = setpoints.shape[0]
    for i in range(count):
        for j in range(3):
            if not np.isfinite(setpoints[i, j]):
                return True
    for i in range(count):
        if mu[i] * setpoints[i, 0] - math.hypot(setpoints[i, 1], setpoints[i, 2]) < margin - 1e-12:
            return True
        if setpoints[i, 0] > max_normal:
            return True
        if max(abs(setpoints[i, 1]), abs(setpoints[i, 2])) > max_tangential:
            return True
    return False
