/* The fixed-point tick of (17) for the MC68040, freestanding C: controller/fixedpoint/kernels.py, operation for operation. */
/*
 * Integer only (a 68LC040 has no FPU). Words are 32-bit (i32); the only
 * 64-bit arithmetic is a product (one MULS.L 32x32->64), an exact sum of
 * products, and the line search's slope and curvature sums. Every result
 * rounds (to nearest, halves up), saturates and counts as FixedALU does, and
 * the step takes the path of FixedPointRecursion.step (docs/fixed_point.md).
 *
 * Memory: a header of 32-bit words at IO_BASE (enum header, in the order of
 * controller/m68k/layout.py's HEADER_FIELDS), then the arrays it points to,
 * written by the controller: the grasp's constants once at start-up (start()
 * reads them), the wrench, the iterate and its carry and K every tick. tick() runs K steps
 * and writes back the iterate, its carry, the setpoints' wire integers and
 * their check codes, the counters (deltas of FixedALU's flags), the steps
 * done and the last status. The retarget and the squeeze are stages.c's.
 *
 * For other kernels on this CPU: a word is an i32; rebalance(forces, out)
 * and inside(forces, margin) take (N, 3) arrays of words of the grasp's
 * format and use the wrench of the last tick (g.wrench).
 */

typedef long long i64;
typedef unsigned long long u64;
typedef int i32;
typedef unsigned int u32;

/* the ALU's operations, inlined: a call would cost more than the operation */
#define INLINE static inline __attribute__((always_inline))
/* a phase of the step: compiled on its own (inlined into step() its 64-bit temporaries would spill) */
#define PHASE static __attribute__((noinline))

#define IO_BASE 0x00020000UL
#define MAX_CONTACTS 16
#define MAX_SIZE (3 * MAX_CONTACTS)
#define WORD_MAX 0x7fffffff
#define WORD_MIN (-WORD_MAX - 1)
#define WIDE_LIMIT (1LL << 57)
#define LINE_BITS 28
#define BETA_CAP (3 << (LINE_BITS - 2))
#define MAX_HALVINGS 8
#define CARRY_BITS 16
#define GRADIENT_MULTIPLIES 20
#define GRADIENT_ADDS 8
#define LINE_MULTIPLIES 13
#define LINE_ADDS 8
#define TERMS_MULTIPLIES 15
#define TERMS_ADDS 7
#define SLOPE_TERMS_MULTIPLIES 6
#define SLOPE_TERMS_ADDS 3

enum header {
    H_N, H_FRACTION_BITS, H_MIN_RAW, H_MAX_RAW,
    H_MU_BITS, H_ADJUGATE_BITS, H_PROJECTOR_BITS, H_METRIC_BITS, H_GRASP_BITS, H_SHIFT_BITS,
    H_MU, H_WEIGHT_GRADIENT, H_ADJUGATE_FORMS, H_PROJECTOR_UPPER, H_PROJECTOR_DIAGONAL, H_METRIC,
    H_GRASP_MATRIX, H_SHIFT, H_SETPOINT_NUMERATORS, H_SETPOINT_DENOMINATORS,
    H_ITERATIONS, H_STEP_MARGIN, H_WRENCH, H_FORCES, H_CARRY, H_WIRE, H_COUNTS,
    H_DONE, H_STATUS, H_OVERFLOW_STEPS,
    H_INTERNAL, H_HAS_INTERNAL, H_RETARGET_MARGIN, H_WRENCH_NUMERATORS, H_WRENCH_DENOMINATORS,
    H_CHECK_MU, H_CHECK_MARGIN, H_CHECK_MAX_NORMAL, H_CHECK_MAX_TANGENTIAL,
    H_WRENCH_WIRE, H_SQUEEZE, H_VERDICTS, H_REFUSAL, H_SQUEEZE_STEPS,
    H_FIELDS
};

/* the counters, as kernels.py's: FixedALU's flags in order */
enum counter { MULTIPLIES, DIVIDES, ADDS, OVERFLOWS, UNDERFLOWS, ZERO_DIVIDES, PROBE_OVERFLOWS, COUNTERS };
/* a step's status, as kernels.py's */
enum status { STEP, CONVERGED, OVERFLOW };

static u32 counts[COUNTERS];

/* --- alu.py, elementwise ------------------------------------------------------------------------- */

/* the exact product of two words: one MULS.L 32x32->64 */
INLINE i64 product(i32 a, i32 b) { return (i64)a * b; }

INLINE int bit_length(u32 value) { return value ? 32 - __builtin_clz(value) : 0; }

INLINE int bit_length64(u64 value)
{
    u32 high = (u32)(value >> 32);
    return high ? 64 - __builtin_clz(high) : bit_length((u32)value);
}

/* FixedALU.extract into [low, high] (an i64: a word, the format's range or the wide limit) */
INLINE i64 extract(i64 exact, int shift, i64 low, i64 high)
{
    i64 result;
    if (shift > 62)
        return 0;
    if (shift > 0) {
        result = (exact + (1LL << (shift - 1))) >> shift;
    } else {
        if (exact == 0)
            return 0;
        if (-shift >= 31 || exact > (high >> -shift) || exact < (low >> -shift)) {
            counts[OVERFLOWS]++;
            return exact > 0 ? high : low;
        }
        result = exact << -shift;
    }
    if (result > high) {
        counts[OVERFLOWS]++;
        return high;
    }
    if (result < low) {
        counts[OVERFLOWS]++;
        return low;
    }
    return result;
}

/* extract into a 32-bit word by a constant right shift 0 < s < 32, in 32-bit operations: the rounded
   sum's bits from 31 + s up must all be its sign, else it saturates by that sign */
INLINE i32 word(i64 exact, int shift)
{
    u64 sum = (u64)exact + (1ULL << (shift - 1));
    i32 high = (i32)(sum >> 32);
    if ((u32)((high >> (shift - 1)) + 1) > 1) {
        counts[OVERFLOWS]++;
        return high < 0 ? WORD_MIN : WORD_MAX;
    }
    return (i32)(((u32)sum >> shift) | ((u32)high << (32 - shift)));
}

/* Exact sums of products in two 32-bit halves (high, low), so that gcc keeps them in data registers:
   one MULS.L to a register pair per product, ADD.L/ADDX.L (or SUB.L/SUBX.L) to accumulate. */
