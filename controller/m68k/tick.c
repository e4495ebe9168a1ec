/* The fixed-point tick of (17) for the MC68040, freestanding C: controller/fixedpoint/kernels.py, operation for operation. */
/*
 * Integer only (a 68LC040 has no FPU). Words are the raw Q values of
 * controller/fixedpoint (at most 32 bits, held here in 64-bit integers as the
 * numpy ALU and the numba kernel hold them); every operation rounds (to
 * nearest, halves up), saturates and counts as FixedALU does, and the step
 * takes the path of FixedPointRecursion.step. Products and shifts wrap as
 * int64 does in numpy and numba (unsigned arithmetic), and quotients floor
 * as Python's // does.
 *
 * Memory: a header of 32-bit words at IO_BASE (enum header, in the order of
 * controller/m68k/layout.py's HEADER_FIELDS), then the arrays it points to,
 * written by the controller: the grasp's constants once at start-up (start()
 * reads them), the wrench, the iterate and its carry and K every tick. tick() runs K steps
 * and writes back the iterate, its carry, the setpoints' wire integers and
 * their check codes, the counters (deltas of FixedALU's flags), the steps
 * done and the last status. The retarget and the squeeze are stages.c's.
 */

typedef long long i64;
typedef unsigned long long u64;
typedef int i32;
typedef unsigned int u32;

/* the ALU's one-line operations, inlined: a call would cost more than the operation */
#define INLINE inline __attribute__((always_inline))

#define IO_BASE 0x00020000UL
#define MAX_CONTACTS 16
#define MAX_SIZE (3 * MAX_CONTACTS)
#define INT64_MAX_ 0x7fffffffffffffffLL
#define CARRY_BITS 16
#define NEWTON_STEPS 4
#define MAX_HALVINGS 8

enum header {
    H_N, H_RANK, H_FRACTION_BITS, H_MIN_RAW, H_MAX_RAW, H_FLOOR, H_MAX_MOVE,
    H_MULTIPLIER_BITS, H_CONSTRAINT_BITS, H_PROJECTOR_BITS, H_GRASP_BITS, H_SHIFT_BITS,
    H_MULTIPLIER_LARGEST, H_CONSTRAINT_LARGEST, H_PROJECTOR_LARGEST, H_GRASP_LARGEST, H_SHIFT_LARGEST,
    H_MU, H_WP, H_WI, H_ADJUGATE_FORMS, H_WEIGHT_GRADIENT, H_METRIC,
    H_MULTIPLIER_MAP, H_CONSTRAINT_T, H_PROJECTOR, H_GRASP_MATRIX, H_SHIFT,
    H_SETPOINT_NUMERATORS, H_SETPOINT_DENOMINATORS,
    H_ITERATIONS, H_WRENCH, H_FORCES, H_CARRY, H_WIRE, H_COUNTS,
    H_DONE, H_STATUS, H_OVERFLOW_STEPS,
    H_INTERNAL, H_HAS_INTERNAL, H_RETARGET_MARGIN, H_WRENCH_NUMERATORS, H_WRENCH_DENOMINATORS,
    H_CHECK_MU, H_CHECK_MARGIN, H_CHECK_MAX_NORMAL, H_CHECK_MAX_TANGENTIAL,
    H_WRENCH_WIRE, H_SQUEEZE, H_VERDICTS, H_REFUSAL,
    H_FIELDS
};

/* the counters, as kernels.py's: FixedALU's flags in order, then NEEDS_REFERENCE */
enum counter { MULTIPLIES, DIVIDES, ADDS, OVERFLOWS, UNDERFLOWS, ZERO_DIVIDES, PROBE_OVERFLOWS, NEEDS_REFERENCE,
               COUNTERS };
/* a step's status, as kernels.py's */
enum status { STEP, CONVERGED, OVERFLOW, REFERENCE };

static u32 counts[COUNTERS];
static i64 fraction_bits, min_raw, max_raw;
/* set by start(): max_raw - min_raw, and the exact values whose rounding by the format's own shift fits the word */
static u64 word_span, round_half;
static i64 round_low, round_high;

/* --- alu.py, elementwise ------------------------------------------------------------------------- */

static INLINE int fits_word(i64 a) { return a == (i32)a; }

/* a * b as int64 wraps: one 32x32->64 MULS.L when both fit 32 bits (the words almost always do) */
static INLINE i64 wrapping_mul(i64 a, i64 b)
{
    if (fits_word(a) && fits_word(b))
        return (i64)(i32)a * (i32)b;
    return (i64)((u64)a * (u64)b);
}

