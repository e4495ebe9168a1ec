/* The tick's stages after (17) on the 68040: the retarget to a new wrench, the squeeze, the setpoints' wire integers and their check. */
/*
 * #included by tick.c after its ALU, rebalance(), inside(), header access
 * and wire divisors: controller/arithmetic.py's FixedIterate.retarget and
 * FixedIterate.squeezed operation for operation (the same words and
 * counters), and controller/fixedpoint/check.py's IntegerSetpointCheck.codes,
 * which counts nothing (it is not an ALU operation of the reference). Entry
 * points: retarget() and squeeze(); tick() ends with setpoints_out() too, so
 * every call leaves the wire integers of its words and their check codes.
 *
 * Words are i32 (tick.c's); every sum here is exact in 64 bits, so nothing is
 * handed back to the host: a product of two words is below 2**62 in
 * magnitude, rebalance() keeps its sums in 64 bits by its constants' guard
 * bits, and the one product of a factor beyond a word (the squeeze past the
 * margin, up to 2 (2**31 - 1) grid steps) is summed from two word products
 * (see past_margin_product()).
 */

#define CHECK_MU_BITS 24
#define CHECK_MARGIN_BITS 6

/* a contact's failed tests, as check.py's */
enum check_code { CONE = 1, NORMAL = 2, TANGENTIAL = 4 };
/* retarget()'s outcome, as controller/m68k/iterate.py reads it */
enum refusal { TAKEN, NO_INTERNAL_FORCE, SATURATED, NO_SQUEEZE };

/* squeeze.py's constants */
#define DIRECTION_BITS 29
#define DISCRIMINANT_BITS 30
#define DIVISOR_BITS 31
#define CENTRE_MULTIPLIES 4
#define CENTRE_ADDS 3
#define ROOT_MULTIPLIES 5
#define ROOT_ADDS 4
#define ROOT_DIVIDES 2
#define SQUEEZE_LIMIT (1 << 30)
/* closed_form_squeeze()'s outcomes besides a squeeze (grid steps > 0) */
enum { NONE_FITS = 0, SQUEEZE_SATURATED = -1, SEARCH = -2 };

static struct stages {
    i32 internal[MAX_SIZE]; /* the internal force W e = 0 in words (has_internal) */
    int has_internal;
    i32 margin; /* the iterate's cone margin, a raw word */
    const i32 *check_mu; /* check.py's constants */
    i32 check_margin, max_normal, max_tangential, min_tangential;
    /* SqueezeRoots: per contact e's shifted words (B = mu e1, e_t), a2 = B^2 - |e_t|^2 and the shift */
    i32 direction[MAX_CONTACTS][3];
    i64 a2[MAX_CONTACTS];
    int direction_shift[MAX_CONTACTS];
    int roots_available;
    i32 limit; /* the largest squeeze: the search's last doubling */
} s;

static i32 iterate_words[MAX_CONTACTS][3], moved_words[MAX_CONTACTS][3], trial_words[MAX_CONTACTS][3];

/* value / 2**shift rounded down, a left shift for shift < 0 (a right shift of 63 or more: the sign) */
INLINE i64 shifted(i64 value, int shift)
{
    if (shift < 0)
        return (i64)((u64)value << -shift);
    return shift > 62 ? -(value < 0) : value >> shift;
}

INLINE u64 magnitude(i64 value) { return value < 0 ? -(u64)value : (u64)value; }

/* SqueezeRoots.__init__: e's shifted words per contact, and whether every contact has its closed form */
static void start_roots(void)
{
    int i;
    s.roots_available = s.has_internal;
    for (i = 0; i < g.n && s.has_internal; i++) {
        const i32 *e = &s.internal[3 * i];
        i64 rate = product(g.mu[i], e[0]), largest = rate >> g.mu_bits, b;
        int shift;
        if ((i64)magnitude(e[1]) > largest)
            largest = (i64)magnitude(e[1]);
        if ((i64)magnitude(e[2]) > largest)
            largest = (i64)magnitude(e[2]);
        shift = bit_length64((u64)largest) - DIRECTION_BITS;
        b = shifted(rate, g.mu_bits + shift);
        s.direction[i][0] = (i32)b;
        s.direction[i][1] = (i32)shifted(e[1], shift);
        s.direction[i][2] = (i32)shifted(e[2], shift);
        s.direction_shift[i] = shift;
        s.a2[i] = product(s.direction[i][0], s.direction[i][0]) - product(s.direction[i][1], s.direction[i][1])
                  - product(s.direction[i][2], s.direction[i][2]);
        if (b <= 0 || s.a2[i] <= 0)
            s.roots_available = 0;
    }
    s.limit = 1 << (bit_length((u32)max_raw) - 1);
    if (s.limit > SQUEEZE_LIMIT)
        s.limit = SQUEEZE_LIMIT;
}

