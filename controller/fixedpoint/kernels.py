# Compiled (numba) kernel of one fixed-point step of (17): FixedALU's word arithmetic and counters, FixedPointRecursion's path.
"""One step of :meth:`FixedPointRecursion.step` in int64 scalars, compiled.

Every operation is the elementwise form of the one :class:`FixedALU` does on
arrays (:meth:`~FixedALU.extract`, :meth:`~FixedALU.reciprocal`, ...), with
the same rounding, saturation and counters, and the step takes the same path
through the same operations as :mod:`recursion`, whose names the functions
here carry. The counters live in ``counts`` (int64, the fields of
:class:`ArithmeticFlags` in order): each part adds what the reference adds,
so equal counts show the same path. controller/m68k/tick.c is this file in C.

Words: int64 arrays; forces (N, 3) raw words; ``q``: (fraction bits, min
raw, max raw) of the forces' format.
"""

from __future__ import annotations

import numpy as np

from ..optim.jit import kernel
from .alu import WIDE_LIMIT, WORD_MAX, WORD_MIN
from .recursion import (BETA_CAP, CARRY_BITS, GRADIENT_ADDS, GRADIENT_MULTIPLIES, LINE_ADDS, LINE_BITS,
                        LINE_MULTIPLIES, MAX_HALVINGS, SLOPE_TERMS_ADDS, SLOPE_TERMS_MULTIPLIES, TERMS_ADDS,
                        TERMS_MULTIPLIES)

MULTIPLIES, DIVIDES, ADDS, OVERFLOWS, UNDERFLOWS, ZERO_DIVIDES, PROBE_OVERFLOWS = range(7)
#: Status of a step, as :class:`FixedStep`'s strings.
STEP, CONVERGED, OVERFLOW = range(3)
STATUS = ("step", "converged", "overflow")
#: Rows of the scratch: per contact (N,) and per component (N, 3).
(LENGTH, Q0, D0, N0, WEIGHT, EXPONENT, DA, Q1, Q2, N1, N2, PROBE_A, PROBE_Q, PROBE_DQ, PROBE_N, PROBE_DN,
 PROBE_D, PROBE_WEIGHT, PROBE_EXPONENT, D1, FIRST, SCALARS) = range(22)
VH, KV, GRADIENT, DIRECTION, DH, KD, WHOLE, KEPT, MOVED, VECTORS = range(10)


# --- alu.py, elementwise ---------------------------------------------------------------------------

@kernel(leaf=True)
def extract(exact, shift, low, high, counts):
    """FixedALU.extract of one value."""
    if shift > 62:
        result = np.int64(0)
    elif shift > 0:
        result = (exact + (np.int64(1) << (shift - 1))) >> shift
    elif exact == 0:
        return np.int64(0)
    elif -shift >= 31 or exact > (high >> -shift) or exact < (low >> -shift):
        counts[OVERFLOWS] += 1
        return high if exact > 0 else low
    else:
        result = exact << -shift
    return clipped(result, low, high, counts)


@kernel(leaf=True)
def clipped(result, low, high, counts):
    """``result`` saturated into [low, high], a saturation counted as an overflow."""
    if result > high:
        counts[OVERFLOWS] += 1
        return high
    if result < low:
        counts[OVERFLOWS] += 1
        return low
    return result


@kernel(leaf=True)
def word(exact, shift, counts):
    """extract into a 32-bit word."""
    return extract(exact, shift, WORD_MIN, WORD_MAX, counts)


@kernel(leaf=True)
def wide(exact, shift, counts):
    """extract_wide: into at most WIDE_LIMIT."""
    return extract(exact, shift, -WIDE_LIMIT, WIDE_LIMIT, counts)


@kernel(leaf=True)
def add_words(a, b, low, high, counts):
    counts[ADDS] += 1
    return clipped(a + b, low, high, counts)


@kernel(leaf=True)
def bit_length(value):
    length = 0
    while value:
        value >>= 1
        length += 1
    return length