/* the exact product of two words (each saturated to at most 32 bits): one MULS.L. The sums of
   products below (matrix products, forms, dot products) only ever take words. */
static INLINE i64 word_product(i64 a, i64 b) { return (i64)(i32)a * (i32)b; }

/* floor(n / s + 1/2) of n >= 0, s > 0 (Python's (2n + s) // (2s)): one 64/32 DIVU.L when s and the
   quotient fit 32 bits, else libgcc's 64-bit division */
static INLINE u64 rounded_division(u64 n, u64 s)
{
    u32 high = (u32)(n >> 32), quotient = (u32)n, remainder;
    if (s <= 0xffffffffULL && high < (u32)s) {
        __asm__("divu.l %3,%1:%0" : "=d"(quotient), "=d"(remainder) : "0"(quotient), "d"((u32)s), "1"(high));
        return (u64)quotient + (remainder >= (u32)s - remainder);
    }
    return (2 * n + s) / (2 * s);
}
static INLINE i64 wrapping_shl(i64 a, i64 bits) { return (i64)((u64)a << bits); }
static INLINE i64 magnitude_of(i64 a) { return a < 0 ? -a : a; }

/* Python's a // b */
static i64 floor_div(i64 a, i64 b)
{
    i64 quotient = a / b;
    if ((a % b != 0) && ((a < 0) != (b < 0)))
        quotient -= 1;
    return quotient;
}

static INLINE i64 saturate(i64 value)
{
    if ((u64)value - (u64)min_raw <= word_span) /* min_raw <= value <= max_raw, one unsigned compare */
        return value;
    if (value > max_raw) {
        counts[OVERFLOWS]++;
        return max_raw;
    }
    if (value < min_raw) {
        counts[OVERFLOWS]++;
        return min_raw;
    }
    return value;
}

static INLINE i64 round_shift(i64 exact, i64 shift)
{
    i64 rounded, low, high;
    if (shift <= 0) {
        low = (min_raw >> -shift) - 1;
        high = (max_raw >> -shift) + 1;
        exact = exact < low ? low : exact;
        exact = exact > high ? high : exact;
        return wrapping_shl(exact, -shift);
    }
    rounded = (i64)((u64)exact + (1ULL << (shift - 1))) >> shift;
    if (rounded == 0 && exact != 0)
        counts[UNDERFLOWS]++;
    return rounded;
}

/* saturate(round_shift(exact, shift)), fused for the format's own shift (most products): by the bounds
   start() set, the rounded value fits the word, so the low 32 bits of the shifted sum are all of it */
static INLINE i64 rounded_word(i64 exact, i64 shift)
{
    if (shift == fraction_bits && exact >= round_low && exact < round_high) {
        u64 sum = (u64)exact + round_half;
        i32 rounded = (i32)(((u32)(sum >> 32) << (32 - fraction_bits)) | ((u32)sum >> fraction_bits));
        if (rounded == 0 && exact != 0)
            counts[UNDERFLOWS]++;
        return rounded;
    }
    return saturate(round_shift(exact, shift));
}

static INLINE i64 add(i64 a, i64 b) { counts[ADDS]++; return saturate(a + b); }
static INLINE i64 sub(i64 a, i64 b) { counts[ADDS]++; return saturate(a - b); }

static INLINE i64 mul(i64 a, i64 b, i64 extra_shift)
{
    counts[MULTIPLIES]++;
    return rounded_word(wrapping_mul(a, b), fraction_bits + extra_shift);
}

static INLINE i64 mul_floor(i64 a, i64 b)
{
    counts[MULTIPLIES]++;
    return saturate(wrapping_mul(a, b) >> fraction_bits);
}

static i64 divide(i64 a, i64 b)
{
    i64 numerator = wrapping_shl(a, fraction_bits), safe, magnitude, quotient;
    int zero = b == 0;
    counts[DIVIDES]++;
    if (zero) {
        counts[ZERO_DIVIDES]++;
        counts[OVERFLOWS]++;
    }
    safe = zero ? 1 : magnitude_of(b);
    magnitude = (i64)rounded_division((u64)magnitude_of(numerator), (u64)safe);
    quotient = ((numerator < 0) != (b < 0)) ? -magnitude : magnitude;
    if (quotient == 0 && numerator != 0 && !zero)
        counts[UNDERFLOWS]++;
    if (zero)
        quotient = numerator < 0 ? min_raw : max_raw;
    return saturate(quotient);
}

static i64 largest_magnitude(const i64 *words, int size)
{
    i64 largest = 0;
    int i;
    for (i = 0; i < size; i++)
        if (magnitude_of(words[i]) > largest)
            largest = magnitude_of(words[i]);
    return largest;
}