/* start(): the stages' constants */
static void start_stages(void)
{
    load_words(H_INTERNAL, s.internal, g.size);
    s.has_internal = header[H_HAS_INTERNAL];
    s.margin = header[H_RETARGET_MARGIN];
    s.check_mu = array_at(H_CHECK_MU);
    s.check_margin = header[H_CHECK_MARGIN];
    s.max_normal = header[H_CHECK_MAX_NORMAL];
    s.max_tangential = header[H_CHECK_MAX_TANGENTIAL];
    s.min_tangential = s.max_tangential < 0 ? WORD_MAX : -s.max_tangential;
    start_roots();
}

/* a stage's call begins with its counters at zero and the iterate's words read */
static void begin_stage(void)
{
    int j;
    for (j = 0; j < COUNTERS; j++)
        counts[j] = 0;
    load_words(H_FORCES, &iterate_words[0][0], g.size);
}

static void write_counts(void)
{
    i32 *counts_out = mutable_array_at(H_COUNTS);
    int j;
    for (j = 0; j < COUNTERS; j++)
        counts_out[j] = (i32)counts[j];
}

/* --- alu.py in the forces' format: FixedALU.extract and FixedALU.mul on a register pair ----------- */

/* extract(high:low, shift, min_raw, max_raw) of an exact sum on a register pair: for 0 < shift < 32 the
   rounded sum in 32-bit operations (beyond a word it is beyond the format too: one overflow, as
   extract's), else extract's general case */
INLINE i32 format_sum(i32 high, u32 low, int shift)
{
    u32 half, zero = 0;
    if (shift <= 0 || shift >= 32)
        return format_word(as_i64(high, low), shift);
    half = 1U << (shift - 1);
    __asm__("add.l %2,%0\n\taddx.l %3,%1" : "+d"(low), "+d"(high) : "d"(half), "d"(zero) : "cc");
    if ((u32)high + half >= 2 * half) {
        counts[OVERFLOWS]++;
        return high < 0 ? min_raw : max_raw;
    }
    return saturate((i32)((low >> shift) | ((u32)high << (32 - shift))));
}

/* FixedALU.mul of an exact product high:low (|exact| < 2**63 - 2**30): rounded by the fraction bits
   (halves up), a nonzero product that rounds to 0 counted as an underflow, saturated; in 32-bit
   operations for 0 < fraction_bits < 32 */
static i32 format_product(i32 high, u32 low)
{
    u32 half, zero = 0;
    i64 rounded;
    counts[MULTIPLIES]++;
    if (fraction_bits > 0 && fraction_bits < 32) {
        int nonzero = (high | low) != 0;
        half = 1U << (fraction_bits - 1);
        __asm__("add.l %2,%0\n\taddx.l %3,%1" : "+d"(low), "+d"(high) : "d"(half), "d"(zero) : "cc");
        if ((u32)high + half >= 2 * half) {
            counts[OVERFLOWS]++;
            return high < 0 ? min_raw : max_raw;
        }
        low = (low >> fraction_bits) | ((u32)high << (32 - fraction_bits));
        if (low == 0 && nonzero)
            counts[UNDERFLOWS]++;
        return saturate((i32)low);
    }
    rounded = (as_i64(high, low) + (1LL << (fraction_bits - 1))) >> fraction_bits;
    if (rounded == 0 && (high | low) != 0)
        counts[UNDERFLOWS]++;
    return saturate(rounded);
}

/* format_product of the word product a b */
INLINE i32 format_product_of(i32 a, i32 b)
{
    i32 high;
    u32 low;
    mul_set(&high, &low, a, b);
    return format_product(high, low);
}

/* --- recursion.py: residual and rebalance ------------------------------------------------------- */

static i32 residual_words[6];

/* W c + f_ext into residual_words: each row's sum exact on a register pair */
static void residual(const i32 (*forces)[3])
{
    const i32 *flat = &forces[0][0], *row = g.grasp_matrix;
    int k, j;
    for (k = 0; k < 6; k++, row += g.size) {
        i32 high = 0;
        u32 low = 0;
        for (j = 0; j < g.size; j++)
            mul_add(&high, &low, row[j], flat[j]);
        residual_words[k] = add_format(format_sum(high, low, g.grasp_bits), g.wrench[k]);
    }
    counts[MULTIPLIES] += 6 * g.size;
    counts[ADDS] += 6 * g.size;
}

