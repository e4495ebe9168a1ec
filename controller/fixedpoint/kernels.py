# Compiled (numba) kernel of one fixed-point step of (17): FixedALU's int64 semantics and counters, FixedPointRecursion's path.
"""One step of :meth:`FixedPointRecursion.step` in int64, compiled.

Every operation is the elementwise form of the one :class:`FixedALU` does on
arrays, with the same rounding (to nearest, halves up), saturation and
counters, and the step takes the same path through the same operations as
:mod:`recursion`, whose names the functions here carry. The counters live in
``counts`` (int64, the fields of :class:`ArithmeticFlags` in order, then
NEEDS_REFERENCE): each operation adds exactly what the ALU adds, so equal
counts show the same path. Two things of the reference are not 64-bit:
the ALU's exact sums in Python integers when a sum of products could wrap,
and the step's Python-integer quotients; where either would be needed,
NEEDS_REFERENCE is set, the step stops, and the caller runs the numpy
reference for that step instead (:class:`CompiledFixedPointRecursion`).

Words and counters: int64 arrays; forces (N, 3) raw words; ``q``:
(fraction bits, min raw, max raw).
"""

from __future__ import annotations

import numpy as np

from ..optim.jit import kernel
from .recursion import CARRY_BITS, MAX_HALVINGS, NEWTON_STEPS

MULTIPLIES, DIVIDES, ADDS, OVERFLOWS, UNDERFLOWS, ZERO_DIVIDES, PROBE_OVERFLOWS, NEEDS_REFERENCE = range(8)
#: Status of a step, as :class:`FixedStep`'s strings.
STEP, CONVERGED, OVERFLOW, REFERENCE = range(4)
STATUS = ("step", "converged", "overflow")
INT64_MAX = np.iinfo(np.int64).max


# --- alu.py, elementwise ---------------------------------------------------------------------------

@kernel(leaf=True)
def saturate(value, q, counts):
    """Clip to the word, counting a clipped value as an overflow."""
    if value > q[2]:
        counts[OVERFLOWS] += 1
        return q[2]
    if value < q[1]:
        counts[OVERFLOWS] += 1
        return q[1]
    return value


@kernel(leaf=True)
def round_shift(exact, shift, q, counts):
    """``exact / 2**shift`` to nearest (halves up), underflow counted; an
    exact left shift of ``exact`` clipped to one past the word for shift <= 0."""
    if shift <= 0:
        low, high = (q[1] >> -shift) - 1, (q[2] >> -shift) + 1
        return min(max(exact, low), high) << -shift
    rounded = (exact + (1 << (shift - 1))) >> shift
    if rounded == 0 and exact != 0:
        counts[UNDERFLOWS] += 1
    return rounded


@kernel(leaf=True)
def add(a, b, q, counts):
    counts[ADDS] += 1
    return saturate(a + b, q, counts)


@kernel(leaf=True)
def sub(a, b, q, counts):
    counts[ADDS] += 1
    return saturate(a - b, q, counts)


@kernel(leaf=True)
def mul(a, b, extra_shift, q, counts):
    """Rounded product of words, divided by ``2**extra_shift`` before rounding."""
    counts[MULTIPLIES] += 1
    return saturate(round_shift(a * b, q[0] + extra_shift, q, counts), q, counts)


@kernel(leaf=True)
def mul_floor(a, b, q, counts):
    """Product rounded toward minus infinity."""
    counts[MULTIPLIES] += 1
    return saturate((a * b) >> q[0], q, counts)


@kernel(leaf=True)
def div(a, b, q, counts):
    """Rounded quotient ``a / b`` of words; b = 0 saturates by the sign of a."""
    numerator = a << q[0]
    counts[DIVIDES] += 1
    zero = b == 0
    if zero:
        counts[ZERO_DIVIDES] += 1
        counts[OVERFLOWS] += 1
    safe = 1 if zero else abs(b)
    magnitude = (2 * abs(numerator) + safe) // (2 * safe)
    quotient = -magnitude if (numerator < 0) != (b < 0) else magnitude
    if quotient == 0 and numerator != 0 and not zero:
        counts[UNDERFLOWS] += 1
    if zero:
        quotient = q[1] if numerator < 0 else q[2]
    return saturate(quotient, q, counts)


