/* The float tick of (17) in double precision on the MC68040's FPU: controller/m68k/fpu_reference.py, operation for operation. */
/*
 * The host's float64 tick (controller/optim/kernels.py: recursion_step with
 * the reduced projector and Phi, float_retarget, squeezed) as the oracle
 * fpu_reference.py spells it: every sum in index order, no fused
 * multiply-add, the cone test's hypot as sqrt(x*x + y*y). Each C expression
 * below is that file's (and kernels.py's) with the same operands in the same
 * order, so every IEEE double operation and its rounding is the host's.
 *
 * Only +, -, *, / and FSQRT (the 68040 traps its transcendental instructions
 * to software). Every entry first sets the FPCR to round to nearest at double
 * precision, so each operation rounds once, to 53 bits, as the host's SSE2
 * arithmetic does. The square root is a plain FSQRT (rounded by the FPCR):
 * gcc spells it FDSQRT for the 68040, which Musashi decodes as FINT.
 *
 * Memory: a header of 32-bit words at FPU_IO_BASE (enum header, the order of
 * controller/m68k/layout.py's FPU_HEADER_FIELDS): counts and flags, and the
 * offsets (bytes from FPU_IO_BASE) of the double arrays that follow it.
 */

#define FPU_IO_BASE 0x00060000UL
#define MAX_CONTACTS 16
#define MAX_SIZE (3 * MAX_CONTACTS)
/* line_search.py's MAX_LINE_ITERATIONS and STEP_TOLERANCE (4 machine epsilons, 2^-50) */
#define MAX_LINE_ITERATIONS 60
#define STEP_TOLERANCE 8.8817841970012523e-16
/* FPCR: rounding precision double (PREC = 10), rounding to nearest (RND = 00), no exception enabled */
#define FPCR_DOUBLE 0x00000080UL

enum header {
    F_N, F_ITERATIONS, F_DONE, F_HAS_INTERNAL,
    F_MU, F_WP, F_WI, F_SCALE, F_LINEAR_GRADIENT, F_FORMS, F_PROJECTOR,
    F_FORCES, F_ALPHA, F_CHANGE,
    F_SHIFT_MATRIX, F_OLD_WRENCH, F_NEW_WRENCH, F_UNIT, F_INTERNAL, F_MARGIN, F_LIMIT, F_ONE, F_STEPS,
    F_SQUEEZE, F_SQUEEZED,
    F_FIELDS
};

typedef double block[3][3];

static volatile long *const header = (volatile long *)FPU_IO_BASE;

static double *array_at(int field) { return (double *)(FPU_IO_BASE + (unsigned long)header[field]); }

/* scratch of one step, as the host's Workspace buffers */
static block p_inverse[MAX_CONTACTS], gradient[MAX_CONTACTS];
static double force_gradient[MAX_SIZE], direction[MAX_SIZE], terms[MAX_CONTACTS][8];
static double moved[MAX_SIZE], trial[MAX_SIZE];

static void set_double_precision(void)
{
    unsigned long control = FPCR_DOUBLE;
    __asm__ volatile("fmove.l %0,%%fpcr" : : "d"(control));
}

static double square_root(double x)
{
    double root;
    __asm__("fsqrt.x %1,%0" : "=f"(root) : "f"(x));
    return root;
}

static double magnitude_of(double x) { return __builtin_fabs(x); }

/* math.copysign: the magnitude of x with the sign bit of sign */
static double copy_sign(double x, double sign)
{
    union { double value; unsigned long words[2]; } magnitude = {x}, signed_ = {sign};
    magnitude.words[0] = (magnitude.words[0] & 0x7fffffffUL) | (signed_.words[0] & 0x80000000UL);
    return magnitude.value;
}

static int is_finite(double x) { return x - x == 0.0; }

static double infinity(void) { return __builtin_inf(); }

/* Python's min(a, b) and max(a, b) of two floats: a unless b is below (above) it */
static double smaller(double a, double b) { return b < a ? b : a; }
static double larger_of(double a, double b) { return b > a ? b : a; }

/* --- cone.py and costs.py: the Euclidean gradient of Phi ---------------------------------------- */