/* c + S (W c + f_ext) into out: the least change that restores the balance */
void rebalance(const i32 (*forces)[3], i32 (*out)[3])
{
    const i32 *flat = &forces[0][0], *row = g.shift;
    i32 *out_flat = &out[0][0];
    int j, k;
    residual(forces);
    for (j = 0; j < g.size; j++, row += 6) {
        i32 high = 0;
        u32 low = 0;
        #pragma GCC unroll 6
        for (k = 0; k < 6; k++)
            mul_add(&high, &low, row[k], residual_words[k]);
        out_flat[j] = add_format(flat[j], format_sum(high, low, g.shift_bits));
    }
    counts[MULTIPLIES] += 6 * g.size;
    counts[ADDS] += 5 * g.size;
}

/* --- check.py ----------------------------------------------------------------------------------- */

/* the check code of one contact's wire integers k (normal, tangent 1, tangent 2), mu its rounded-down mu:
   the limits in 32 bits (s.min_tangential is -max_tangential, or WORD_MAX when that is negative), the
   cone's 64-bit sums on register pairs */
static int check_code(const i32 *k, i32 mu)
{
    i32 high, square_high;
    u32 low, square_low;
    int code = (k[0] > s.max_normal ? NORMAL : 0)
               | (k[1] > s.max_tangential || k[1] < s.min_tangential || k[2] > s.max_tangential
                  || k[2] < s.min_tangential ? TANGENTIAL : 0);
    if (code)
        return code;
    /* reduced = (mu k0 >> (CHECK_MU_BITS - CHECK_MARGIN_BITS)) - margin, arithmetic on the pair */
    mul_set(&high, &low, mu, k[0]);
    low = (low >> (CHECK_MU_BITS - CHECK_MARGIN_BITS)) | ((u32)high << (32 - CHECK_MU_BITS + CHECK_MARGIN_BITS));
    high >>= CHECK_MU_BITS - CHECK_MARGIN_BITS;
    __asm__("sub.l %2,%0\n\tsubx.l %3,%1" : "+d"(low), "+d"(high) : "d"((u32)s.check_margin), "d"(s.check_margin >> 31) : "cc");
    if (high < 0)
        return CONE;
    if (high > 0 || low >= 1U << 31)
        return 0;
    /* |k| at most the limits, below 2**24 here: the squares' sum shifted stays below 2**61 */
    mul_set(&square_high, &square_low, k[1], k[1]);
    mul_add(&square_high, &square_low, k[2], k[2]);
    square_high = (i32)(((u32)square_high << (2 * CHECK_MARGIN_BITS)) | (square_low >> (32 - 2 * CHECK_MARGIN_BITS)));
    square_low <<= 2 * CHECK_MARGIN_BITS;
    return (u64)low * low < as_u64((u32)square_high, square_low) ? CONE : 0;
}

/* a word's wire integer: rounded_quotient(word multiplier, wire_divisor[component]); by a power of two
   2**k it is a shift, since to nearest with halves away from zero is floor((n + 2**(k-1) - [n < 0]) / 2**k),
   done on the register pair: start() takes this path only where |n| < 2**31 * multiplier <= 2**(31 + k),
   so the low 32 bits are the result's (as the cast of rounded_quotient's) */
INLINE i32 wire_integer(i32 word, int component)
{
    int shift = wire_shift[component];
    i32 high;
    u32 low, zero = 0;
    if (shift < 0)
        return (i32)rounded_quotient(product(word, wire_multiplier[component]), wire_divisor[component]);
    mul_set(&high, &low, word, wire_multiplier[component]);
    __asm__("add.l %2,%0\n\taddx.l %3,%1"
            : "+d"(low), "+d"(high) : "d"((1U << (shift - 1)) - (high < 0)), "d"(zero) : "cc");
    return (i32)((low >> shift) | ((u32)high << (32 - shift)));
}

/* the wire integers of words (the iterate's layout, wire.py's to_wire) and every contact's check code */
static void setpoints_out(const i32 *words)
{
    i32 *wire = mutable_array_at(H_WIRE), *codes = mutable_array_at(H_VERDICTS);
    int i, j;
    for (i = 0; i < g.n; i++) {
        #pragma GCC unroll 3
        for (j = 0; j < 3; j++)
            wire[3 * i + j] = wire_integer(words[3 * i + j], j);
        codes[i] = check_code(wire + 3 * i, s.check_mu[i]);
    }
}