@kernel(leaf=True)
def largest_magnitude(words):
    """max |word| of an array (0 for none)."""
    largest = 0
    for value in words.flat:
        largest = max(largest, abs(value))
    return largest


@kernel(leaf=True)
def same_words(a, b):
    """True when two word arrays of one shape are equal."""
    first, second = a.reshape(a.size), b.reshape(b.size)
    for i in range(first.size):
        if first[i] != second[i]:
            return False
    return True


@kernel(leaf=True)
def sums_fit(terms, a, b, counts):
    """True when ``terms`` products of the largest magnitudes of ``a`` and ``b``
    stay below 2**63 (the ALU's int64 sum); else NEEDS_REFERENCE is set."""
    first, second = largest_magnitude(a), largest_magnitude(b)
    if first == 0 or second == 0 or second <= INT64_MAX // (terms * first):
        return True
    counts[NEEDS_REFERENCE] = 1
    return False


@kernel(leaf=True)
def block_matmul(a, b, q, counts, out):
    """Rounded ``a @ b`` per block (N, 3, 3) into ``out``, one rounding per entry."""
    if not sums_fit(3, a, b, counts):
        return
    for i in range(a.shape[0]):
        for r in range(3):
            for c in range(3):
                exact = a[i, r, 0] * b[i, 0, c] + a[i, r, 1] * b[i, 1, c] + a[i, r, 2] * b[i, 2, c]
                out[i, r, c] = saturate(round_shift(exact, q[0], q, counts), q, counts)
    counts[MULTIPLIES] += 27 * a.shape[0]
    counts[ADDS] += 18 * a.shape[0]


@kernel(leaf=True)
def times(matrix, bits, vector, q, counts, out):
    """A constant matrix (words with ``bits`` fraction bits, (m, k)) times a
    vector (k,) of words, rounded once per entry, into ``out`` (m,)."""
    rows, terms = matrix.shape
    if not sums_fit(terms, matrix, vector, counts):
        return
    for row in range(rows):
        exact = 0
        for column in range(terms):
            exact += matrix[row, column] * vector[column]
        out[row] = saturate(round_shift(exact, bits, q, counts), q, counts)
    counts[MULTIPLIES] += rows * terms
    counts[ADDS] += rows * (terms - 1)


@kernel(leaf=True)
def wide_dot(a, b, counts):
    """Exact ``sum(a * b)`` with 2n fraction bits (int64; NEEDS_REFERENCE when it might not fit)."""
    counts[MULTIPLIES] += a.size
    counts[ADDS] += max(0, a.size - 1)
    if not sums_fit(a.size, a, b, counts):
        return 0
    first, second = a.reshape(a.size), b.reshape(b.size)
    total = 0
    for i in range(a.size):
        total += first[i] * second[i]
    return total


@kernel(leaf=True)
def scaled_quotient(numerator, bits, denominator, counts):
    """``floor(numerator * 2**bits / denominator)`` (:func:`recursion._scaled_quotient`);
    NEEDS_REFERENCE when the shift would leave 64 bits."""
    if bits >= 0:
        if bits > 62 or abs(numerator) > (INT64_MAX >> bits):
            counts[NEEDS_REFERENCE] = 1
            return 0
        return (numerator << bits) // denominator
    if -bits > 62 or abs(denominator) > (INT64_MAX >> -bits):
        counts[NEEDS_REFERENCE] = 1
        return 0
    return numerator // (denominator << -bits)


# --- recursion.py ----------------------------------------------------------------------------------

@kernel(leaf=True)
def coordinates(forces, mu, q, counts, v):
    """v = (a, x, y) per contact into ``v`` (N, 3), a = mu c1 rounded down."""
    for i in range(forces.shape[0]):
        v[i, 0] = mul_floor(mu[i], forces[i, 0], q, counts)
        v[i, 1], v[i, 2] = forces[i, 1], forces[i, 2]