static void inverse(int n, const double *forces, const double *mu)
{
    for (int i = 0; i < n; i++) {
        double a = mu[i] * forces[3 * i], x = forces[3 * i + 1], y = forces[3 * i + 2];
        double determinant = a * (a * a - x * x - y * y);
        double (*out)[3] = p_inverse[i];
        out[0][0] = (a * a - y * y) / determinant;
        out[1][1] = (a * a - x * x) / determinant;
        out[2][2] = (a * a) / determinant;
        out[0][1] = out[1][0] = (x * y) / determinant;
        out[0][2] = out[2][0] = (-a * x) / determinant;
        out[1][2] = out[2][1] = (-a * y) / determinant;
    }
}

/* left @ middle @ right of one contact's blocks into out */
static void sandwich(const block left, const block middle, const block right, block out)
{
    for (int r = 0; r < 3; r++) {
        double row[3];
        for (int c = 0; c < 3; c++)
            row[c] = left[r][0] * middle[0][c] + left[r][1] * middle[1][c] + left[r][2] * middle[2][c];
        for (int c = 0; c < 3; c++)
            out[r][c] = row[0] * right[0][c] + row[1] * right[1][c] + row[2] * right[2][c];
    }
}

static void euclidean_gradient(int n, const double *forces, const double *mu, const block *wp, const block *wi)
{
    inverse(n, forces, mu);
    for (int i = 0; i < n; i++) {
        sandwich(p_inverse[i], wi[i], p_inverse[i], gradient[i]);
        for (int r = 0; r < 3; r++)
            for (int c = 0; c < 3; c++)
                gradient[i][r][c] = wp[i][r][c] - gradient[i][r][c];
    }
}

static void to_force_gradient(int n, const double *mu)
{
    for (int i = 0; i < n; i++) {
        const double (*b)[3] = gradient[i];
        force_gradient[3 * i] = mu[i] * (b[0][0] + b[1][1] + b[2][2]);
        force_gradient[3 * i + 1] = b[0][2] + b[2][0];
        force_gradient[3 * i + 2] = b[1][2] + b[2][1];
    }
}

/* -Q-bar vec(grad), each row's sum in index order from 0.0 */
static void reduced_direction(int size, const double *projector)
{
    for (int row = 0; row < size; row++) {
        double total = 0.0;
        for (int col = 0; col < size; col++)
            total += projector[row * size + col] * force_gradient[col];
        direction[row] = -total;
    }
}

/* --- line_search.py: the closed-form line of Phi ------------------------------------------------- */

static double form(const double *left, const block f, const double *right)
{
    double total = 0.0;
    for (int c = 0; c < 3; c++)
        total += (left[0] * f[0][c] + left[1] * f[1][c] + left[2] * f[2][c]) * right[c];
    return total;
}

/* fills terms, returns max_step; the slope is the caller's */
static double line_function(int n, const double *forces, const double *scale, const block *forms)
{
    double max_step = infinity();
    for (int i = 0; i < n; i++) {
        const double *s = scale + 3 * i, *f = forces + 3 * i, *d = direction + 3 * i;
        double v[3] = {f[0] * s[0], f[1] * s[1], f[2] * s[2]};
        double dv[3] = {d[0] * s[0], d[1] * s[1], d[2] * s[2]};
        double a0 = v[0], da = dv[0];
        const block *pair = forms + 2 * i;
        double q0 = form(v, pair[0], v), q1 = form(v, pair[0], dv), q2 = form(dv, pair[0], dv);
        double half = q1 / q0, product = q2 / q0;
        double larger = half + copy_sign(square_root(larger_of(half * half - product, 0.0)), half);
        double eigenvalues[3] = {da / a0, larger, larger != 0.0 ? product / larger : 0.0};
        for (int k = 0; k < 3; k++)
            if (eigenvalues[k] < 0)
                max_step = smaller(max_step, -1.0 / eigenvalues[k]);
        double n0 = form(v, pair[1], v), n1 = form(v, pair[1], dv), n2 = form(dv, pair[1], dv);
        double *t = terms[i];
        t[0] = n0, t[1] = 2 * n1, t[2] = n2, t[3] = a0;
        t[4] = da, t[5] = q0, t[6] = 2 * q1, t[7] = q2;
    }
    return max_step;
}