static int same_words(const i64 *a, const i64 *b, int size)
{
    int i;
    for (i = 0; i < size; i++)
        if (a[i] != b[i])
            return 0;
    return 1;
}

/* terms products of magnitudes first and second stay below 2**63; else NEEDS_REFERENCE */
static int sums_fit(i64 terms, i64 first, i64 second)
{
    /* below 2**63 by bit lengths (no division) when the three fit 32 bits and their lengths add to 63 */
    if (first == 0 || second == 0)
        return 1;
    if (fits_word(first) && fits_word(second) && fits_word(terms)
        && (32 - __builtin_clz((u32)terms)) + (32 - __builtin_clz((u32)first)) + (32 - __builtin_clz((u32)second)) <= 63)
        return 1;
    if (second <= INT64_MAX_ / (terms * first))
        return 1;
    counts[NEEDS_REFERENCE] = 1;
    return 0;
}

/* rounded a @ b per 3x3 block into out, one rounding per entry; a_largest, b_largest: max |entry| of each */
static void block_matmul(const i64 (*a)[3][3], i64 a_largest, const i64 (*b)[3][3], i64 b_largest, int n,
                         i64 (*out)[3][3])
{
    int i, r, c;
    if (!sums_fit(3, a_largest, b_largest))
        return;
    for (i = 0; i < n; i++)
        for (r = 0; r < 3; r++)
            for (c = 0; c < 3; c++) {
                i64 exact = word_product(a[i][r][0], b[i][0][c]) + word_product(a[i][r][1], b[i][1][c])
                            + word_product(a[i][r][2], b[i][2][c]);
                out[i][r][c] = rounded_word(exact, fraction_bits);
            }
    counts[MULTIPLIES] += 27 * n;
    counts[ADDS] += 18 * n;
}

/* a constant matrix (rows, terms) of 32-bit words with `bits` fraction bits, whose largest
   magnitude is `largest`, times a vector of words, rounded once per entry */
static void times(const i32 *matrix, int rows, int terms, i64 bits, i64 largest, const i64 *vector, i64 *out)
{
    int row, column;
    if (!sums_fit(terms, largest, largest_magnitude(vector, terms)))
        return;
    for (row = 0; row < rows; row++) {
        i64 exact = 0;
        const i32 *entries = matrix + row * terms;
        for (column = 0; column < terms; column++)
            exact += word_product(entries[column], vector[column]);
        out[row] = rounded_word(exact, bits);
    }
    counts[MULTIPLIES] += rows * terms;
    counts[ADDS] += rows * (terms - 1);
}

/* exact sum(a * b) with 2n fraction bits; NEEDS_REFERENCE when it might not fit */
static i64 wide_dot(const i64 *a, const i64 *b, int size)
{
    i64 total = 0;
    int i;
    counts[MULTIPLIES] += size;
    counts[ADDS] += size > 1 ? size - 1 : 0;
    if (!sums_fit(size, largest_magnitude(a, size), largest_magnitude(b, size)))
        return 0;
    for (i = 0; i < size; i++)
        total += word_product(a[i], b[i]);
    return total;
}

/* floor(numerator * 2**bits / denominator); NEEDS_REFERENCE when the shift would leave 64 bits */
static i64 scaled_quotient(i64 numerator, i64 bits, i64 denominator)
{
    if (bits >= 0) {
        if (bits > 62 || magnitude_of(numerator) > (INT64_MAX_ >> bits)) {
            counts[NEEDS_REFERENCE] = 1;
            return 0;
        }
        return floor_div(wrapping_shl(numerator, bits), denominator);
    }
    if (-bits > 62 || magnitude_of(denominator) > (INT64_MAX_ >> -bits)) {
        counts[NEEDS_REFERENCE] = 1;
        return 0;
    }
    return floor_div(numerator, wrapping_shl(denominator, -bits));
}

/* --- recursion.py ------------------------------------------------------------------------------- */

struct grasp {
    int n, size, rank;
    i64 floor, max_move;
    i64 mu[MAX_CONTACTS], wp[MAX_CONTACTS][3][3], wi[MAX_CONTACTS][3][3], adjugate_forms[MAX_CONTACTS][3][3];
    i64 weight_gradient[MAX_SIZE], metric[MAX_SIZE], wrench[6];
    const i32 *multiplier_map, *constraint_t, *projector, *grasp_matrix, *shift;
    i64 multiplier_bits, constraint_bits, projector_bits, grasp_bits, shift_bits;
    i64 multiplier_largest, constraint_largest, projector_largest, grasp_largest, shift_largest;
    i64 wi_largest, adjugate_largest; /* of the constant blocks, found once by start() */
};