@kernel(leaf=True)
def gradient(forces, mu, wp, wi, q, counts, v, adjugate, inverse, product, blocks, out):
    """The force gradient (N, 3) of Phi into ``out``; adjugate, inverse,
    product, blocks: (N, 3, 3) scratch."""
    coordinates(forces, mu, q, counts, v)
    n = forces.shape[0]
    for i in range(n):
        a, x, y = v[i, 0], v[i, 1], v[i, 2]
        a2, x2, y2 = mul(a, a, 0, q, counts), mul(x, x, 0, q, counts), mul(y, y, 0, q, counts)
        xy, ax, ay = mul(x, y, 0, q, counts), mul(a, x, 0, q, counts), mul(a, y, 0, q, counts)
        adjugate[i, 0, 0] = sub(a2, y2, q, counts)
        adjugate[i, 1, 1] = sub(a2, x2, q, counts)
        adjugate[i, 2, 2] = a2
        adjugate[i, 0, 1] = adjugate[i, 1, 0] = xy
        adjugate[i, 0, 2] = adjugate[i, 2, 0] = -ax
        adjugate[i, 1, 2] = adjugate[i, 2, 1] = -ay
        determinant_factor = sub(adjugate[i, 0, 0], x2, q, counts)  # s = a^2 - x^2 - y^2
        for r in range(3):
            for c in range(3):  # adj / s / a
                inverse[i, r, c] = div(div(adjugate[i, r, c], determinant_factor, q, counts), a, q, counts)
    block_matmul(inverse, wi, q, counts, product)
    if counts[NEEDS_REFERENCE]:
        return
    block_matmul(product, inverse, q, counts, blocks)
    if counts[NEEDS_REFERENCE]:
        return
    for i in range(n):
        for r in range(3):
            for c in range(3):
                blocks[i, r, c] = sub(wp[i, r, c], blocks[i, r, c], q, counts)
        trace = add(add(blocks[i, 0, 0], blocks[i, 1, 1], q, counts), blocks[i, 2, 2], q, counts)
        out[i, 0] = mul(mu[i], trace, 0, q, counts)
        out[i, 1] = add(blocks[i, 0, 2], blocks[i, 2, 0], q, counts)
        out[i, 2] = add(blocks[i, 1, 2], blocks[i, 2, 1], q, counts)


@kernel(leaf=True)
def direction(gradient_, multiplier_map, multiplier_bits, constraint_t, constraint_bits, projector,
              projector_bits, q, counts, multipliers, removed, reduced, out):
    """``-Q-bar (g - C' L g)`` (N, 3) into ``out``; multipliers (r,), removed,
    reduced (3N,) scratch."""
    flat = gradient_.reshape(gradient_.size)
    times(multiplier_map, multiplier_bits, flat, q, counts, multipliers)
    if counts[NEEDS_REFERENCE]:
        return
    times(constraint_t, constraint_bits, multipliers, q, counts, removed)
    if counts[NEEDS_REFERENCE]:
        return
    for j in range(flat.size):
        reduced[j] = sub(flat[j], removed[j], q, counts)
    projected = out.reshape(out.size)
    times(projector, projector_bits, reduced, q, counts, projected)
    for j in range(projected.size):
        projected[j] = -projected[j]


@kernel(leaf=True)
def inside(forces, mu, margin, q, counts, v):
    """Every contact strictly inside its cone by more than ``margin`` (raw word): exact."""
    coordinates(forces, mu, q, counts, v)
    n = forces.shape[0]
    counts[ADDS] += n
    for i in range(n):
        if v[i, 0] - margin <= 0:
            return False
    counts[MULTIPLIES] += 3 * n
    counts[ADDS] += 2 * n
    for i in range(n):
        reduced = v[i, 0] - margin
        if not reduced * reduced - (v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]) > 0:
            return False
    return True


@kernel(leaf=True)
def rebalance(forces, grasp_matrix, grasp_bits, shift, shift_bits, wrench, q, counts, residual, change, out):
    """``c - S (W c + f_ext)`` into ``out`` (N, 3); residual (6,), change (3N,) scratch."""
    flat = forces.reshape(forces.size)
    times(grasp_matrix, grasp_bits, flat, q, counts, residual)
    if counts[NEEDS_REFERENCE]:
        return
    for j in range(6):
        residual[j] = add(residual[j], wrench[j], q, counts)
    times(shift, shift_bits, residual, q, counts, change)
    if counts[NEEDS_REFERENCE]:
        return
    moved = out.reshape(out.size)
    for j in range(flat.size):
        moved[j] = add(flat[j], change[j], q, counts)