INLINE void mul_set(i32 *high, u32 *low, i32 a, i32 b)
{
    u32 product_low = (u32)a;
    i32 product_high;
    __asm__("muls.l %2,%1:%0" : "+d"(product_low), "=d"(product_high) : "d"(b));
    *high = product_high;
    *low = product_low;
}

INLINE void mul_add(i32 *high, u32 *low, i32 a, i32 b)
{
    u32 product_low = (u32)a;
    i32 product_high;
    __asm__("muls.l %4,%1:%0\n\tadd.l %0,%2\n\taddx.l %1,%3"
            : "+&d"(product_low), "=&d"(product_high), "+d"(*low), "+d"(*high) : "d"(b) : "cc");
}

INLINE void mul_sub(i32 *high, u32 *low, i32 a, i32 b)
{
    u32 product_low = (u32)a;
    i32 product_high;
    __asm__("muls.l %4,%1:%0\n\tsub.l %0,%2\n\tsubx.l %1,%3"
            : "+&d"(product_low), "=&d"(product_high), "+d"(*low), "+d"(*high) : "d"(b) : "cc");
}

INLINE void double_sum(i32 *high, u32 *low)
{
    __asm__("add.l %0,%0\n\taddx.l %1,%1" : "+d"(*low), "+d"(*high) : : "cc");
}

/* (high, low) += value << LINE_BITS */
INLINE void add_lifted(i32 *high, u32 *low, i32 value)
{
    __asm__("add.l %2,%0\n\taddx.l %3,%1"
            : "+d"(*low), "+d"(*high) : "d"((u32)value << LINE_BITS), "d"(value >> (32 - LINE_BITS)) : "cc");
}

INLINE u64 as_u64(u32 high, u32 low) { return ((u64)high << 32) | low; }

INLINE i64 as_i64(i32 high, u32 low) { return (i64)(((u64)(u32)high << 32) | low); }

/* word(): the sum (high, low) rounded by 0 < shift < 32 bits */
INLINE i32 round_word(i32 high, u32 low, int shift)
{
    u32 half = 1U << (shift - 1), zero = 0;
    __asm__("add.l %2,%0\n\taddx.l %3,%1" : "+d"(low), "+d"(high) : "di"(half), "d"(zero) : "cc");
    if ((u32)high + half >= 2 * half) { /* high outside [-2**(shift-1), 2**(shift-1)) */
        counts[OVERFLOWS]++;
        return high < 0 ? WORD_MIN : WORD_MAX;
    }
    return (i32)((low >> shift) | ((u32)high << (32 - shift)));
}

/* the product a b rounded by 0 < shift < 32 bits */
INLINE i32 mul_word(i32 a, i32 b, int shift)
{
    i32 high;
    u32 low;
    mul_set(&high, &low, a, b);
    return round_word(high, low, shift);
}

/* extract(value, shift) of a word: a left shift by -shift (saturating) or a rounded right shift */
INLINE i32 shift_word(i32 value, int shift)
{
    if (shift > 0)
        return shift > 31 ? 0 : round_word(value >> 31, (u32)value, shift);
    if (shift == 0 || value == 0)
        return value;
    if (-shift >= 31 || value > (WORD_MAX >> -shift) || value < (WORD_MIN >> -shift)) {
        counts[OVERFLOWS]++;
        return value > 0 ? WORD_MAX : WORD_MIN;
    }
    return value << -shift;
}

/* extract(a b, shift) into [low, high] with the product in a register pair: a right shift of fewer
   than 32 bits, or of the high word alone (32 to 62), else the general case */
INLINE i64 extract_product(i32 a, i32 b, int shift, i64 low, i64 high)
{
    i32 top;
    u32 bottom;
    i64 result;
    if (shift <= 0 || shift > 62)
        return extract(product(a, b), shift, low, high);
    mul_set(&top, &bottom, a, b);
    if (shift < 32) {
        u32 half = 1U << (shift - 1), zero = 0;
        __asm__("add.l %2,%0\n\taddx.l %3,%1" : "+d"(bottom), "+d"(top) : "di"(half), "d"(zero) : "cc");
        result = as_i64(top >> shift, (bottom >> shift) | ((u32)top << (32 - shift)));
    } else {
        u32 half = shift == 32 ? 1U << 31 : 0, zero = 0;
        __asm__("add.l %2,%0\n\taddx.l %3,%1" : "+d"(bottom), "+d"(top) : "di"(half), "d"(zero) : "cc");
        if (shift > 32)
            top += 1 << (shift - 33); /* no carry out: the product is below 2**62 */
        result = top >> (shift - 32);
    }
    if (low == -WIDE_LIMIT && high == WIDE_LIMIT && shift >= 5)
        return result; /* |a b| <= 2**62, so (a b + 2**(shift-1)) >> shift <= 2**57: no saturation */
    if (result > high) {
        counts[OVERFLOWS]++;
        return high;
    }
    if (result < low) {
        counts[OVERFLOWS]++;
        return low;
    }
    return result;
}

/* (high, low) += extract(a b, shift) into the wide range, in registers where it cannot saturate (5 <= shift <= 62) */
INLINE void add_wide_product(i32 *high, u32 *low, i32 a, i32 b, int shift)
{
    i32 top;
    u32 bottom;
    if (shift < 5 || shift > 62) {
        i64 value = extract_product(a, b, shift, -WIDE_LIMIT, WIDE_LIMIT);
        top = (i32)(value >> 32);
        bottom = (u32)value;
    } else {
        mul_set(&top, &bottom, a, b);
        if (shift < 32) {
            u32 half = 1U << (shift - 1), zero = 0;
            __asm__("add.l %2,%0\n\taddx.l %3,%1" : "+d"(bottom), "+d"(top) : "di"(half), "d"(zero) : "cc");
            bottom = (bottom >> shift) | ((u32)top << (32 - shift));
            top >>= shift;
        } else {
            if (shift == 32)
                top += bottom >= 1U << 31;
            else
                top += 1 << (shift - 33); /* no carry out: the product is below 2**62 */
            bottom = (u32)(top >> (shift - 32));
            top >>= 31;
        }
    }
    __asm__("add.l %2,%0\n\taddx.l %3,%1" : "+d"(*low), "+d"(*high) : "d"(bottom), "d"(top) : "cc");
}

/* extract into a word by any shift */
static i32 word_by(i64 exact, int shift) { return (i32)extract(exact, shift, WORD_MIN, WORD_MAX); }
static i64 wide(i64 exact, int shift) { return extract(exact, shift, -WIDE_LIMIT, WIDE_LIMIT); }