static struct grasp g;

/* scratch, as the numba kernel's buffers */
static i64 v[MAX_CONTACTS][3], dv[MAX_CONTACTS][3], product[MAX_CONTACTS][3];
static i64 adjugate[MAX_CONTACTS][3][3], inverse[MAX_CONTACTS][3][3], block_product[MAX_CONTACTS][3][3],
    blocks[MAX_CONTACTS][3][3];
static i64 multipliers[6], removed[MAX_SIZE], reduced[MAX_SIZE], residual[6], change[MAX_SIZE];
static i64 gradient_[MAX_CONTACTS][3], direction_[MAX_CONTACTS][3], scaled[MAX_CONTACTS][3];
static i64 whole[MAX_CONTACTS][3], kept[MAX_CONTACTS][3], moved[MAX_CONTACTS][3];
enum { A0, DA, Q0, Q1, Q2, N0, N1, N2, COEFFICIENTS };
static i64 coefficients[COEFFICIENTS][MAX_CONTACTS], probe_a[MAX_CONTACTS], probe_q[MAX_CONTACTS];

/* v = (a, x, y) per contact, a = mu c1 rounded down */
static void coordinates(const i64 (*forces)[3])
{
    int i;
    for (i = 0; i < g.n; i++) {
        v[i][0] = mul_floor(g.mu[i], forces[i][0]);
        v[i][1] = forces[i][1];
        v[i][2] = forces[i][2];
    }
}

/* the force gradient of Phi into out */
static void gradient(const i64 (*forces)[3], i64 (*out)[3])
{
    int i, r, c;
    i64 inverse_largest;
    coordinates(forces);
    for (i = 0; i < g.n; i++) {
        i64 a = v[i][0], x = v[i][1], y = v[i][2];
        i64 a2 = mul(a, a, 0), x2 = mul(x, x, 0), y2 = mul(y, y, 0);
        i64 xy = mul(x, y, 0), ax = mul(a, x, 0), ay = mul(a, y, 0), determinant_factor;
        adjugate[i][0][0] = sub(a2, y2);
        adjugate[i][1][1] = sub(a2, x2);
        adjugate[i][2][2] = a2;
        adjugate[i][0][1] = adjugate[i][1][0] = xy;
        adjugate[i][0][2] = adjugate[i][2][0] = -ax;
        adjugate[i][1][2] = adjugate[i][2][1] = -ay;
        determinant_factor = sub(adjugate[i][0][0], x2); /* s = a^2 - x^2 - y^2 */
        for (r = 0; r < 3; r++)
            for (c = 0; c < 3; c++) /* adj / s / a */
                inverse[i][r][c] = divide(divide(adjugate[i][r][c], determinant_factor), a);
    }
    inverse_largest = largest_magnitude(&inverse[0][0][0], 9 * g.n);
    block_matmul((const i64 (*)[3][3])inverse, inverse_largest, (const i64 (*)[3][3])g.wi, g.wi_largest, g.n,
                 block_product);
    if (counts[NEEDS_REFERENCE])
        return;
    block_matmul((const i64 (*)[3][3])block_product, largest_magnitude(&block_product[0][0][0], 9 * g.n),
                 (const i64 (*)[3][3])inverse, inverse_largest, g.n, blocks);
    if (counts[NEEDS_REFERENCE])
        return;
    for (i = 0; i < g.n; i++) {
        i64 trace;
        for (r = 0; r < 3; r++)
            for (c = 0; c < 3; c++)
                blocks[i][r][c] = sub(g.wp[i][r][c], blocks[i][r][c]);
        trace = add(add(blocks[i][0][0], blocks[i][1][1]), blocks[i][2][2]);
        out[i][0] = mul(g.mu[i], trace, 0);
        out[i][1] = add(blocks[i][0][2], blocks[i][2][0]);
        out[i][2] = add(blocks[i][1][2], blocks[i][2][1]);
    }
}

/* -Q-bar (g - C' L g) into out */
static void direction(const i64 (*gradient_words)[3], i64 (*out)[3])
{
    const i64 *flat = &gradient_words[0][0];
    i64 *projected = &out[0][0];
    int j;
    times(g.multiplier_map, g.rank, g.size, g.multiplier_bits, g.multiplier_largest, flat, multipliers);
    if (counts[NEEDS_REFERENCE])
        return;
    times(g.constraint_t, g.size, g.rank, g.constraint_bits, g.constraint_largest, multipliers, removed);
    if (counts[NEEDS_REFERENCE])
        return;
    for (j = 0; j < g.size; j++)
        reduced[j] = sub(flat[j], removed[j]);
    times(g.projector, g.size, g.size, g.projector_bits, g.projector_largest, reduced, projected);
    for (j = 0; j < g.size; j++)
        projected[j] = -projected[j];
}