@kernel(leaf=True)
def bit_length(value):
    """Python's int.bit_length of a non-negative int64."""
    length = 0
    while value:
        value >>= 1
        length += 1
    return length


@kernel(leaf=True)
def scaled_direction(direction_, q, out):
    """``direction * 2**k`` into ``out`` with the largest |entry| in [1/2, 1); returns k."""
    largest = largest_magnitude(direction_)
    flat, scaled = direction_.reshape(direction_.size), out.reshape(out.size)
    if largest == 0:
        for j in range(flat.size):
            scaled[j] = flat[j]
        return 0
    exponent = q[0] - bit_length(largest)
    for j in range(flat.size):
        if exponent >= 0:
            scaled[j] = flat[j] << exponent
        else:
            magnitude = (abs(flat[j]) + (1 << (-exponent - 1))) >> -exponent
            scaled[j] = -magnitude if flat[j] < 0 else magnitude
    return exponent


@kernel(leaf=True)
def form(left, right, matrix, use_matrix, q, counts, product, out):
    """left' F right per contact into ``out`` (N,): F = J = diag(1, -1, -1),
    or ``matrix`` (N, 3, 3) when ``use_matrix``; product (N, 3) scratch."""
    n = left.shape[0]
    if use_matrix:
        if not sums_fit(3, matrix, right, counts):
            return
        for i in range(n):
            for r in range(3):
                exact = matrix[i, r, 0] * right[i, 0] + matrix[i, r, 1] * right[i, 1] + matrix[i, r, 2] * right[i, 2]
                product[i, r] = saturate(round_shift(exact, q[0], q, counts), q, counts)
        counts[MULTIPLIES] += 9 * n
        counts[ADDS] += 6 * n
    else:
        for i in range(n):
            product[i, 0], product[i, 1], product[i, 2] = right[i, 0], -right[i, 1], -right[i, 2]
    for i in range(n):
        out[i] = (mul(left[i, 0], product[i, 0], 0, q, counts) + mul(left[i, 1], product[i, 1], 0, q, counts)
                  + mul(left[i, 2], product[i, 2], 0, q, counts))


A0, DA, Q0, Q1, Q2, N0, N1, N2 = range(8)


@kernel(leaf=True)
def line(forces, scaled, mu, adjugate_forms, weight_gradient, q, counts, v, dv, product, coefficients):
    """The line's per-contact coefficients (8, N) into ``coefficients`` (rows
    A0 ... N2: a0, da, q0, q1, q2, n0, n1, n2) for the scaled direction;
    returns the slope Tr(Wp D) (scaled by 2**k, raw word)."""
    coordinates(forces, mu, q, counts, v)
    n = forces.shape[0]
    for i in range(n):
        dv[i, 0] = mul(mu[i], scaled[i, 0], 0, q, counts)
        dv[i, 1], dv[i, 2] = scaled[i, 1], scaled[i, 2]
        coefficients[A0, i], coefficients[DA, i] = v[i, 0], dv[i, 0]
    for row, left, right, use_matrix in ((Q0, v, v, False), (Q1, v, dv, False), (Q2, dv, dv, False),
                                         (N0, v, v, True), (N1, v, dv, True), (N2, dv, dv, True)):
        form(left, right, adjugate_forms, use_matrix, q, counts, product, coefficients[row])
        if counts[NEEDS_REFERENCE]:
            return 0
    for i in range(n):
        coefficients[Q1, i] *= 2
        coefficients[N1, i] *= 2
    counts[ADDS] += 2 * 6 * n
    return wide_dot(weight_gradient, scaled, counts) >> q[0]


@kernel(leaf=True)
def probe_failed(counts, overflows_before):
    """True when a probe begun at ``overflows_before`` saturated; its
    overflows then count as probe overflows (:meth:`FixedALU.probe_failed`)."""
    extra = counts[OVERFLOWS] - overflows_before
    if extra:
        counts[OVERFLOWS] = overflows_before
        counts[PROBE_OVERFLOWS] += extra
    return extra > 0