static i32 min_raw, max_raw;
static int fraction_bits;

/* extract into the format's range by any shift */
static i32 format_word(i64 exact, int shift) { return (i32)extract(exact, shift, min_raw, max_raw); }

/* FixedALU.saturate: clipped to the format, an overflow counted */
INLINE i32 saturate(i64 value)
{
    if (value > max_raw) {
        counts[OVERFLOWS]++;
        return max_raw;
    }
    if (value < min_raw) {
        counts[OVERFLOWS]++;
        return min_raw;
    }
    return (i32)value;
}

/* extract_product(a, b, shift, min_raw, max_raw) in 32-bit compares: a rounded result beyond a word is
   beyond the format too (one overflow, as extract's), else the word is clipped to the format */
INLINE i32 format_product_word(i32 a, i32 b, int shift)
{
    i32 top;
    u32 bottom;
    if (shift <= 0 || shift > 62)
        return format_word(product(a, b), shift);
    mul_set(&top, &bottom, a, b);
    if (shift < 32) {
        u32 half = 1U << (shift - 1), zero = 0;
        __asm__("add.l %2,%0\n\taddx.l %3,%1" : "+d"(bottom), "+d"(top) : "di"(half), "d"(zero) : "cc");
        if ((u32)top + half >= 2 * half) { /* the rounded result leaves the word */
            counts[OVERFLOWS]++;
            return top < 0 ? min_raw : max_raw;
        }
        return saturate((i32)((bottom >> shift) | ((u32)top << (32 - shift))));
    }
    if (shift == 32)
        top += bottom >= 1U << 31;
    else
        top += 1 << (shift - 33); /* no carry out: the product is below 2**62 */
    return saturate(top >> (shift - 32));
}

INLINE i32 add_words(i64 a, i64 b, i64 low, i64 high)
{
    i64 result = a + b;
    counts[ADDS]++;
    if (result > high) {
        counts[OVERFLOWS]++;
        return (i32)high;
    }
    if (result < low) {
        counts[OVERFLOWS]++;
        return (i32)low;
    }
    return (i32)result;
}

INLINE i32 add_format(i32 a, i32 b) { return add_words(a, b, min_raw, max_raw); }

/* floor((numerator + 2**32 high) / divisor) and the remainder: one 64/32 DIVU.L (the quotient fits 32 bits) */
INLINE u32 divide(u32 high, u32 low, u32 divisor, u32 *remainder)
{
    __asm__("divu.l %3,%1:%0" : "=d"(low), "=d"(high) : "0"(low), "d"(divisor), "1"(high));
    *remainder = high;
    return low;
}

/* FixedALU.reciprocal: 1/d ~ w 2**exponent, w = 2**59 / (d shifted to [2**29, 2**30)) rounded */
static i32 reciprocal(i32 d, i32 *exponent)
{
    int length;
    u32 normal, quotient, remainder;
    counts[DIVIDES]++;
    if (d <= 0) {
        counts[ZERO_DIVIDES]++;
        counts[OVERFLOWS]++;
        d = 1 << 29;
    }
    length = bit_length((u32)d);
    normal = length == 31 ? ((u32)d + 1) >> 1 : (u32)d << (30 - length);
    quotient = divide(1U << 27, 0, normal, &remainder);
    *exponent = -29 - length;
    return (i32)(quotient + (remainder >= normal - remainder));
}

/* FixedALU.newton_quotient with LINE_BITS fraction bits: numerator / denominator (> 0), clamped to a word */
static i32 newton_quotient(i64 numerator, i64 denominator)
{
    int drop = bit_length64((u64)denominator) - 30;
    u64 magnitude;
    u32 quotient = WORD_MAX, remainder;
    if (drop > 0) {
        denominator >>= drop;
        numerator >>= drop;
    }
    magnitude = (u64)(numerator < 0 ? -numerator : numerator);
    if (magnitude < (1ULL << (62 - LINE_BITS))) {
        u64 scaled = magnitude << LINE_BITS;
        u32 divisor = (u32)denominator;
        if ((u32)(scaled >> 32) < divisor) {
            u64 rounded;
            quotient = divide((u32)(scaled >> 32), (u32)scaled, divisor, &remainder);
            rounded = (u64)quotient + (remainder >= divisor - remainder);
            quotient = rounded > WORD_MAX ? WORD_MAX : (u32)rounded;
        }
    }
    return numerator < 0 ? -(i32)quotient : (i32)quotient;
}

static int probe_failed(u32 overflows_before)
{
    u32 extra = counts[OVERFLOWS] - overflows_before;
    if (extra) {
        counts[OVERFLOWS] = overflows_before;
        counts[PROBE_OVERFLOWS] += extra;
    }
    return extra > 0;
}

/* --- recursion.py ------------------------------------------------------------------------------- */

struct grasp {
    int n, size, pairs;
    int mu_bits, adjugate_bits, projector_bits, metric_bits, grasp_bits, shift_bits;
    i32 mu[MAX_CONTACTS], weight_gradient[MAX_CONTACTS][3], adjugate_forms[MAX_CONTACTS][3][3];
    i32 projector_diagonal[MAX_SIZE], metric[MAX_SIZE], wrench[6], step_margin;
    const i32 *projector_upper, *grasp_matrix, *shift;
};

static struct grasp g;

/* per contact: the normalised point and line (kernels.py's scratch rows) */
static int length_[MAX_CONTACTS];
static i32 vh[MAX_CONTACTS][3], kv[MAX_CONTACTS][3], dh[MAX_CONTACTS][3], kd[MAX_CONTACTS][3];
static i32 q0_[MAX_CONTACTS], d0_[MAX_CONTACTS], n0_[MAX_CONTACTS], weight0[MAX_CONTACTS], exponent0[MAX_CONTACTS];
static i32 q1_[MAX_CONTACTS], q2_[MAX_CONTACTS], n1_[MAX_CONTACTS], n2_[MAX_CONTACTS], d1_[MAX_CONTACTS],
    first_[MAX_CONTACTS];
static i32 probe_a[MAX_CONTACTS], probe_q[MAX_CONTACTS], probe_dq[MAX_CONTACTS], probe_n[MAX_CONTACTS],
    probe_dn[MAX_CONTACTS], probe_d[MAX_CONTACTS], probe_weight[MAX_CONTACTS], probe_exponent[MAX_CONTACTS];