static double line_change(int n, double slope, double max_step, double alpha)
{
    if (!(0 <= alpha && alpha < max_step))
        return infinity();
    double total = 0.0;
    for (int i = 0; i < n; i++) {
        const double *t = terms[i];
        double n0 = t[0], n1 = t[1], n2 = t[2], a0 = t[3], da = t[4], q0 = t[5], q1 = t[6], q2 = t[7];
        double d0 = a0 * q0;
        double numerator = alpha * ((n1 * d0 - n0 * (da * q0 + a0 * q1))
                                    + alpha * ((n2 * d0 - n0 * (da * q1 + a0 * q2)) - alpha * n0 * da * q2));
        total += numerator / ((a0 + alpha * da) * (q0 + alpha * (q1 + alpha * q2)) * d0);
    }
    return slope * alpha + total;
}

/* phi'(alpha) into *first, phi''(alpha) into *second */
static void line_derivatives(int n, double slope, double alpha, double *first_out, double *second_out)
{
    double first = slope, second = 0.0;
    for (int i = 0; i < n; i++) {
        const double *t = terms[i];
        double n0 = t[0], n1 = t[1], n2 = t[2], a0 = t[3], da = t[4], q0 = t[5], q1 = t[6], q2 = t[7];
        double a = a0 + alpha * da;
        double q = q0 + alpha * (q1 + alpha * q2);
        double dq = q1 + 2 * alpha * q2;
        double d = a * q;
        double dd = da * q + a * dq;
        double ddd = 2 * da * dq + 2 * a * q2;
        double nn = n0 + alpha * (n1 + alpha * n2);
        double dn = n1 + 2 * alpha * n2;
        double term = (dn * d - nn * dd) / (d * d);
        first += term;
        second += (2 * n2 * d - nn * ddd) / (d * d) - 2 * dd * term / d;
    }
    *first_out = first;
    *second_out = second;
}

static double first_derivative(int n, double slope, double alpha)
{
    double first, second;
    line_derivatives(n, slope, alpha, &first, &second);
    return first;
}

/* the safeguarded Newton of minimize_on_line, on [0, upper] */
static double minimize_on_line(int n, double slope, double max_step, double upper)
{
    double boundary = max_step;
    double high = smaller(upper, boundary);
    if (high < boundary && first_derivative(n, slope, high) <= 0)
        return high;
    if (!is_finite(high)) {
        high = 1.0;
        for (int k = 0; k < MAX_LINE_ITERATIONS; k++) {
            if (!(first_derivative(n, slope, high) < 0))
                break;
            high *= 2.0;
        }
    }
    double low = 0.0, alpha = 0.0;
    for (int k = 0; k < MAX_LINE_ITERATIONS; k++) {
        double derivative, curvature;
        line_derivatives(n, slope, alpha, &derivative, &curvature);
        if (derivative == 0)
            break;
        if (derivative < 0)
            low = alpha;
        else
            high = alpha;
        double candidate = curvature > 0 ? alpha - derivative / curvature : -1.0;
        if (magnitude_of(candidate - alpha) <= STEP_TOLERANCE * alpha)
            break;
        if (!(low < candidate && candidate < high))
            candidate = 0.5 * (low + high);
        int converged = magnitude_of(candidate - alpha) <= STEP_TOLERANCE * candidate;
        alpha = candidate;
        if (converged || high - low <= STEP_TOLERANCE * high)
            break;
    }
    return alpha;
}

/* --- recursion.py: one step of (17) in place ----------------------------------------------------- */

static void step(int n, double *forces, double *alpha_out, double *change_out)
{
    const double *mu = array_at(F_MU), *linear_gradient = array_at(F_LINEAR_GRADIENT);
    euclidean_gradient(n, forces, mu, (const block *)array_at(F_WP), (const block *)array_at(F_WI));
    to_force_gradient(n, mu);
    reduced_direction(3 * n, array_at(F_PROJECTOR));
    double max_step = line_function(n, forces, array_at(F_SCALE), (const block *)array_at(F_FORMS));
    double slope = 0.0;
    for (int k = 0; k < 3 * n; k++)
        slope += direction[k] * linear_gradient[k];
    double alpha = minimize_on_line(n, slope, max_step, infinity());
    for (int k = 0; k < 3 * n; k++)
        forces[k] = forces[k] + alpha * direction[k];
    *alpha_out = alpha;
    *change_out = line_change(n, slope, max_step, alpha);
}