@kernel(leaf=True)
def derivatives(coefficients, slope, k, alpha, floor, q, counts, probe):
    """Phi's slope and curvature along the line at alpha, scaled by 2**k and
    2**2k; (ok, first, second), ok False where some a or q is at most
    ``floor`` or the probe saturated. probe: (4, N) scratch."""
    n = coefficients.shape[1]
    before = counts[OVERFLOWS]
    c = coefficients
    for i in range(n):
        probe[0, i] = add(c[A0, i], mul(alpha, c[DA, i], k, q, counts), q, counts)
        probe[1, i] = add(c[Q0, i], mul(alpha, add(c[Q1, i], mul(alpha, c[Q2, i], k, q, counts), q, counts), k, q, counts),
                          q, counts)
    if probe_failed(counts, before):
        return False, 0, 0
    for i in range(n):
        if probe[0, i] <= floor or probe[1, i] <= floor:
            return False, 0, 0
    one = 1 << q[0]
    first_sum, second_sum = 0, 0
    for i in range(n):
        a, qa = probe[0, i], probe[1, i]
        inverse = mul(div(one, a, q, counts), div(one, qa, q, counts), 0, q, counts)
        value = add(c[N0, i], mul(alpha, add(c[N1, i], mul(alpha, c[N2, i], k, q, counts), q, counts), k, q, counts),
                    q, counts)
        dn = add(c[N1, i], mul(2 * alpha, c[N2, i], k, q, counts), q, counts)
        dq = add(c[Q1, i], mul(2 * alpha, c[Q2, i], k, q, counts), q, counts)
        t = mul(value, inverse, 0, q, counts)
        d_det = add(mul(c[DA, i], qa, 0, q, counts), mul(a, dq, 0, q, counts), q, counts)
        half_dd_det = add(mul(c[DA, i], dq, 0, q, counts), mul(a, c[Q2, i], 0, q, counts), q, counts)
        first = mul(sub(dn, mul(t, d_det, 0, q, counts), q, counts), inverse, 0, q, counts)
        half_second = sub(mul(sub(c[N2, i], mul(t, half_dd_det, 0, q, counts), q, counts), inverse, 0, q, counts),
                          mul(mul(d_det, inverse, 0, q, counts), first, 0, q, counts), q, counts)
        second = add(half_second, half_second, q, counts)
        first_sum += first
        second_sum += second
    counts[ADDS] += 2 * n
    if probe_failed(counts, before):
        return False, 0, 0
    return True, slope + first_sum, second_sum


@kernel(leaf=True)
def advance(alpha, scaled, exponent, carry, q, counts, whole, kept):
    """``alpha d`` added to the carry at CARRY_BITS below the word: the whole
    words to add into ``whole`` and the new carry into ``kept`` (N, 3)."""
    shift = q[0] + exponent - CARRY_BITS
    mask = (1 << CARRY_BITS) - 1
    for i in range(scaled.shape[0]):
        for j in range(3):
            exact = alpha * scaled[i, j]
            fine = round_shift(exact, shift, q, counts) if shift > 0 else exact << -shift
            total = carry[i, j] + fine
            whole[i, j], kept[i, j] = total >> CARRY_BITS, total & mask
    counts[MULTIPLIES] += scaled.size
    counts[ADDS] += scaled.size