static i32 gradient_[MAX_CONTACTS][3], direction_[MAX_CONTACTS][3];
static i64 whole[MAX_CONTACTS][3];
static i32 kept[MAX_CONTACTS][3], moved[MAX_CONTACTS][3];

/* a = mu c1 rounded down, saturated to the format */
INLINE i32 floor_a(i32 mu, i32 force) { return saturate(product(mu, force) >> g.mu_bits); }

/* contact i's force strictly inside its cone by more than margin (a word, >= 0): exact, uncounted but a's overflow */
INLINE int contact_passes_cone(const i32 *force, int i, i32 margin)
{
    i64 reduced = (i64)floor_a(g.mu[i], force[0]) - margin;
    i64 radial = product(force[1], force[1]) + product(force[2], force[2]);
    return reduced > 0 && product((i32)reduced, (i32)reduced) > radial;
}

/* every contact strictly inside its cone by more than margin (a word, >= 0): exact */
int inside(const i32 (*forces)[3], i32 margin)
{
    int i, result = 1;
    for (i = 0; i < g.n; i++)
        if (!contact_passes_cone(forces[i], i, margin))
            result = 0;
    counts[MULTIPLIES] += 4 * g.n;
    counts[ADDS] += 3 * g.n;
    return result;
}

/* K_i v into out: each row's three MULS.L read the form's words in order, (An)+ */
INLINE void times_forms(int i, const i32 *v, i32 *out)
{
    const i32 *form = &g.adjugate_forms[i][0][0];
    i32 v0 = v[0], v1 = v[1], v2 = v[2];
    int r;
    for (r = 0; r < 3; r++) {
        i32 high, scratch_high;
        u32 low, scratch_low;
        __asm__("move.l %[v0],%[l]\n\tmuls.l (%[f])+,%[h]:%[l]\n\t"
                "move.l %[v1],%[sl]\n\tmuls.l (%[f])+,%[sh]:%[sl]\n\t"
                "add.l %[sl],%[l]\n\taddx.l %[sh],%[h]\n\t"
                "move.l %[v2],%[sl]\n\tmuls.l (%[f])+,%[sh]:%[sl]\n\t"
                "add.l %[sl],%[l]\n\taddx.l %[sh],%[h]"
                : [f] "+a"(form), [h] "=&d"(high), [l] "=&d"(low), [sh] "=&d"(scratch_high), [sl] "=&d"(scratch_low)
                : [v0] "d"(v0), [v1] "d"(v1), [v2] "d"(v2), "m"(*(const i32 (*)[3])form) : "cc");
        out[r] = round_word(high, low, LINE_BITS);
    }
}

/* a . b of two 3-vectors of words, rounded by shift */
INLINE i32 dot3(const i32 *a, const i32 *b, int shift)
{
    i32 high;
    u32 low;
    mul_set(&high, &low, a[0], b[0]);
    mul_add(&high, &low, a[1], b[1]);
    mul_add(&high, &low, a[2], b[2]);
    return round_word(high, low, shift);
}

/* a' J b (J = diag(1, -1, -1)) rounded by shift */
INLINE i32 radial3(const i32 *a, const i32 *b, int shift)
{
    i32 high;
    u32 low;
    mul_set(&high, &low, a[0], b[0]);
    mul_sub(&high, &low, a[1], b[1]);
    mul_sub(&high, &low, a[2], b[2]);
    return round_word(high, low, shift);
}

/* Phi's force gradient into gradient_ and the per-contact point; 0 when some a <= 0 */
PHASE int gradient(const i32 (*forces)[3])
{
    int i, r;
    for (i = 0; i < g.n; i++)
        vh[i][0] = floor_a(g.mu[i], forces[i][0]);
    counts[MULTIPLIES] += g.n;
    for (i = 0; i < g.n; i++)
        if (vh[i][0] <= 0) {
            counts[ZERO_DIVIDES]++;
            counts[OVERFLOWS]++;
            return 0;
        }
    for (i = 0; i < g.n; i++) {
        int length = bit_length((u32)vh[i][0]), shift;
        i32 a, x, y, aa, ax, ay, q0, d0, n0, weight, exponent, h0, h1, h2, weight_square, high;
        u32 low;
        length_[i] = length;
        vh[i][0] = shift_word(vh[i][0], length - LINE_BITS);
        vh[i][1] = shift_word(forces[i][1], length - LINE_BITS);
        vh[i][2] = shift_word(forces[i][2], length - LINE_BITS);
        a = vh[i][0], x = vh[i][1], y = vh[i][2];
        mul_set(&high, &low, a, a);
        aa = round_word(high, low, LINE_BITS);
        mul_sub(&high, &low, x, x);
        mul_sub(&high, &low, y, y);
        q0 = round_word(high, low, LINE_BITS);
        ax = mul_word(a, x, LINE_BITS);
        ay = mul_word(a, y, LINE_BITS);
        d0 = mul_word(a, q0, LINE_BITS);
        q0_[i] = q0;
        d0_[i] = d0;
        times_forms(i, vh[i], kv[i]);
        n0 = dot3(vh[i], kv[i], LINE_BITS);
        n0_[i] = n0;
        weight = reciprocal(d0, &exponent);
        weight0[i] = weight;
        exponent0[i] = exponent;
        mul_set(&high, &low, d0, kv[i][0]);
        double_sum(&high, &low);
        mul_sub(&high, &low, n0, q0 + 2 * aa);
        h0 = round_word(high, low, LINE_BITS);
        mul_set(&high, &low, d0, kv[i][1]);
        mul_add(&high, &low, n0, ax);
        h1 = round_word(high, low, LINE_BITS - 1);
        mul_set(&high, &low, d0, kv[i][2]);
        mul_add(&high, &low, n0, ay);
        h2 = round_word(high, low, LINE_BITS - 1);
        h0 = mul_word(h0, g.mu[i], g.mu_bits);
        /* 1/D^2 = w^2 2**(2e + 56) (w^2 rounded to 2**30 of its value), 1/sigma^2 = 2**(2F - 2L): one rounding */
        shift = g.adjugate_bits - 2 * exponent - 3 * fraction_bits + 2 * length - 86;
        weight_square = mul_word(weight, weight, 30);
        gradient_[i][0] = format_product_word(h0, weight_square, shift);
        gradient_[i][1] = format_product_word(h1, weight_square, shift);
        gradient_[i][2] = format_product_word(h2, weight_square, shift);
    }
    counts[MULTIPLIES] += (9 + GRADIENT_MULTIPLIES) * g.n;
    counts[ADDS] += (6 + GRADIENT_ADDS) * g.n;
    for (i = 0; i < g.n; i++)
        #pragma GCC unroll 3
        for (r = 0; r < 3; r++)
            gradient_[i][r] = add_format(g.weight_gradient[i][r], gradient_[i][r]);
    return 1;
}

