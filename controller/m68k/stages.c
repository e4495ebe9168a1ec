/* The tick's stages after (17) on the 68040: the retarget to a new wrench, the squeeze, the setpoints' wire integers and their check. */
/*
 * #included by tick.c after its ALU, rebalance(), inside() and header access:
 * controller/arithmetic.py's FixedIterate.retarget and FixedIterate.squeezed
 * operation for operation (the same words and counters), and
 * controller/fixedpoint/check.py's IntegerSetpointCheck.codes, which counts
 * nothing (it is not an ALU operation of the reference). Entry points:
 * retarget() and squeeze(); tick() ends with setpoints_out() too, so every
 * call leaves the wire integers of its words and their check codes.
 */

#define MU_BITS 24
#define MARGIN_BITS 6

/* a contact's failed tests, as check.py's */
enum check_code { CONE = 1, NORMAL = 2, TANGENTIAL = 4 };
/* retarget()'s outcome, as controller/m68k/iterate.py reads it */
enum refusal { TAKEN, NO_INTERNAL_FORCE, SATURATED, NO_SQUEEZE, HANDED_BACK };

static struct stages {
    i64 internal[MAX_SIZE]; /* the internal force W e = 0 in words (has_internal) */
    int has_internal;
    i64 margin; /* the iterate's cone margin, a raw word */
    const i32 *check_mu; /* check.py's constants */
    i64 check_margin, max_normal, max_tangential;
} s;

static i64 moved_words[MAX_CONTACTS][3], trial_words[MAX_CONTACTS][3];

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
}

/* every call begins with its counters at zero and the iterate's words read */
static void begin_call(void)
{
    int j;
    for (j = 0; j < COUNTERS; j++)
        counts[j] = 0;
    load_words(H_FORCES, &forces_words[0][0], g.size);
}

static void write_counts(void)
{
    i32 *counts_out = mutable_array_at(H_COUNTS);
    int j;
    for (j = 0; j < COUNTERS; j++)
        counts_out[j] = (i32)counts[j];
}

/* --- check.py ----------------------------------------------------------------------------------- */

/* the check code of one contact's wire integers k (normal, tangent 1, tangent 2), mu' its rounded-down mu */
static int check_code(const i32 *k, i64 mu)
{
    i64 normal = k[0], first = k[1], second = k[2], reduced, squares;
    int code = (normal > s.max_normal ? NORMAL : 0)
               | (magnitude_of(first) > s.max_tangential || magnitude_of(second) > s.max_tangential ? TANGENTIAL : 0);
    if (code)
        return code;
    /* |k| below 2**24 here: the squares fit 64 bits */
    reduced = (word_product(mu, normal) >> (MU_BITS - MARGIN_BITS)) - s.check_margin;
    squares = (word_product(first, first) + word_product(second, second)) << (2 * MARGIN_BITS);
    if (reduced < 0 || (reduced < (1LL << 31) && reduced * reduced < squares))
        return CONE;
    return 0;
}

/* the wire integers of words (the iterate's layout, wire.py's to_wire) and every contact's check code */
static void setpoints_out(const i64 *words)
{
    i32 *wire = mutable_array_at(H_WIRE), *codes = mutable_array_at(H_VERDICTS);
    const i32 *numerators = array_at(H_SETPOINT_NUMERATORS), *denominators = array_at(H_SETPOINT_DENOMINATORS);
    int i, j;
    for (j = 0; j < g.size; j++) {
        int component = j % 3;
        wire[j] = (i32)rounded_quotient(words[j] * denominators[component],
                                        (i64)numerators[component] << fraction_bits);
    }
    for (i = 0; i < g.n; i++)
        codes[i] = check_code(wire + 3 * i, s.check_mu[i]);
}

/* --- arithmetic.py: FixedIterate.retarget ------------------------------------------------------- */

/* moved + steps internal into trial_words: -1 when the ALU saturated since the retarget began, else
   whether the trial is inside the cones by the margin */
static int squeeze_passes(i64 steps)
{
    const i64 *moved = &moved_words[0][0];
    i64 *trial = &trial_words[0][0];
    int j;
    for (j = 0; j < g.size; j++)
        trial[j] = add(moved[j], mul(steps, s.internal[j], 0));
    if (counts[OVERFLOWS])
        return -1;
    return inside((const i64 (*)[3])trial_words, s.margin);
}

/* the least squeeze j >= 1 (grid steps) that passes, by doubling then bisection (smallest_passing);
   0 when none up to limit passes, -1 when a trial saturated */
static i64 smallest_squeeze(i64 limit)
{
    i64 high = 1, low, middle;
    int passes;
    while ((passes = squeeze_passes(high)) != 1) {
        if (passes < 0)
            return -1;
        high *= 2;
        if (high > limit)
            return 0;
    }
    low = high / 2;
    while (high - low > 1) {
        middle = (low + high) / 2;
        passes = squeeze_passes(middle);
        if (passes < 0)
            return -1;
        if (passes)
            high = middle;
        else
            low = middle;
    }
    return high;
}

/* the iterate onto the affine set of the wrench whose wire integers are in H_WRENCH_WIRE, or a refusal */
static int retarget_words(void)
{
    const i32 *wire = array_at(H_WRENCH_WIRE), *numerators = array_at(H_WRENCH_NUMERATORS),
              *denominators = array_at(H_WRENCH_DENOMINATORS);
    i64 *moved = &moved_words[0][0], steps, past;
    int j;
    for (j = 0; j < 6; j++) /* wire.py's to_words, then set_wrench's saturation (counted) */
        g.wrench[j] = saturate(rounded_quotient(wrapping_mul((i64)wire[j] * numerators[j], 1LL << fraction_bits),
                                                denominators[j]));
    rebalance((const i64 (*)[3])forces_words, moved_words);
    if (counts[NEEDS_REFERENCE])
        return HANDED_BACK;
    if (counts[OVERFLOWS])
        return SATURATED;
    if (inside((const i64 (*)[3])moved_words, s.margin))
        return TAKEN;
    if (!s.has_internal)
        return NO_INTERNAL_FORCE;
    steps = smallest_squeeze(max_raw);
    if (steps <= 0)
        return steps < 0 ? SATURATED : NO_SQUEEZE;
    past = 2 * steps < steps + (1LL << fraction_bits) ? 2 * steps : steps + (1LL << fraction_bits); /* _past_margin */
    for (j = 0; j < g.size; j++)
        moved[j] = add(moved[j], mul(past, s.internal[j], 0));
    return counts[OVERFLOWS] ? SATURATED : TAKEN;
}

/* The retarget: on TAKEN the moved iterate (its carry is zero), its wrench's words, wire integers and
   check codes; the refusal and the counters in every case. */
void retarget(void)
{
    i32 *forces_out = mutable_array_at(H_FORCES), *wrench_out = mutable_array_at(H_WRENCH);
    int refusal, j;
    begin_call();
    refusal = retarget_words();
    if (refusal == TAKEN) {
        for (j = 0; j < g.size; j++)
            forces_out[j] = (i32)(&moved_words[0][0])[j];
        for (j = 0; j < 6; j++)
            wrench_out[j] = (i32)g.wrench[j];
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
    i64 amount = header[H_SQUEEZE], *trial = &trial_words[0][0];
    int j;
    begin_call();
    for (j = 0; j < g.size; j++)
        trial[j] = add((&forces_words[0][0])[j], mul(amount, s.internal[j], 0));
    setpoints_out(trial);
    write_counts();
}