/* --- arithmetic.py: FixedIterate.retarget ------------------------------------------------------- */

/* moved + steps internal into trial_words: -1 when the ALU saturated since the retarget began, else
   whether the trial is inside the cones by the margin */
static int squeeze_passes(i32 steps)
{
    const i32 *moved = &moved_words[0][0];
    i32 *trial = &trial_words[0][0];
    int j;
    for (j = 0; j < g.size; j++)
        trial[j] = add_format(moved[j], format_product_of(steps, s.internal[j]));
    if (counts[OVERFLOWS])
        return -1;
    return inside((const i32 (*)[3])trial_words, s.margin);
}

/* the least squeeze j >= 1 (grid steps) that passes, by doubling then bisection (smallest_passing);
   0 when none up to max_raw passes, -1 when a trial saturated */
static i32 smallest_squeeze(void)
{
    i64 high = 1, low, middle;
    int passes;
    while ((passes = squeeze_passes((i32)high)) != 1) {
        if (passes < 0)
            return -1;
        high *= 2;
        if (high > max_raw)
            return 0;
    }
    low = high / 2;
    while (high - low > 1) {
        middle = (low + high) / 2;
        passes = squeeze_passes((i32)middle);
        if (passes < 0)
            return -1;
        if (passes)
            high = middle;
        else
            low = middle;
    }
    return (i32)high;
}

/* --- squeeze.py: SqueezeRoots ------------------------------------------------------------------ */

/* floor(sqrt(value)) for value < 2**62: Newton from a power of two above, one 64/32 DIVU.L per step */
static u32 square_root(u64 value)
{
    u32 root, next, remainder;
    if (value == 0)
        return 0;
    root = 1U << ((bit_length64(value) + 1) / 2);
    for (;;) {
        next = (u32)(((u64)root + divide((u32)(value >> 32), (u32)value, root, &remainder)) >> 1);
        if (next >= root)
            return root;
        root = next;
    }
}

/* floor_quotient: floor(numerator 2**shift / denominator), denominator > 0 cut to DIVISOR_BITS bits;
   SQUEEZE_LIMIT + 1 beyond it, 0 at or below 0 */
static i32 floor_quotient(i64 numerator, i64 denominator, int shift)
{
    int cut = bit_length64((u64)denominator) - DIVISOR_BITS;
    u32 quotient, remainder;
    u64 n;
    if (cut > 0) {
        denominator >>= cut;
        shift -= cut;
    }
    if (numerator <= 0)
        return 0;
    if (shift >= 0 && bit_length64((u64)numerator) + shift > 62)
        return SQUEEZE_LIMIT + 1;
    n = (u64)shifted(numerator, -shift);
    if ((n >> 32) >= (u64)denominator)
        return SQUEEZE_LIMIT + 1;
    quotient = divide((u32)(n >> 32), (u32)n, (u32)denominator, &remainder);
    return quotient > SQUEEZE_LIMIT + 1 ? SQUEEZE_LIMIT + 1 : (i32)quotient;
}

/* SqueezeRoots.root: the estimate (1 .. limit) of contact i's least squeeze of moved_words, 1 past the
   larger root of c + 2 b w + a2 w^2 (squeeze.py) */