@kernel(leaf=True)
def step(forces, carry, mu, wp, wi, adjugate_forms, weight_gradient, metric, multiplier_map, multiplier_bits,
         constraint_t, constraint_bits, projector, projector_bits, grasp_matrix, grasp_bits, shift_matrix, shift_bits,
         wrench, floor, max_move, q, counts, blocks, vectors, scalars, coefficients, probe, out_forces, out_carry):
    """One step of (17) from strictly feasible, balanced forces (N, 3) and
    their carry, as :meth:`FixedPointRecursion.step`: returns STEP (the new
    forces and carry in ``out_forces``, ``out_carry``), CONVERGED, OVERFLOW
    (the iterate stays) or REFERENCE (a sum left 64 bits: run the reference).
    Scratch: blocks (4, N, 3, 3), vectors (9, N, 3), scalars (3, max(3N, 6)),
    coefficients (8, N), probe (2, N)."""
    n = forces.shape[0]
    size = 3 * n
    overflows = counts[OVERFLOWS]
    v, dv, product, gradient_ = vectors[0], vectors[1], vectors[2], vectors[3]
    direction_, scaled, whole, kept, moved = vectors[4], vectors[5], vectors[6], vectors[7], vectors[8]
    gradient(forces, mu, wp, wi, q, counts, v, blocks[0], blocks[1], blocks[2], blocks[3], gradient_)
    if counts[NEEDS_REFERENCE]:
        return REFERENCE
    direction(gradient_, multiplier_map, multiplier_bits, constraint_t, constraint_bits, projector, projector_bits,
              q, counts, scalars[0, :multiplier_map.shape[0]], scalars[1, :size], scalars[2, :size], direction_)
    if counts[NEEDS_REFERENCE]:
        return REFERENCE
    if counts[OVERFLOWS] != overflows:
        return OVERFLOW
    if largest_magnitude(direction_) == 0:
        return CONVERGED
    exponent = scaled_direction(direction_, q, scaled)
    slope_line = line(forces, scaled, mu, adjugate_forms, weight_gradient, q, counts, v, dv, product, coefficients)
    if counts[NEEDS_REFERENCE]:
        return REFERENCE
    ok, first_zero, second_zero = derivatives(coefficients, slope_line, exponent, 0, floor, q, counts, probe)
    if counts[OVERFLOWS] != overflows:
        return OVERFLOW
    if not ok or second_zero <= 0:
        return CONVERGED
    # the slope -d' M d, scaled by 2**k: -(d_s' M d_s) / 2**k in words
    for i in range(n):
        for j in range(3):
            product[i, j] = mul(metric[i, j], scaled[i, j], 0, q, counts)
    norm = wide_dot(scaled, product, counts)
    if counts[NEEDS_REFERENCE]:
        return REFERENCE
    shift = q[0] + exponent
    if shift < 0 and (-shift > 62 or abs(norm) > (INT64_MAX >> -shift)):
        return REFERENCE
    slope = -(norm >> shift if shift >= 0 else norm << -shift)
    largest = largest_magnitude(scaled)
    cap = scaled_quotient(max_move, shift, largest, counts)
    newton = scaled_quotient(-slope, shift, second_zero, counts)
    if counts[NEEDS_REFERENCE]:
        return REFERENCE
    low = min(cap, newton)  # Newton from 0
    noise = 2 * abs(first_zero - slope)
    for _ in range(NEWTON_STEPS + MAX_HALVINGS):
        if low <= 0:
            break
        ok, first, second = derivatives(coefficients, slope_line, exponent, low, floor, q, counts, probe)
        if not ok:
            low >>= 1
            continue
        if first <= noise or second <= 0:  # not clearly past the minimiser
            break
        back = scaled_quotient(first, shift, second, counts)
        if counts[NEEDS_REFERENCE]:
            return REFERENCE
        low = max(low >> 2, low - back)
    accepted = False
    for _ in range(MAX_HALVINGS):
        if low == 0:
            break
        advance(low, scaled, exponent, carry, q, counts, whole, kept)
        if largest_magnitude(whole) == 0 and same_words(kept, carry):
            break  # the step vanishes even below the word
        for i in range(n):
            for j in range(3):
                whole[i, j] = add(forces[i, j], whole[i, j], q, counts)
        rebalance(whole, grasp_matrix, grasp_bits, shift_matrix, shift_bits, wrench, q, counts, scalars[0, :6],
                  scalars[1, :size], moved)
        if counts[NEEDS_REFERENCE]:
            return REFERENCE
        if inside(moved, mu, 0, q, counts, v):
            for i in range(n):
                for j in range(3):
                    out_forces[i, j], out_carry[i, j] = moved[i, j], kept[i, j]
            accepted = True
            break
        low >>= 1
    if counts[OVERFLOWS] != overflows:
        return OVERFLOW
    return STEP if accepted else CONVERGED