/* every contact strictly inside its cone by more than margin (raw word): exact */
static int inside(const i64 (*forces)[3], i64 margin)
{
    int i;
    coordinates(forces);
    counts[ADDS] += g.n;
    for (i = 0; i < g.n; i++)
        if (v[i][0] - margin <= 0)
            return 0;
    counts[MULTIPLIES] += 3 * g.n;
    counts[ADDS] += 2 * g.n;
    for (i = 0; i < g.n; i++) {
        i64 reduced_a = v[i][0] - margin;
        if (!(wrapping_mul(reduced_a, reduced_a) - (wrapping_mul(v[i][1], v[i][1]) + wrapping_mul(v[i][2], v[i][2])) > 0))
            return 0;
    }
    return 1;
}

/* c - S (W c + f_ext) into out */
static void rebalance(const i64 (*forces)[3], i64 (*out)[3])
{
    const i64 *flat = &forces[0][0];
    i64 *moved_flat = &out[0][0];
    int j;
    times(g.grasp_matrix, 6, g.size, g.grasp_bits, g.grasp_largest, flat, residual);
    if (counts[NEEDS_REFERENCE])
        return;
    for (j = 0; j < 6; j++)
        residual[j] = add(residual[j], g.wrench[j]);
    times(g.shift, g.size, 6, g.shift_bits, g.shift_largest, residual, change);
    if (counts[NEEDS_REFERENCE])
        return;
    for (j = 0; j < g.size; j++)
        moved_flat[j] = add(flat[j], change[j]);
}

static i64 bit_length(i64 value)
{
    i64 length = 0;
    while (value) {
        value >>= 1;
        length++;
    }
    return length;
}

/* direction * 2**k into out with the largest |entry| in [1/2, 1); returns k */
static i64 scaled_direction(const i64 *flat, i64 *out)
{
    i64 largest = largest_magnitude(flat, g.size), exponent;
    int j;
    if (largest == 0) {
        for (j = 0; j < g.size; j++)
            out[j] = flat[j];
        return 0;
    }
    exponent = fraction_bits - bit_length(largest);
    for (j = 0; j < g.size; j++) {
        if (exponent >= 0) {
            out[j] = wrapping_shl(flat[j], exponent);
        } else {
            i64 magnitude = (magnitude_of(flat[j]) + (1LL << (-exponent - 1))) >> -exponent;
            out[j] = flat[j] < 0 ? -magnitude : magnitude;
        }
    }
    return exponent;
}

/* left' F right per contact into out: F = J = diag(1, -1, -1), or the adjugate forms when use_matrix */
static void form(const i64 (*left)[3], const i64 (*right)[3], int use_matrix, i64 *out)
{
    int i, r;
    if (use_matrix) {
        if (!sums_fit(3, g.adjugate_largest, largest_magnitude(&right[0][0], 3 * g.n)))
            return;
        for (i = 0; i < g.n; i++)
            for (r = 0; r < 3; r++) {
                i64 exact = word_product(g.adjugate_forms[i][r][0], right[i][0])
                            + word_product(g.adjugate_forms[i][r][1], right[i][1])
                            + word_product(g.adjugate_forms[i][r][2], right[i][2]);
                product[i][r] = rounded_word(exact, fraction_bits);
            }
        counts[MULTIPLIES] += 9 * g.n;
        counts[ADDS] += 6 * g.n;
    } else {
        for (i = 0; i < g.n; i++) {
            product[i][0] = right[i][0];
            product[i][1] = -right[i][1];
            product[i][2] = -right[i][2];
        }
    }
    for (i = 0; i < g.n; i++)
        out[i] = mul(left[i][0], product[i][0], 0) + mul(left[i][1], product[i][1], 0)
                 + mul(left[i][2], product[i][2], 0);
}

