# Compiled (numba) kernels of the float optimizer, named after the numpy reference functions they mirror.
"""The hot paths of :mod:`cone`, :mod:`costs`, :mod:`line_search`,
:mod:`recursion`, :mod:`metric` and :mod:`dikin`, compiled with numba
(:func:`controller.optim.jit.kernel`: nopython, cached).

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
        # Q as numpy holds it (C order), so that Q' rhs is the same BLAS call, summed in the same order
        coefficients[:] = np.linalg.solve(triangular, np.dot(np.ascontiguousarray(orthogonal).T, rhs))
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
        # the reference's products, from BLAS as numpy's: per contact F (9, 3) times Z_i (3, k), then Z y and
        # F Z y (for k = 1, a two-finger grasp, numpy's matmul sums differently: they agree to 1e-15 there)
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