static i32 squeeze_root(int i)
{
    const i32 *m = moved_words[i], *e = s.direction[i];
    i64 a = product(g.mu[i], m[0]) >> g.mu_bits, c, b, b_cut, discriminant, a2 = s.a2[i];
    int cut_a, cut_c, cut, shift = s.direction_shift[i];
    i32 u, steps;
    u32 root;
    counts[MULTIPLIES] += CENTRE_MULTIPLIES;
    counts[ADDS] += CENTRE_ADDS;
    if (a > max_raw)
        a = max_raw;
    if (a < min_raw)
        a = min_raw;
    u = a - s.margin < WORD_MIN ? WORD_MIN : (i32)(a - s.margin);
    c = product(u, u) - product(m[1], m[1]) - product(m[2], m[2]); /* exact */
    if (u > 0 && c >= 0) /* inside the relaxed cone: b > 0, w* = -c / (b + sqrt D) <= 0 */
        return 1;
    counts[MULTIPLIES] += ROOT_MULTIPLIES;
    counts[ADDS] += ROOT_ADDS;
    counts[DIVIDES] += ROOT_DIVIDES;
    b = product(u, e[0]) - product(m[1], e[1]) - product(m[2], e[2]); /* exact */
    cut_a = bit_length64((u64)a2) - DISCRIMINANT_BITS;
    cut_a = cut_a > 0 ? cut_a : 0;
    cut_c = bit_length64(magnitude(c)) - DISCRIMINANT_BITS;
    cut_c = cut_c > 0 ? cut_c : 0;
    cut = bit_length64(magnitude(b)) - DISCRIMINANT_BITS;
    cut = cut > 0 ? cut : 0;
    if (cut < (cut_a + cut_c + 1) >> 1)
        cut = (cut_a + cut_c + 1) >> 1;
    b_cut = b >> cut;
    discriminant = product((i32)b_cut, (i32)b_cut)
                   - shifted(product((i32)(a2 >> cut_a), (i32)(c >> cut_c)), 2 * cut - cut_a - cut_c);
    root = square_root(discriminant > 0 ? (u64)discriminant : 0); /* sqrt(D) / 2**cut */
    if (b > 0) { /* w* = -c / (b + sqrt D) */
        if (b_cut + root <= 0)
            return 1;
        steps = floor_quotient(-c, b_cut + root, fraction_bits - shift - cut);
    } else { /* w* = (sqrt D - b) / a2 */
        steps = floor_quotient((i64)root - b_cut, a2, fraction_bits - shift + cut);
    }
    steps += 1;
    return steps < 1 ? 1 : steps > s.limit ? s.limit : steps;
}

/* SqueezeRoots.contact_passes: contact i of moved_words squeezed by steps; -1 when the ALU saturated
   since the retarget began */
static int contact_passes(int i, i32 steps)
{
    const i32 *m = moved_words[i];
    i32 trial[3];
    int j, passes;
    for (j = 0; j < 3; j++)
        trial[j] = add_format(m[j], format_product_of(steps, s.internal[3 * i + j]));
    if (counts[OVERFLOWS])
        return -1;
    passes = contact_passes_cone(trial, i, s.margin);
    counts[MULTIPLIES] += 4;
    counts[ADDS] += 3;
    return passes;
}

/* SqueezeRoots.contact_least: s_i from the estimate by galloping then bisection on contact i's exact test;
   0 when it fails at the limit, -1 when a trial saturated */
static i32 contact_least(int i)
{
    i32 start = squeeze_root(i), low, high, gap = 1, middle;
    int passes;
    if ((passes = contact_passes(i, start)) < 0)
        return -1;
    if (passes) {
        low = start - 1;
        high = start;
        while (low >= 1) {
            if ((passes = contact_passes(i, low)) < 0)
                return -1;
            if (!passes)
                break;
            high = low;
            gap *= 2;
            low = high - gap;
        }
        if (low < 0)
            low = 0;
    } else {
        low = start;
        high = start + 1;
        while (high <= s.limit) {
            if ((passes = contact_passes(i, high)) < 0)
                return -1;
            if (passes)
                break;
            low = high;
            gap *= 2;
            high = low + gap; /* below 2**31: low <= 2**30, gap <= 2**30 */
        }
        if (high > s.limit) {
            if (low == s.limit)
                return 0;
            if ((passes = contact_passes(i, s.limit)) <= 0)
                return passes;
            high = s.limit;
        }
    }
    while (high - low > 1) {
        middle = (low + high) / 2;
        if ((passes = contact_passes(i, middle)) < 0)
            return -1;
        if (passes)
            high = middle;
        else
            low = middle;
    }
    return high;
}

/* SqueezeRoots.refuse_if_the_search_saturated: whether the trial's words and a at the power of two at or
   above steps (the search's last doubling) saturate */
static int search_saturated(i32 steps)
{
    const i32 *moved = &moved_words[0][0];
    i32 *trial = &trial_words[0][0], reach = (i32)(1U << bit_length((u32)(steps - 1)));
    int i, j;
    for (j = 0; j < g.size; j++)
        trial[j] = add_format(moved[j], format_product_of(reach, s.internal[j]));
    if (counts[OVERFLOWS])
        return 1;
    for (i = 0; i < g.n; i++)
        floor_a(g.mu[i], trial_words[i][0]);
    counts[MULTIPLIES] += g.n;
    return counts[OVERFLOWS] != 0;
}