@kernel(leaf=True)
def reciprocal(denominator, counts):
    """FixedALU.reciprocal of one value: (w, e)."""
    counts[DIVIDES] += 1
    if denominator <= 0:
        counts[ZERO_DIVIDES] += 1
        counts[OVERFLOWS] += 1
        denominator = np.int64(1) << 29
    length = bit_length(denominator)
    normal = (denominator + 1) >> 1 if length == 31 else denominator << (30 - length)
    return ((np.int64(1) << 60) + normal) // (2 * normal), -29 - length


@kernel(leaf=True)
def newton_quotient(numerator, denominator, fraction_bits):
    """FixedALU.newton_quotient."""
    drop = max(0, bit_length(denominator) - 30)
    denominator, numerator = denominator >> drop, numerator >> drop
    magnitude = -numerator if numerator < 0 else numerator
    if magnitude >= np.int64(1) << (62 - fraction_bits):
        quotient = np.int64(WORD_MAX)
    else:
        quotient = min(np.int64(WORD_MAX), ((magnitude << (fraction_bits + 1)) + denominator) // (2 * denominator))
    return -quotient if numerator < 0 else quotient


@kernel(leaf=True)
def probe_failed(counts, overflows_before):
    extra = counts[OVERFLOWS] - overflows_before
    if extra:
        counts[OVERFLOWS] = overflows_before
        counts[PROBE_OVERFLOWS] += extra
    return extra > 0


# --- recursion.py ------------------------------------------------------------------------------------

@kernel(leaf=True)
def floor_a(mu, mu_bits, force, q, counts):
    """a = mu c1 rounded down, saturated to the format."""
    a = (mu * force) >> mu_bits
    if a > q[2]:
        counts[OVERFLOWS] += 1
        return q[2]
    if a < q[1]:
        counts[OVERFLOWS] += 1
        return q[1]
    return a


@kernel(leaf=True)
def inside(forces, mu, mu_bits, margin, q, counts):
    """Every contact strictly inside its cone by more than margin: exact."""
    n = forces.shape[0]
    inside_all = True
    for i in range(n):
        reduced = floor_a(mu[i], mu_bits, forces[i, 0], q, counts) - margin
        radial = forces[i, 1] * forces[i, 1] + forces[i, 2] * forces[i, 2]
        if not (reduced > 0 and reduced * reduced > radial):
            inside_all = False
    counts[MULTIPLIES] += 4 * n
    counts[ADDS] += 3 * n
    return inside_all


@kernel(leaf=True)
def residual(forces, grasp_matrix, grasp_bits, wrench, q, counts, out):
    """W c + f_ext (6,) into out."""
    size = grasp_matrix.shape[1]
    for row in range(6):
        exact = np.int64(0)
        for j in range(size):
            exact += grasp_matrix[row, j] * forces[j // 3, j % 3]
        out[row] = extract(exact, grasp_bits, q[1], q[2], counts)
    counts[MULTIPLIES] += 6 * size
    counts[ADDS] += 6 * size
    for row in range(6):
        out[row] = add_words(out[row], wrench[row], q[1], q[2], counts)


@kernel(leaf=True)
def rebalance(forces, grasp_matrix, grasp_bits, shift, shift_bits, wrench, q, counts, residual_words, out):
    """c + S (W c + f_ext) into out (N, 3)."""
    residual(forces, grasp_matrix, grasp_bits, wrench, q, counts, residual_words)
    size = shift.shape[0]
    for j in range(size):
        exact = np.int64(0)
        for k in range(6):
            exact += shift[j, k] * residual_words[k]
        out[j // 3, j % 3] = extract(exact, shift_bits, q[1], q[2], counts)
    counts[MULTIPLIES] += 6 * size
    counts[ADDS] += 6 * size - size
    for j in range(size):
        out[j // 3, j % 3] = add_words(forces[j // 3, j % 3], out[j // 3, j % 3], q[1], q[2], counts)


@kernel(leaf=True)
def times_forms(forms, vectors, i, counts, out):
    """K_i v_i into out[i] (K's format) for Q4.28 vectors."""
    for r in range(3):
        exact = forms[i, r, 0] * vectors[i, 0] + forms[i, r, 1] * vectors[i, 1] + forms[i, r, 2] * vectors[i, 2]
        out[i, r] = word(exact, LINE_BITS, counts)


@kernel(leaf=True)
def gradient(forces, mu, mu_bits, weight_gradient, forms, forms_bits, q, counts, s, v):
    """Phi's force gradient into v[GRADIENT] and the per-contact quantities
    into s and v; False when some a <= 0."""
    n, f, lb = forces.shape[0], q[0], LINE_BITS
    counts[MULTIPLIES] += n
    for i in range(n):
        a = floor_a(mu[i], mu_bits, forces[i, 0], q, counts)
        v[VH, i, 0] = a
    for i in range(n):
        if v[VH, i, 0] <= 0:
            counts[ZERO_DIVIDES] += 1
            counts[OVERFLOWS] += 1
            return False
    for i in range(n):
        length = bit_length(v[VH, i, 0])
        s[LENGTH, i] = length
        v[VH, i, 0] = word(v[VH, i, 0], length - lb, counts)
        v[VH, i, 1] = word(forces[i, 1], length - lb, counts)
        v[VH, i, 2] = word(forces[i, 2], length - lb, counts)
    for i in range(n):
        a_, x_, y_ = v[VH, i, 0], v[VH, i, 1], v[VH, i, 2]
        square = a_ * a_
        aa, ax, ay = word(square, lb, counts), word(a_ * x_, lb, counts), word(a_ * y_, lb, counts)
        q0 = word(square - x_ * x_ - y_ * y_, lb, counts)
        d0 = word(a_ * q0, lb, counts)
        s[Q0, i], s[D0, i] = q0, d0
        times_forms(forms, v[VH], i, counts, v[KV])
        kv0, kv1, kv2 = v[KV, i, 0], v[KV, i, 1], v[KV, i, 2]
        n0 = word(a_ * kv0 + x_ * kv1 + y_ * kv2, lb, counts)
        s[N0, i] = n0
        weight, exponent = reciprocal(d0, counts)
        s[WEIGHT, i], s[EXPONENT, i] = weight, exponent
        h0 = word(2 * d0 * kv0 - n0 * (q0 + 2 * aa), lb, counts)
        h1 = word(d0 * kv1 + n0 * ax, lb - 1, counts)
        h2 = word(d0 * kv2 + n0 * ay, lb - 1, counts)
        h0 = word(h0 * mu[i], mu_bits, counts)
        shift = forms_bits - 2 * exponent - 3 * f + 2 * s[LENGTH, i] - 86
        weight_square = word(weight * weight, 30, counts)
        v[GRADIENT, i, 0] = extract(h0 * weight_square, shift, q[1], q[2], counts)
        v[GRADIENT, i, 1] = extract(h1 * weight_square, shift, q[1], q[2], counts)
        v[GRADIENT, i, 2] = extract(h2 * weight_square, shift, q[1], q[2], counts)
    counts[MULTIPLIES] += (9 + GRADIENT_MULTIPLIES) * n
    counts[ADDS] += (6 + GRADIENT_ADDS) * n
    for i in range(n):
        for r in range(3):
            v[GRADIENT, i, r] = add_words(weight_gradient[i, r], v[GRADIENT, i, r], q[1], q[2], counts)
    return True


@kernel(leaf=True)
def direction(gradient_words, upper, diagonal, projector_bits, q, counts, exact, out):
    """-Q-bar g as block-floating words into out (N, 3); returns (nonzero, exponent)."""
    size = exact.shape[0]
    for i in range(size):
        exact[i] = diagonal[i] * gradient_words[i // 3, i % 3]
    index = 0
    for i in range(size):
        gi = gradient_words[i // 3, i % 3]
        for j in range(i + 1, size):
            product = upper[index] * add_words(gi, gradient_words[j // 3, j % 3], WORD_MIN, WORD_MAX, counts)
            exact[i] += product
            exact[j] += product
            index += 1
    counts[MULTIPLIES] += size + index
    counts[ADDS] += 2 * index
    largest = np.int64(0)
    for i in range(size):
        magnitude = -exact[i] if exact[i] < 0 else exact[i]
        largest = max(largest, magnitude)
    if largest == 0:
        return False, 0
    drop = bit_length(largest) - 30
    for i in range(size):
        out[i // 3, i % 3] = word(-exact[i], drop, counts)
    return True, drop - projector_bits - q[0]


@kernel(leaf=True)
def slope(direction_words, metric, metric_bits, exponent, counts):
    """-d' M d exact over the rounded squares, and its exponent."""
    n = direction_words.shape[0]
    total = np.int64(0)
    for i in range(n):
        for r in range(3):
            value = direction_words[i, r]
            total += metric[3 * i + r] * word(value * value, 30, counts)
    counts[MULTIPLIES] += 6 * n
    counts[ADDS] += 3 * n
    return -total, 30 - metric_bits + 2 * exponent


@kernel(leaf=True)
def line(mu, mu_bits, forms, counts, s, v):
    """The line's coefficients into s and v[DH], v[KD]; returns the step exponent E."""
    n, lb = mu.shape[0], LINE_BITS
    step_exponent = np.int64(-(1 << 30))
    for i in range(n):
        v[DH, i, 0] = word(mu[i] * v[DIRECTION, i, 0], mu_bits, counts)
        v[DH, i, 1], v[DH, i, 2] = v[DIRECTION, i, 1], v[DIRECTION, i, 2]
        largest = np.int64(0)
        for r in range(3):
            largest = max(largest, -v[DH, i, r] if v[DH, i, r] < 0 else v[DH, i, r])
        if largest > 0:
            step_exponent = max(step_exponent, bit_length(largest) - s[LENGTH, i])
    for i in range(n):
        shift = s[LENGTH, i] + step_exponent - 27
        for r in range(3):
            v[DH, i, r] = word(v[DH, i, r], shift, counts)
    for i in range(n):
        a_, x_, y_ = v[VH, i, 0], v[VH, i, 1], v[VH, i, 2]
        da, dx, dy = v[DH, i, 0], v[DH, i, 1], v[DH, i, 2]
        s[DA, i] = da
        s[Q1, i] = word(a_ * da - x_ * dx - y_ * dy, lb - 1, counts)
        s[Q2, i] = word(da * da - dx * dx - dy * dy, lb, counts)
        s[N1, i] = word(da * v[KV, i, 0] + dx * v[KV, i, 1] + dy * v[KV, i, 2], lb - 1, counts)
        times_forms(forms, v[DH], i, counts, v[KD])
        s[N2, i] = word(da * v[KD, i, 0] + dx * v[KD, i, 1] + dy * v[KD, i, 2], lb, counts)
    counts[MULTIPLIES] += (9 + LINE_MULTIPLIES) * n
    counts[ADDS] += (6 + LINE_ADDS) * n
    return step_exponent


@kernel(leaf=True)
def slope_terms(s, a_row, q_row, dq_row, n_row, dn_row, d_row, weight_row, exponent_row, term_shift, counts):
    """The slope sum of terms (T'/sigma over contacts, the common format) from the rows of s at one beta; D' and
    A per contact into the rows D1 and FIRST for curvature_terms."""
    lb = LINE_BITS
    n = s.shape[1]
    first_sum = np.int64(0)
    for i in range(n):
        a, dq, nn, d = s[a_row, i], s[dq_row, i], s[n_row, i], s[d_row, i]
        weight, exponent = s[weight_row, i], s[exponent_row, i]
        d1 = word(s[DA, i] * s[q_row, i] + a * dq, lb, counts)
        first = word(s[dn_row, i] * d - nn * d1, lb, counts)
        s[D1, i], s[FIRST, i] = d1, first
        first_sum += wide(word(first * weight, 30, counts) * weight, term_shift + s[LENGTH, i] - 86 - 2 * exponent,
                          counts)
    counts[MULTIPLIES] += SLOPE_TERMS_MULTIPLIES * n
    counts[ADDS] += SLOPE_TERMS_ADDS * n
    return first_sum


@kernel(leaf=True)
def curvature_terms(s, a_row, dq_row, n_row, d_row, weight_row, exponent_row, term_shift, counts):
    """The curvature sum of terms (T''/sigma over contacts), after slope_terms at the same beta."""
    lb = LINE_BITS
    n = s.shape[1]
    second_sum = np.int64(0)
    for i in range(n):
        a, dq, nn, d = s[a_row, i], s[dq_row, i], s[n_row, i], s[d_row, i]
        weight, exponent, d1 = s[weight_row, i], s[exponent_row, i], s[D1, i]
        d2 = word(s[DA, i] * dq + a * s[Q2, i], lb - 1, counts)
        inner = word(2 * s[N2, i] * d - nn * d2, lb, counts)
        second = word(inner * d - 2 * d1 * s[FIRST, i], lb, counts)
        curvature = word(word(second * weight, 30, counts) * weight, 30, counts)
        second_sum += wide(curvature * weight, term_shift + s[LENGTH, i] - 144 - 3 * exponent, counts)
    counts[MULTIPLIES] += (TERMS_MULTIPLIES - SLOPE_TERMS_MULTIPLIES) * n
    counts[ADDS] += (TERMS_ADDS - SLOPE_TERMS_ADDS) * n
    return second_sum


@kernel(leaf=True)
def probe(s, v, beta, term_shift, counts):
    """slope_terms at beta > 0: (inside, slope sum)."""
    lb = LINE_BITS
    n = s.shape[1]
    outside = False
    for i in range(n):
        a = word((v[VH, i, 0] << lb) + beta * s[DA, i], lb, counts)
        curve = beta * s[Q2, i]
        partial = word((s[Q1, i] << lb) + curve, lb, counts)
        dq = word((s[Q1, i] << lb) + 2 * curve, lb, counts)
        q_ = word((s[Q0, i] << lb) + beta * partial, lb, counts)
        curve = beta * s[N2, i]
        partial = word((s[N1, i] << lb) + curve, lb, counts)
        dn = word((s[N1, i] << lb) + 2 * curve, lb, counts)
        nn = word((s[N0, i] << lb) + beta * partial, lb, counts)
        s[PROBE_A, i], s[PROBE_Q, i], s[PROBE_DQ, i], s[PROBE_N, i], s[PROBE_DN, i] = a, q_, dq, nn, dn
        if a <= 0 or q_ <= 0:
            outside = True
    counts[MULTIPLIES] += 5 * n
    counts[ADDS] += 8 * n
    if outside:
        return False, np.int64(0)
    for i in range(n):
        s[PROBE_D, i] = word(s[PROBE_A, i] * s[PROBE_Q, i], lb, counts)
        if s[PROBE_D, i] <= 0:
            outside = True
    if outside:
        return False, np.int64(0)
    counts[MULTIPLIES] += n
    for i in range(n):
        s[PROBE_WEIGHT, i], s[PROBE_EXPONENT, i] = reciprocal(s[PROBE_D, i], counts)
    return True, slope_terms(s, PROBE_A, PROBE_Q, PROBE_DQ, PROBE_N, PROBE_DN, PROBE_D, PROBE_WEIGHT,
                             PROBE_EXPONENT, term_shift, counts)


@kernel(leaf=True)
def advance(beta, direction_words, step_exponent, carry, counts, whole, kept):
    """alpha d added to the carry: the whole words into whole, the new carry into kept."""
    n = direction_words.shape[0]
    mask = (np.int64(1) << CARRY_BITS) - 1
    for i in range(n):
        for r in range(3):
            total = carry[i, r] + wide(beta * direction_words[i, r], 29 + step_exponent - CARRY_BITS, counts)
            whole[i, r] = total >> CARRY_BITS
            kept[i, r] = total & mask
    counts[MULTIPLIES] += 3 * n
    counts[ADDS] += 3 * n


@kernel(leaf=True)
def step(forces, carry, mu, mu_bits, weight_gradient, forms, forms_bits, upper, diagonal, projector_bits, metric,
         metric_bits, margin, q, counts, exact, s, v, out_forces, out_carry):
    """One step of (17); on STEP the new iterate and carry are in out_forces, out_carry."""
    n = forces.shape[0]
    overflows = counts[OVERFLOWS]
    if not gradient(forces, mu, mu_bits, weight_gradient, forms, forms_bits, q, counts, s, v):
        return OVERFLOW
    nonzero, exponent = direction(v[GRADIENT], upper, diagonal, projector_bits, q, counts, exact, v[DIRECTION])
    if counts[OVERFLOWS] != overflows:
        return OVERFLOW
    if not nonzero:
        return CONVERGED
    slope0, slope_exponent = slope(v[DIRECTION], metric, metric_bits, exponent, counts)
    if slope0 >= 0:
        return CONVERGED
    step_exponent = line(mu, mu_bits, forms, counts, s, v)
    if counts[OVERFLOWS] != overflows:
        return OVERFLOW
    common = 31 - bit_length(-slope0)
    slope_word = wide(slope0, -common, counts)
    term_shift = forms_bits - q[0] - (common - slope_exponent + 1 + step_exponent + exponent + q[0])
    for i in range(n):
        s[PROBE_A, i], s[PROBE_Q, i], s[PROBE_DQ, i] = v[VH, i, 0], s[Q0, i], s[Q1, i]
        s[PROBE_N, i], s[PROBE_DN, i] = s[N0, i], s[N1, i]
    first0 = slope_terms(s, PROBE_A, PROBE_Q, PROBE_DQ, PROBE_N, PROBE_DN, D0, WEIGHT, EXPONENT, term_shift, counts)
    second0 = curvature_terms(s, PROBE_A, PROBE_DQ, PROBE_N, D0, WEIGHT, EXPONENT, term_shift, counts)
    if probe_failed(counts, overflows):  # terms 2**26 past the slope at 0: Newton's step is below beta's word
        return CONVERGED
    if second0 <= 0:
        beta = np.int64(BETA_CAP)
    else:
        beta = min(np.int64(BETA_CAP), -newton_quotient(slope_word, second0, LINE_BITS))
    if beta > 0:  # one probe: Newton's point kept short of the minimum, else one Newton step back
        before = counts[OVERFLOWS]
        ok, first = probe(s, v, beta, term_shift, counts)
        if probe_failed(counts, before) or not ok:
            beta >>= 1
        elif slope_word + first - first0 > 0:
            second = curvature_terms(s, PROBE_A, PROBE_DQ, PROBE_N, PROBE_D, PROBE_WEIGHT, PROBE_EXPONENT, term_shift,
                                     counts)
            if probe_failed(counts, before):
                beta >>= 1
            elif second > 0:
                change = newton_quotient(slope_word + first - first0, second, LINE_BITS)
                beta = max(beta >> 2, beta - change)
    for _ in range(MAX_HALVINGS):
        if beta <= 0:
            break
        before = counts[OVERFLOWS]
        advance(beta, v[DIRECTION], step_exponent, carry, counts, v[WHOLE], v[KEPT])
        vanishes = True
        for i in range(n):
            for r in range(3):
                if v[WHOLE, i, r] != 0 or v[KEPT, i, r] != carry[i, r]:
                    vanishes = False
        if vanishes:
            break
        for i in range(n):
            for r in range(3):
                v[MOVED, i, r] = add_words(forces[i, r], v[WHOLE, i, r], q[1], q[2], counts)
        if probe_failed(counts, before):  # the trial point leaves the format: too far out
            beta >>= 1
            continue
        if inside(v[MOVED], mu, mu_bits, margin, q, counts):
            for i in range(n):
                for r in range(3):
                    out_forces[i, r] = v[MOVED, i, r]
                    out_carry[i, r] = v[KEPT, i, r]
            return STEP
        beta >>= 1
    if counts[OVERFLOWS] != overflows:
        return OVERFLOW
    return CONVERGED