/* the line's per-contact coefficients for the scaled direction; returns the slope Tr(Wp D) */
static i64 line(const i64 (*forces)[3], const i64 (*scaled_words)[3])
{
    int i;
    coordinates(forces);
    for (i = 0; i < g.n; i++) {
        dv[i][0] = mul(g.mu[i], scaled_words[i][0], 0);
        dv[i][1] = scaled_words[i][1];
        dv[i][2] = scaled_words[i][2];
        coefficients[A0][i] = v[i][0];
        coefficients[DA][i] = dv[i][0];
    }
    form((const i64 (*)[3])v, (const i64 (*)[3])v, 0, coefficients[Q0]);
    form((const i64 (*)[3])v, (const i64 (*)[3])dv, 0, coefficients[Q1]);
    form((const i64 (*)[3])dv, (const i64 (*)[3])dv, 0, coefficients[Q2]);
    form((const i64 (*)[3])v, (const i64 (*)[3])v, 1, coefficients[N0]);
    if (counts[NEEDS_REFERENCE])
        return 0;
    form((const i64 (*)[3])v, (const i64 (*)[3])dv, 1, coefficients[N1]);
    if (counts[NEEDS_REFERENCE])
        return 0;
    form((const i64 (*)[3])dv, (const i64 (*)[3])dv, 1, coefficients[N2]);
    if (counts[NEEDS_REFERENCE])
        return 0;
    for (i = 0; i < g.n; i++) {
        coefficients[Q1][i] *= 2;
        coefficients[N1][i] *= 2;
    }
    counts[ADDS] += 2 * 6 * g.n;
    return wide_dot(g.weight_gradient, &scaled_words[0][0], g.size) >> fraction_bits;
}

/* a probe begun at overflows_before saturated: its overflows count as probe overflows */
static int probe_failed(u32 overflows_before)
{
    u32 extra = counts[OVERFLOWS] - overflows_before;
    if (extra) {
        counts[OVERFLOWS] = overflows_before;
        counts[PROBE_OVERFLOWS] += extra;
    }
    return extra > 0;
}

/* Phi's slope and curvature along the line at alpha, scaled by 2**k and 2**2k; 0 where some a or q
   is at most the floor or the probe saturated */
static int derivatives(i64 slope, i64 k, i64 alpha, i64 *first_out, i64 *second_out)
{
    u32 before = counts[OVERFLOWS];
    i64 one = 1LL << fraction_bits, first_sum = 0, second_sum = 0;
    i64 (*c)[MAX_CONTACTS] = coefficients;
    int i;
    for (i = 0; i < g.n; i++) {
        probe_a[i] = add(c[A0][i], mul(alpha, c[DA][i], k));
        probe_q[i] = add(c[Q0][i], mul(alpha, add(c[Q1][i], mul(alpha, c[Q2][i], k)), k));
    }
    if (probe_failed(before))
        return 0;
    for (i = 0; i < g.n; i++)
        if (probe_a[i] <= g.floor || probe_q[i] <= g.floor)
            return 0;
    for (i = 0; i < g.n; i++) {
        i64 a = probe_a[i], qa = probe_q[i];
        i64 inverse_det = mul(divide(one, a), divide(one, qa), 0);
        i64 value = add(c[N0][i], mul(alpha, add(c[N1][i], mul(alpha, c[N2][i], k)), k));
        i64 dn = add(c[N1][i], mul(2 * alpha, c[N2][i], k));
        i64 dq = add(c[Q1][i], mul(2 * alpha, c[Q2][i], k));
        i64 t = mul(value, inverse_det, 0);
        i64 d_det = add(mul(c[DA][i], qa, 0), mul(a, dq, 0));
        i64 half_dd_det = add(mul(c[DA][i], dq, 0), mul(a, c[Q2][i], 0));
        i64 first = mul(sub(dn, mul(t, d_det, 0)), inverse_det, 0);
        i64 half_second = sub(mul(sub(c[N2][i], mul(t, half_dd_det, 0)), inverse_det, 0),
                              mul(mul(d_det, inverse_det, 0), first, 0));
        i64 second = add(half_second, half_second);
        first_sum += first;
        second_sum += second;
    }
    counts[ADDS] += 2 * g.n;
    if (probe_failed(before))
        return 0;
    *first_out = slope + first_sum;
    *second_out = second_sum;
    return 1;
}

/* alpha d added to the carry at CARRY_BITS below the word: the whole words and the new carry */
static void advance(i64 alpha, const i64 *scaled_flat, i64 exponent, const i64 *carry)
{
    i64 shift = fraction_bits + exponent - CARRY_BITS, mask = (1LL << CARRY_BITS) - 1;
    i64 *whole_flat = &whole[0][0], *kept_flat = &kept[0][0];
    int j;
    for (j = 0; j < g.size; j++) {
        i64 exact = wrapping_mul(alpha, scaled_flat[j]);
        i64 fine = shift > 0 ? round_shift(exact, shift) : wrapping_shl(exact, -shift);
        i64 total = carry[j] + fine;
        whole_flat[j] = total >> CARRY_BITS;
        kept_flat[j] = total & mask;
    }
    counts[MULTIPLIES] += g.size;
    counts[ADDS] += g.size;
}