/* a + b of words, saturating (an overflow counted): ADD.L and the V flag; the caller counts the add */
INLINE i32 add_word(i32 a, i32 b)
{
    i32 sum = a;
    char overflow;
    __asm__("add.l %2,%0\n\tsvs %1" : "+d"(sum), "=d"(overflow) : "d"(b) : "cc");
    if (overflow) {
        counts[OVERFLOWS]++;
        return a < 0 ? WORD_MIN : WORD_MAX;
    }
    return sum;
}

/* Q-bar g's exact rows (low, high) after their gradient word: one address register walks all three */
static struct { i32 gradient; u32 low; i32 high; } exact[MAX_SIZE];

/* rows i and i + 1 of Q-bar g (exact[i] and exact[i + 1], at row) over the count columns after them, to
   end (&exact[g.size]): the pair (i, i + 1) and the pairs (i, j) and (i + 1, j) one MULS.L each, from the
   upper triangle's rows at ui and uk (uk left at the next row), the sums saturated and counted as add_word's;
   the two rows' sums on register pairs, each column's in memory, which takes both pairs' products in one addition */
INLINE const i32 *row_pair(void *row, const i32 *ui, const i32 *uk, void *end)
{
    u32 p0, p1, li, lk;
    i32 h0, h1, hi, hk;
    const void *gi, *gk;
    __asm__("move.l %[col],-(%%sp)\n\t"
            "movea.l (%[col]),%[gi]\n\t"
            "movea.l 12(%[col]),%[gk]\n\t"
            "move.l 4(%[col]),%[li]\n\t"
            "move.l 8(%[col]),%[hi]\n\t"
            "move.l 16(%[col]),%[lk]\n\t"
            "move.l 20(%[col]),%[hk]\n\t"
            "move.l %[gi],%[p0]\n\t"
            "add.l %[gk],%[p0]\n\t"
            "bvs.s 7f\n"
            "8:\tmuls.l (%[ui])+,%[h0]:%[p0]\n\t"
            "add.l %[p0],%[li]\n\t"
            "addx.l %[h0],%[hi]\n\t"
            "add.l %[p0],%[lk]\n\t"
            "addx.l %[h0],%[hk]\n\t"
            "lea 24(%[col]),%[col]\n\t"
            "cmpa.l %[end],%[col]\n\t"
            "beq.s 4f\n"
            "1:\tmove.l (%[col])+,%[p0]\n\t"
            "move.l %[p0],%[p1]\n\t"
            "add.l %[gi],%[p0]\n\t"
            "bvs.s 5f\n"
            "2:\tadd.l %[gk],%[p1]\n\t"
            "bvs.s 6f\n"
            "3:\tmuls.l (%[ui])+,%[h0]:%[p0]\n\t"
            "muls.l (%[uk])+,%[h1]:%[p1]\n\t"
            "add.l %[p0],%[li]\n\t"
            "addx.l %[h0],%[hi]\n\t"
            "add.l %[p1],%[lk]\n\t"
            "addx.l %[h1],%[hk]\n\t"
            "add.l %[p1],%[p0]\n\t"
            "addx.l %[h1],%[h0]\n\t"
            "add.l %[p0],(%[col])+\n\t"
            "move.l (%[col]),%[p1]\n\t"
            "addx.l %[h0],%[p1]\n\t"
            "move.l %[p1],(%[col])+\n\t"
            "cmpa.l %[end],%[col]\n\t"
            "bne.s 1b\n"
            "4:\tmovea.l (%%sp)+,%[col]\n\t"
            "move.l %[li],4(%[col])\n\t"
            "move.l %[hi],8(%[col])\n\t"
            "move.l %[lk],16(%[col])\n\t"
            "move.l %[hk],20(%[col])\n\t"
            "bra.s 9f\n"
            /* a sum that overflowed: its wrapped sign is the opposite of the true one, which the word takes */
            "7:\taddq.l #1,%[ovf]\n\t"
            "move.l %[p0],%[h0]\n\t"
            "move.l #0x7fffffff,%[p0]\n\t"
            "tst.l %[h0]\n\t"
            "bmi.s 8b\n\t"
            "addq.l #1,%[p0]\n\t"
            "bra.s 8b\n"
            "5:\taddq.l #1,%[ovf]\n\t"
            "move.l #0x7fffffff,%[p0]\n\t"
            "tst.l %[p1]\n\t" /* the column's word, of the true sum's sign */
            "bpl.s 2b\n\t"
            "addq.l #1,%[p0]\n\t"
            "bra.s 2b\n"
            "6:\taddq.l #1,%[ovf]\n\t"
            "move.l %[p1],%[h1]\n\t"
            "move.l #0x7fffffff,%[p1]\n\t"
            "tst.l %[h1]\n\t"
            "bmi.s 3b\n\t"
            "addq.l #1,%[p1]\n\t"
            "bra.s 3b\n"
            "9:"
            : [col] "+a"(row), [ui] "+a"(ui), [uk] "+a"(uk), [gi] "=&a"(gi), [gk] "=&a"(gk), [p0] "=&d"(p0),
              [p1] "=&d"(p1), [h0] "=&d"(h0), [h1] "=&d"(h1), [li] "=&d"(li), [hi] "=&d"(hi), [lk] "=&d"(lk),
              [hk] "=&d"(hk), [ovf] "+m"(counts[OVERFLOWS])
            : [end] "a"(end)
            : "cc", "memory");
    return uk;
}

/* -Q-bar g as block-floating words into direction_, the symmetric projector's pairs once each, two rows
   at a time; returns 0 when it is zero, else 1 with its exponent */