/* SqueezeRoots.least: s = max_i s_i checked by the whole test at s, refused where the search was;
   NONE_FITS when some contact fails at the limit, SQUEEZE_SATURATED, or SEARCH when the check fails */
static i32 closed_form_squeeze(void)
{
    i32 steps = 0, least;
    int i, passes;
    for (i = 0; i < g.n; i++) {
        least = contact_least(i);
        if (least < 0)
            return SQUEEZE_SATURATED;
        if (least == 0)
            return squeeze_passes(s.limit) < 0 ? SQUEEZE_SATURATED : NONE_FITS;
        if (least > steps)
            steps = least;
    }
    if ((passes = squeeze_passes(steps)) < 0)
        return SQUEEZE_SATURATED;
    if (!passes)
        return SEARCH;
    if ((steps & (steps - 1)) && search_saturated(steps)) /* not a power of two: the search went further */
        return SQUEEZE_SATURATED;
    return steps;
}

/* _past_margin(steps, one) times a word e, exact: min(2 steps, steps + one) = steps + min(steps, one)
   can leave a word (the search's steps reach 2**30, one = 2**F <= 2**30), so the 64-bit product is the
   sum of two word products: |steps e| < 2**62 and |min(steps, one) e| <= 2**61, and the sum and its
   rounding half stay below 2**63 for any steps of a word */
INLINE i64 past_margin_product(i32 steps, i32 e)
{
    i32 one = 1 << fraction_bits;
    return product(steps, e) + product(steps < one ? steps : one, e);
}

/* the iterate onto the affine set of the wrench whose wire integers are in H_WRENCH_WIRE, or a refusal */
static int retarget_words(void)
{
    const i32 *wire = array_at(H_WRENCH_WIRE), *numerators = array_at(H_WRENCH_NUMERATORS),
              *denominators = array_at(H_WRENCH_DENOMINATORS);
    i32 *moved = &moved_words[0][0], steps;
    int j;
    for (j = 0; j < 6; j++) /* wire.py's to_words (its int64 product wraps as numpy's), then set_wrench's saturation */
        g.wrench[j] = saturate(rounded_quotient((i64)((u64)product(wire[j], numerators[j]) << fraction_bits),
                                                denominators[j]));
    rebalance((const i32 (*)[3])iterate_words, moved_words);
    if (counts[OVERFLOWS])
        return SATURATED;
    if (inside((const i32 (*)[3])moved_words, s.margin))
        return TAKEN;
    if (!s.has_internal)
        return NO_INTERNAL_FORCE;
    steps = s.roots_available ? closed_form_squeeze() : SEARCH;
    if (steps == SEARCH) /* no closed form here, or its check failed */
        steps = smallest_squeeze();
    if (steps <= 0)
        return steps < 0 ? SATURATED : NO_SQUEEZE;
    for (j = 0; j < g.size; j++) {
        i64 exact = past_margin_product(steps, s.internal[j]);
        moved[j] = add_format(moved[j], format_product((i32)(exact >> 32), (u32)exact));
    }
    if (counts[OVERFLOWS])
        return SATURATED;
    header[H_SQUEEZE_STEPS] = steps;
    return TAKEN;
}

/* The retarget: on TAKEN the moved iterate (its carry is zero), its wrench's words, wire integers and
   check codes; the refusal and the counters in every case. */
void retarget(void)
{
    i32 *forces_out = mutable_array_at(H_FORCES), *wrench_out = mutable_array_at(H_WRENCH);
    int refusal, j;
    begin_stage();
    header[H_SQUEEZE_STEPS] = 0;
    refusal = retarget_words();
    if (refusal == TAKEN) {
        for (j = 0; j < g.size; j++)
            forces_out[j] = (&moved_words[0][0])[j];
        for (j = 0; j < 6; j++)
            wrench_out[j] = g.wrench[j];
        setpoints_out(&moved_words[0][0]);
    }
    write_counts();
    header[H_REFUSAL] = refusal;
}

/* --- arithmetic.py: FixedIterate.squeezed ------------------------------------------------------- */

/* The safe grip: the wire integers and check codes of the iterate plus H_SQUEEZE (a word, N) times
   the internal force; the iterate stays. */
void squeeze(void)
{
    i32 amount = header[H_SQUEEZE], *trial = &trial_words[0][0];
    int j;
    begin_stage();
    for (j = 0; j < g.size; j++)
        trial[j] = add_format((&iterate_words[0][0])[j], format_product_of(amount, s.internal[j]));
    setpoints_out(trial);
    write_counts();
}