/* One step of (17) from strictly feasible, balanced forces and their carry, in place on STEP
   (the iterate stays on CONVERGED, OVERFLOW and REFERENCE). */
static int step(i64 (*forces)[3], i64 (*carry)[3])
{
    u32 overflows = counts[OVERFLOWS];
    i64 exponent, slope_line, first_zero, second_zero, norm, shift, slope, cap, newton, low, noise;
    i64 first, second, back;
    int i, j, accepted = 0, halving;
    gradient((const i64 (*)[3])forces, gradient_);
    if (counts[NEEDS_REFERENCE])
        return REFERENCE;
    direction((const i64 (*)[3])gradient_, direction_);
    if (counts[NEEDS_REFERENCE])
        return REFERENCE;
    if (counts[OVERFLOWS] != overflows)
        return OVERFLOW;
    if (largest_magnitude(&direction_[0][0], g.size) == 0)
        return CONVERGED;
    exponent = scaled_direction(&direction_[0][0], &scaled[0][0]);
    slope_line = line((const i64 (*)[3])forces, (const i64 (*)[3])scaled);
    if (counts[NEEDS_REFERENCE])
        return REFERENCE;
    i = derivatives(slope_line, exponent, 0, &first_zero, &second_zero);
    if (counts[OVERFLOWS] != overflows)
        return OVERFLOW;
    if (!i || second_zero <= 0)
        return CONVERGED;
    /* the slope -d' M d, scaled by 2**k: -(d_s' M d_s) / 2**k in words */
    for (j = 0; j < g.size; j++)
        (&product[0][0])[j] = mul(g.metric[j], (&scaled[0][0])[j], 0);
    norm = wide_dot(&scaled[0][0], &product[0][0], g.size);
    if (counts[NEEDS_REFERENCE])
        return REFERENCE;
    shift = fraction_bits + exponent;
    if (shift < 0 && (-shift > 62 || magnitude_of(norm) > (INT64_MAX_ >> -shift)))
        return REFERENCE;
    slope = -(shift >= 0 ? norm >> shift : wrapping_shl(norm, -shift));
    cap = scaled_quotient(g.max_move, shift, largest_magnitude(&scaled[0][0], g.size));
    newton = scaled_quotient(-slope, shift, second_zero);
    if (counts[NEEDS_REFERENCE])
        return REFERENCE;
    low = cap < newton ? cap : newton; /* Newton from 0 */
    noise = 2 * magnitude_of(first_zero - slope);
    for (i = 0; i < NEWTON_STEPS + MAX_HALVINGS; i++) {
        if (low <= 0)
            break;
        if (!derivatives(slope_line, exponent, low, &first, &second)) {
            low >>= 1;
            continue;
        }
        if (first <= noise || second <= 0) /* not clearly past the minimiser */
            break;
        back = scaled_quotient(first, shift, second);
        if (counts[NEEDS_REFERENCE])
            return REFERENCE;
        low = (low >> 2) > low - back ? (low >> 2) : low - back;
    }
    for (halving = 0; halving < MAX_HALVINGS; halving++) {
        if (low == 0)
            break;
        advance(low, &scaled[0][0], exponent, &carry[0][0]);
        if (largest_magnitude(&whole[0][0], g.size) == 0 && same_words(&kept[0][0], &carry[0][0], g.size))
            break; /* the step vanishes even below the word */
        for (j = 0; j < g.size; j++)
            (&whole[0][0])[j] = add((&forces[0][0])[j], (&whole[0][0])[j]);
        rebalance((const i64 (*)[3])whole, moved);
        if (counts[NEEDS_REFERENCE])
            return REFERENCE;
        if (inside((const i64 (*)[3])moved, 0)) {
            accepted = 1;
            break;
        }
        low >>= 1;
    }
    if (counts[OVERFLOWS] != overflows)
        return OVERFLOW;
    if (!accepted)
        return CONVERGED;
    for (j = 0; j < g.size; j++) {
        (&forces[0][0])[j] = (&moved[0][0])[j];
        (&carry[0][0])[j] = (&kept[0][0])[j];
    }
    return STEP;
}

/* --- wire.py ------------------------------------------------------------------------------------ */

/* numerator / denominator to nearest, halves away from zero (denominator > 0) */
static i64 rounded_quotient(i64 numerator, i64 denominator)
{
    i64 magnitude = (i64)rounded_division((u64)magnitude_of(numerator), (u64)denominator);
    return numerator < 0 ? -magnitude : magnitude;
}