PHASE int direction(i32 *exponent)
{
    const i32 *flat = &gradient_[0][0], *upper = g.projector_upper;
    i32 *out = &direction_[0][0];
    int i, drop;
    u64 bits = 0;
    for (i = 0; i < g.size; i++) {
        exact[i].gradient = flat[i];
        mul_set(&exact[i].high, &exact[i].low, g.projector_diagonal[i], flat[i]);
    }
    for (i = 0; i + 1 < g.size; i += 2) /* row i's upper entries, then row i + 1's */
        upper = row_pair(&exact[i], upper, upper + g.size - 1 - i, &exact[g.size]);
    counts[MULTIPLIES] += g.size + g.pairs;
    counts[ADDS] += 3 * g.pairs; /* the pair's sum and the two rows' */
    for (i = 0; i < g.size; i++) { /* the largest magnitude's bit length is that of their OR */
        i64 value = as_i64(exact[i].high, exact[i].low);
        bits |= (u64)(value < 0 ? -value : value);
    }
    if (bits == 0)
        return 0;
    drop = bit_length64(bits) - 30;
    for (i = 0; i < g.size; i++) {
        i64 negated = -as_i64(exact[i].high, exact[i].low);
        out[i] = drop > 0 && drop < 32 ? round_word((i32)(negated >> 32), (u32)negated, drop) : word_by(negated, drop);
    }
    *exponent = drop - g.projector_bits - fraction_bits;
    return 1;
}

/* -d' M d exact over the rounded squares; its exponent into *exponent */
PHASE i64 slope(i32 direction_exponent, int *exponent)
{
    const i32 *flat = &direction_[0][0];
    i32 high = 0;
    u32 low = 0;
    int j;
    for (j = 0; j < g.size; j++)
        mul_sub(&high, &low, g.metric[j], mul_word(flat[j], flat[j], 30));
    counts[MULTIPLIES] += 2 * g.size;
    counts[ADDS] += g.size;
    *exponent = 30 - g.metric_bits + 2 * direction_exponent;
    return as_i64(high, low);
}

/* the line's coefficients; returns the step exponent E */
PHASE int line(void)
{
    int i, r, step_exponent = -(1 << 30);
    for (i = 0; i < g.n; i++) {
        u32 largest = 0;
        dh[i][0] = mul_word(g.mu[i], direction_[i][0], g.mu_bits);
        dh[i][1] = direction_[i][1];
        dh[i][2] = direction_[i][2];
        for (r = 0; r < 3; r++) {
            u32 magnitude = (u32)(dh[i][r] < 0 ? -dh[i][r] : dh[i][r]);
            if (magnitude > largest)
                largest = magnitude;
        }
        if (largest > 0 && bit_length(largest) - length_[i] > step_exponent)
            step_exponent = bit_length(largest) - length_[i];
    }
    for (i = 0; i < g.n; i++) {
        int shift = length_[i] + step_exponent - 27;
        #pragma GCC unroll 3
        for (r = 0; r < 3; r++)
            dh[i][r] = shift_word(dh[i][r], shift);
    }
    for (i = 0; i < g.n; i++) {
        q1_[i] = radial3(vh[i], dh[i], LINE_BITS - 1);
        q2_[i] = radial3(dh[i], dh[i], LINE_BITS);
        n1_[i] = dot3(dh[i], kv[i], LINE_BITS - 1);
        times_forms(i, dh[i], kd[i]);
        n2_[i] = dot3(dh[i], kd[i], LINE_BITS);
    }
    counts[MULTIPLIES] += (9 + LINE_MULTIPLIES) * g.n;
    counts[ADDS] += (6 + LINE_ADDS) * g.n;
    return step_exponent;
}

/* the slope sum over contacts of T'/sigma in the common format, from the probe_ rows and d, w, e; D' and A
   per contact into d1_ and first_ for curvature_terms */
PHASE i64 slope_terms(const i32 *d_row, const i32 *weight_row, const i32 *exponent_row, int term_shift)
{
    i32 sum_high = 0;
    u32 sum_low = 0;
    int i;
    for (i = 0; i < g.n; i++) {
        i32 d = d_row[i], weight = weight_row[i], d1, first, high;
        u32 low;
        mul_set(&high, &low, dh[i][0], probe_q[i]);
        mul_add(&high, &low, probe_a[i], probe_dq[i]);
        d1 = round_word(high, low, LINE_BITS);
        mul_set(&high, &low, probe_dn[i], d);
        mul_sub(&high, &low, probe_n[i], d1);
        first = round_word(high, low, LINE_BITS);
        d1_[i] = d1;
        first_[i] = first;
        add_wide_product(&sum_high, &sum_low, mul_word(first, weight, 30), weight,
                         term_shift + length_[i] - 86 - 2 * exponent_row[i]);
    }
    counts[MULTIPLIES] += SLOPE_TERMS_MULTIPLIES * g.n;
    counts[ADDS] += SLOPE_TERMS_ADDS * g.n;
    return as_i64(sum_high, sum_low);
}

/* the curvature sum over contacts of T''/sigma, after slope_terms at the same beta */
PHASE i64 curvature_terms(const i32 *d_row, const i32 *weight_row, const i32 *exponent_row, int term_shift)
{
    i32 sum_high = 0;
    u32 sum_low = 0;
    int i;
    for (i = 0; i < g.n; i++) {
        i32 a = probe_a[i], n = probe_n[i], d = d_row[i], weight = weight_row[i], d1 = d1_[i], d2, inner, second;
        i32 high, twice_high;
        u32 low, twice_low;
        mul_set(&high, &low, dh[i][0], probe_dq[i]);
        mul_add(&high, &low, a, q2_[i]);
        d2 = round_word(high, low, LINE_BITS - 1);
        mul_set(&high, &low, n2_[i], d);
        double_sum(&high, &low);
        mul_sub(&high, &low, n, d2);
        inner = round_word(high, low, LINE_BITS);
        mul_set(&twice_high, &twice_low, d1, first_[i]);
        double_sum(&twice_high, &twice_low);
        mul_set(&high, &low, inner, d);
        __asm__("sub.l %2,%0\n\tsubx.l %3,%1" : "+d"(low), "+d"(high) : "d"(twice_low), "d"(twice_high) : "cc");
        second = round_word(high, low, LINE_BITS);
        add_wide_product(&sum_high, &sum_low, mul_word(mul_word(second, weight, 30), weight, 30), weight,
                         term_shift + length_[i] - 144 - 3 * exponent_row[i]);
    }
    counts[MULTIPLIES] += (TERMS_MULTIPLIES - SLOPE_TERMS_MULTIPLIES) * g.n;
    counts[ADDS] += (TERMS_ADDS - SLOPE_TERMS_ADDS) * g.n;
    return as_i64(sum_high, sum_low);
}