/* K steps of (17) on the forces at F_FORCES; the last step's alpha and cost change */
void fpu_tick(void)
{
    set_double_precision();
    int n = (int)header[F_N], iterations = (int)header[F_ITERATIONS];
    double *forces = array_at(F_FORCES), *alpha = array_at(F_ALPHA), *change = array_at(F_CHANGE);
    int done = 0;
    for (; done < iterations; done++)
        step(n, forces, alpha, change);
    header[F_DONE] = done;
}

/* --- arithmetic.py: the retarget and the squeeze ------------------------------------------------- */

static int margins_above(int n, const double *forces, const double *mu, double margin)
{
    for (int i = 0; i < n; i++) {
        const double *f = forces + 3 * i;
        if (!(mu[i] * f[0] - square_root(f[1] * f[1] + f[2] * f[2]) > margin))
            return 0;
    }
    return 1;
}

static int squeeze_passes(int n, double steps, const double *unit, const double *mu, double margin)
{
    for (int k = 0; k < 3 * n; k++)
        trial[k] = moved[k] + steps * unit[k];
    return margins_above(n, trial, mu, margin);
}

/* forces plus the least shift S (new - old), then the least squeeze j on the grid that restores the margin
   (doubling to the limit, bisection) and min(2 j, j + one) of it; F_STEPS: j (0: none), or -1 when none
   passes (forces unchanged). The squeeze counts are integers below 2^53: exact in double. */
void fpu_retarget(void)
{
    set_double_precision();
    int n = (int)header[F_N];
    double *forces = array_at(F_FORCES), *steps_out = array_at(F_STEPS);
    const double *shift = array_at(F_SHIFT_MATRIX), *old_wrench = array_at(F_OLD_WRENCH);
    const double *new_wrench = array_at(F_NEW_WRENCH), *unit = array_at(F_UNIT), *mu = array_at(F_MU);
    double margin = array_at(F_MARGIN)[0], limit = array_at(F_LIMIT)[0], one = array_at(F_ONE)[0];
    double change[6];
    for (int r = 0; r < 6; r++)
        change[r] = new_wrench[r] - old_wrench[r];
    for (int row = 0; row < 3 * n; row++) {
        double total = 0.0;
        for (int r = 0; r < 6; r++)
            total += shift[6 * row + r] * change[r];
        moved[row] = forces[row] + total;
    }
    double steps = 0.0;
    if (!margins_above(n, moved, mu, margin)) {
        if (!header[F_HAS_INTERNAL]) {
            steps_out[0] = -1.0;
            return;
        }
        double high = 1.0;
        while (!squeeze_passes(n, high, unit, mu, margin)) {
            high *= 2.0;
            if (high > limit) {
                steps_out[0] = -1.0;
                return;
            }
        }
        double low = high == 1.0 ? 0.0 : 0.5 * high;  /* high // 2 */
        while (high - low > 1.0) {
            double middle = 0.5 * (low + high);  /* exact: high - low is a power of two */
            if (squeeze_passes(n, middle, unit, mu, margin))
                high = middle;
            else
                low = middle;
        }
        steps = high;
        double extra = smaller(2.0 * steps, steps + one);
        for (int k = 0; k < 3 * n; k++)
            moved[k] = moved[k] + extra * unit[k];
    }
    for (int k = 0; k < 3 * n; k++)
        forces[k] = moved[k];
    steps_out[0] = steps;
}

/* forces + normal_force internal_force into F_SQUEEZED */
void fpu_squeeze(void)
{
    set_double_precision();
    int n = (int)header[F_N];
    const double *forces = array_at(F_FORCES), *internal = array_at(F_INTERNAL);
    double normal_force = array_at(F_SQUEEZE)[0], *out = array_at(F_SQUEEZED);
    for (int k = 0; k < 3 * n; k++)
        out[k] = forces[k] + normal_force * internal[k];
}