/* --- the tick ----------------------------------------------------------------------------------- */

static volatile i32 *const header = (volatile i32 *)IO_BASE;

static const i32 *array_at(int field) { return (const i32 *)(IO_BASE + (u32)header[field]); }
static i32 *mutable_array_at(int field) { return (i32 *)(IO_BASE + (u32)header[field]); }

static void load_words(int field, i64 *out, int size)
{
    const i32 *words = array_at(field);
    int j;
    for (j = 0; j < size; j++)
        out[j] = words[j];
}

static i64 forces_words[MAX_CONTACTS][3], carry_words[MAX_CONTACTS][3];

#include "stages.c"

/* Start-up, and after every change of grasp: the grasp's constants from the header and its arrays. */
void start(void)
{
    g.n = header[H_N];
    g.size = 3 * g.n;
    g.rank = header[H_RANK];
    fraction_bits = header[H_FRACTION_BITS];
    min_raw = header[H_MIN_RAW];
    max_raw = header[H_MAX_RAW];
    g.floor = header[H_FLOOR];
    g.max_move = header[H_MAX_MOVE];
    load_words(H_MU, g.mu, g.n);
    load_words(H_WP, &g.wp[0][0][0], 9 * g.n);
    load_words(H_WI, &g.wi[0][0][0], 9 * g.n);
    load_words(H_ADJUGATE_FORMS, &g.adjugate_forms[0][0][0], 9 * g.n);
    load_words(H_WEIGHT_GRADIENT, g.weight_gradient, g.size);
    load_words(H_METRIC, g.metric, g.size);
    g.multiplier_map = array_at(H_MULTIPLIER_MAP);
    g.constraint_t = array_at(H_CONSTRAINT_T);
    g.projector = array_at(H_PROJECTOR);
    g.grasp_matrix = array_at(H_GRASP_MATRIX);
    g.shift = array_at(H_SHIFT);
    g.multiplier_bits = header[H_MULTIPLIER_BITS];
    g.constraint_bits = header[H_CONSTRAINT_BITS];
    g.projector_bits = header[H_PROJECTOR_BITS];
    g.grasp_bits = header[H_GRASP_BITS];
    g.shift_bits = header[H_SHIFT_BITS];
    g.multiplier_largest = header[H_MULTIPLIER_LARGEST];
    g.constraint_largest = header[H_CONSTRAINT_LARGEST];
    g.projector_largest = header[H_PROJECTOR_LARGEST];
    g.grasp_largest = header[H_GRASP_LARGEST];
    g.shift_largest = header[H_SHIFT_LARGEST];
    g.wi_largest = largest_magnitude(&g.wi[0][0][0], 9 * g.n);
    g.adjugate_largest = largest_magnitude(&g.adjugate_forms[0][0][0], 9 * g.n);
    word_span = (u64)max_raw - (u64)min_raw;
    round_half = 1ULL << (fraction_bits - 1);
    round_low = wrapping_mul(min_raw, 1LL << fraction_bits) - (i64)round_half;
    round_high = wrapping_mul(max_raw + 1, 1LL << fraction_bits) - (i64)round_half;
    start_stages();
}

/* The tick: K steps of (17), then the iterate, its carry, the wire integers, their check and the counters out. */
void tick(void)
{
    i32 *forces_out = mutable_array_at(H_FORCES), *carry_out = mutable_array_at(H_CARRY);
    int iterations = header[H_ITERATIONS], done = 0, status = CONVERGED, overflow_steps = 0, j;
    u32 before[COUNTERS];
    begin_call();
    load_words(H_WRENCH, g.wrench, 6);
    load_words(H_CARRY, &carry_words[0][0], g.size);
    while (done < iterations) {
        for (j = 0; j < COUNTERS; j++)
            before[j] = counts[j];
        status = step(forces_words, carry_words);
        if (status == REFERENCE) { /* the controller runs this step on its reference: not counted here */
            for (j = 0; j < COUNTERS; j++)
                counts[j] = before[j];
            break;
        }
        overflow_steps += status == OVERFLOW;
        done++;
    }
    for (j = 0; j < g.size; j++) {
        forces_out[j] = (i32)(&forces_words[0][0])[j];
        carry_out[j] = (i32)(&carry_words[0][0])[j];
    }
    setpoints_out(&forces_words[0][0]);
    write_counts();
    header[H_DONE] = done;
    header[H_STATUS] = status;
    header[H_OVERFLOW_STEPS] = overflow_steps;
}