/* (value << LINE_BITS) + beta b, and that with 2 beta b, each rounded by LINE_BITS */
INLINE i32 along(i32 value, i32 beta, i32 b)
{
    i32 high;
    u32 low;
    mul_set(&high, &low, beta, b);
    add_lifted(&high, &low, value);
    return round_word(high, low, LINE_BITS);
}

/* slope_terms at beta > 0; 0 outside the cones */
PHASE int probe(i32 beta, int term_shift, i64 *first)
{
    int i, outside = 0;
    for (i = 0; i < g.n; i++) {
        i32 curve_high, high;
        u32 curve_low, low;
        probe_a[i] = along(vh[i][0], beta, dh[i][0]);
        mul_set(&curve_high, &curve_low, beta, q2_[i]);
        high = curve_high;
        low = curve_low;
        add_lifted(&high, &low, q1_[i]);
        probe_q[i] = along(q0_[i], beta, round_word(high, low, LINE_BITS));
        double_sum(&curve_high, &curve_low);
        add_lifted(&curve_high, &curve_low, q1_[i]);
        probe_dq[i] = round_word(curve_high, curve_low, LINE_BITS);
        mul_set(&curve_high, &curve_low, beta, n2_[i]);
        high = curve_high;
        low = curve_low;
        add_lifted(&high, &low, n1_[i]);
        probe_n[i] = along(n0_[i], beta, round_word(high, low, LINE_BITS));
        double_sum(&curve_high, &curve_low);
        add_lifted(&curve_high, &curve_low, n1_[i]);
        probe_dn[i] = round_word(curve_high, curve_low, LINE_BITS);
        if (probe_a[i] <= 0 || probe_q[i] <= 0)
            outside = 1;
    }
    counts[MULTIPLIES] += 5 * g.n;
    counts[ADDS] += 8 * g.n;
    if (outside)
        return 0;
    for (i = 0; i < g.n; i++) {
        probe_d[i] = mul_word(probe_a[i], probe_q[i], LINE_BITS);
        if (probe_d[i] <= 0)
            outside = 1;
    }
    if (outside)
        return 0;
    counts[MULTIPLIES] += g.n;
    for (i = 0; i < g.n; i++)
        probe_weight[i] = reciprocal(probe_d[i], &probe_exponent[i]);
    *first = slope_terms(probe_d, probe_weight, probe_exponent, term_shift);
    return 1;
}

/* add_words(a, b, min_raw, max_raw) of a word and a whole step: in 32 bits when b fits a word (an ADD.L
   that overflows is beyond the format by the sign of b), else in 64 */
INLINE i32 add_whole(i32 a, i64 b)
{
    i32 low = (i32)b, sum = a;
    char overflow;
    if ((i32)(b >> 32) != low >> 31)
        return add_words(a, b, min_raw, max_raw);
    counts[ADDS]++;
    __asm__("add.l %2,%0\n\tsvs %1" : "+d"(sum), "=d"(overflow) : "d"(low) : "cc");
    if (overflow || sum > max_raw || sum < min_raw) {
        counts[OVERFLOWS]++;
        return (overflow ? low > 0 : sum > max_raw) ? max_raw : min_raw;
    }
    return sum;
}

/* alpha d added to the carry: the whole words into whole, the new carry into kept */
PHASE void advance(i32 beta, int step_exponent, const i32 (*carry)[3])
{
    const i32 *flat = &direction_[0][0], *carry_flat = &carry[0][0];
    i64 *whole_flat = &whole[0][0];
    i32 *kept_flat = &kept[0][0];
    int j, shift = 29 + step_exponent - CARRY_BITS;
    for (j = 0; j < g.size; j++) {
        i32 high = carry_flat[j] >> 31;
        u32 low = (u32)carry_flat[j];
        add_wide_product(&high, &low, beta, flat[j], shift);
        /* the total >> CARRY_BITS, saturated by the add that follows */
        whole_flat[j] = as_i64(high >> CARRY_BITS, (low >> CARRY_BITS) | ((u32)high << (32 - CARRY_BITS)));
        kept_flat[j] = (i32)(low & ((1 << CARRY_BITS) - 1));
    }
    counts[MULTIPLIES] += g.size;
    counts[ADDS] += g.size;
}

/* One step of (17) from strictly feasible, balanced forces and their carry, in place on STEP
   (the iterate stays on CONVERGED and OVERFLOW). */
int step(i32 (*forces)[3], i32 (*carry)[3])
{
    u32 overflows = counts[OVERFLOWS];
    i32 direction_exponent, beta;
    int slope_exponent, step_exponent, common, term_shift, i, j, halving;
    i64 slope0, slope_word, first0, second0, first;
    if (!gradient((const i32 (*)[3])forces))
        return OVERFLOW;
    i = direction(&direction_exponent);
    if (counts[OVERFLOWS] != overflows)
        return OVERFLOW;
    if (!i)
        return CONVERGED;
    slope0 = slope(direction_exponent, &slope_exponent);
    if (slope0 >= 0)
        return CONVERGED;
    step_exponent = line();
    if (counts[OVERFLOWS] != overflows)
        return OVERFLOW;
    common = 31 - bit_length64((u64)-slope0);
    slope_word = wide(slope0, -common);
    term_shift = g.adjugate_bits - fraction_bits
                 - (common - slope_exponent + 1 + step_exponent + direction_exponent + fraction_bits);
    for (i = 0; i < g.n; i++) {
        probe_a[i] = vh[i][0];
        probe_q[i] = q0_[i];
        probe_dq[i] = q1_[i];
        probe_n[i] = n0_[i];
        probe_dn[i] = n1_[i];
    }
    first0 = slope_terms(d0_, weight0, exponent0, term_shift);
    second0 = curvature_terms(d0_, weight0, exponent0, term_shift);
    if (probe_failed(overflows)) /* terms 2**26 past the slope at 0: Newton's step is below beta's word */
        return CONVERGED;
    if (second0 <= 0) {
        beta = BETA_CAP;
    } else {
        beta = -newton_quotient(slope_word, second0);
        if (beta > BETA_CAP)
            beta = BETA_CAP;
    }
    if (beta > 0) { /* one probe: Newton's point kept short of the minimum, else one Newton step back */
        u32 before = counts[OVERFLOWS];
        int ok = probe(beta, term_shift, &first);
        if (probe_failed(before) || !ok) {
            beta >>= 1;
        } else if (slope_word + first - first0 > 0) {
            i64 second = curvature_terms(probe_d, probe_weight, probe_exponent, term_shift);
            if (probe_failed(before)) {
                beta >>= 1;
            } else if (second > 0) {
                i32 change = newton_quotient(slope_word + first - first0, second);
                i64 next = (i64)beta - change;
                beta = next < beta >> 2 ? beta >> 2 : (i32)next;
            }
        }
    }
    for (halving = 0; halving < MAX_HALVINGS; halving++) { /* the exact cone test */
        int vanishes = 1;
        u32 before = counts[OVERFLOWS];
        if (beta <= 0)
            break;
        advance(beta, step_exponent, (const i32 (*)[3])carry);
        for (j = 0; j < g.size; j++)
            if ((&whole[0][0])[j] != 0 || (&kept[0][0])[j] != (&carry[0][0])[j])
                vanishes = 0;
        if (vanishes)
            break; /* the step vanishes even below the word */
        for (j = 0; j < g.size; j++)
            (&moved[0][0])[j] = add_whole((&forces[0][0])[j], (&whole[0][0])[j]);
        if (probe_failed(before)) { /* the trial point leaves the format: too far out */
            beta >>= 1;
            continue;
        }
        if (inside((const i32 (*)[3])moved, g.step_margin)) {
            for (j = 0; j < g.size; j++) {
                (&forces[0][0])[j] = (&moved[0][0])[j];
                (&carry[0][0])[j] = (&kept[0][0])[j];
            }
            return STEP;
        }
        beta >>= 1;
    }
    if (counts[OVERFLOWS] != overflows)
        return OVERFLOW;
    return CONVERGED;
}

/* --- wire.py ------------------------------------------------------------------------------------ */

/* numerator / denominator to nearest, halves away from zero (denominator > 0) */
static i64 rounded_quotient(i64 numerator, i64 denominator)
{
    u64 n = (u64)(numerator < 0 ? -numerator : numerator), s = (u64)denominator, magnitude;
    u32 high = (u32)(n >> 32), remainder;
    if (s <= 0xffffffffULL && high < (u32)s) {
        u32 quotient = divide(high, (u32)n, (u32)s, &remainder), rounded;
        rounded = quotient + (remainder >= (u32)s - remainder);
        magnitude = as_u64(rounded < quotient, rounded); /* the round-up's carry in the high word */
    } else {
        magnitude = (2 * n + s) / (2 * s);
    }
    return numerator < 0 ? -(i64)magnitude : (i64)magnitude;
}

/* --- the tick ----------------------------------------------------------------------------------- */

static volatile i32 *const header = (volatile i32 *)IO_BASE;

static const i32 *array_at(int field) { return (const i32 *)(IO_BASE + (u32)header[field]); }
static i32 *mutable_array_at(int field) { return (i32 *)(IO_BASE + (u32)header[field]); }

static void load_words(int field, i32 *out, int size)
{
    const i32 *words = array_at(field);
    int j;
    for (j = 0; j < size; j++)
        out[j] = words[j];
}

static i32 wire_multiplier[3];
static i64 wire_divisor[3];
/* log2 of wire_divisor when it is a power of two (a numerator of 1: the rounding is a shift), else -1 */
static int wire_shift[3];

#include "stages.c"

/* Start-up, and after every change of grasp: the grasp's constants from the header and its arrays. */
void start(void)
{
    int j;
    g.n = header[H_N];
    g.size = 3 * g.n;
    g.pairs = g.size * (g.size - 1) / 2;
    fraction_bits = header[H_FRACTION_BITS];
    min_raw = header[H_MIN_RAW];
    max_raw = header[H_MAX_RAW];
    g.mu_bits = header[H_MU_BITS];
    g.adjugate_bits = header[H_ADJUGATE_BITS];
    g.projector_bits = header[H_PROJECTOR_BITS];
    g.metric_bits = header[H_METRIC_BITS];
    g.grasp_bits = header[H_GRASP_BITS];
    g.shift_bits = header[H_SHIFT_BITS];
    load_words(H_MU, g.mu, g.n);
    load_words(H_WEIGHT_GRADIENT, &g.weight_gradient[0][0], g.size);
    load_words(H_ADJUGATE_FORMS, &g.adjugate_forms[0][0][0], 9 * g.n);
    load_words(H_PROJECTOR_DIAGONAL, g.projector_diagonal, g.size);
    load_words(H_METRIC, g.metric, g.size);
    g.projector_upper = array_at(H_PROJECTOR_UPPER);
    g.grasp_matrix = array_at(H_GRASP_MATRIX);
    g.shift = array_at(H_SHIFT);
    for (j = 0; j < 3; j++) { /* a setpoint's wire integer: word * denominator / (numerator 2**F) */
        wire_multiplier[j] = array_at(H_SETPOINT_DENOMINATORS)[j];
        wire_divisor[j] = (i64)array_at(H_SETPOINT_NUMERATORS)[j] << fraction_bits;
        wire_shift[j] = array_at(H_SETPOINT_NUMERATORS)[j] == 1 && fraction_bits > 0 && fraction_bits < 32
                        && wire_multiplier[j] > 0 && wire_multiplier[j] <= (1LL << fraction_bits) ? (int)fraction_bits : -1;
    }
    start_stages();
}

/* The tick: K steps of (17) on the iterate and its carry where the controller wrote them (no copies),
   then the wire integers, their check and the counters out. */
void tick(void)
{
    i32 (*forces)[3] = (i32 (*)[3])mutable_array_at(H_FORCES), (*carry)[3] = (i32 (*)[3])mutable_array_at(H_CARRY);
    i32 *counts_out = mutable_array_at(H_COUNTS);
    int iterations = header[H_ITERATIONS], done = 0, status = CONVERGED, overflow_steps = 0, j;
    for (j = 0; j < COUNTERS; j++)
        counts[j] = 0;
    load_words(H_WRENCH, g.wrench, 6);
    g.step_margin = header[H_STEP_MARGIN];
    for (; done < iterations; done++) {
        status = step(forces, carry);
        overflow_steps += status == OVERFLOW;
    }
    setpoints_out(&forces[0][0]);
    for (j = 0; j < COUNTERS; j++)
        counts_out[j] = (i32)counts[j];
    header[H_DONE] = done;
    header[H_STATUS] = status;
    header[H_OVERFLOW_STEPS] = overflow_steps;
}
