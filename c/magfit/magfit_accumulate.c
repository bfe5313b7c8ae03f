/**
 * @file magfit_accumulate.c
 * @brief Moment accumulator (docs/theory.md §4.7 rules 1–3).
 */
#include "magfit_accumulate.h"

#include "magfit_internal.h"

const magfit_settings magfit_settings_default = {
    MAGFIT_R(1.0), /* field_nominal */
    MAGFIT_R(1.0), /* field_strength */
    MAGFIT_R(1.0), /* forgetting */
    32u            /* recentre_after */
};

static int settings_valid(const magfit_settings *s)
{
    /* Finiteness first (bit test), so that the comparisons only ever see finite values. */
    if (!magfit_is_finite(s->field_nominal) || !magfit_is_finite(s->field_strength) ||
        !magfit_is_finite(s->forgetting)) {
        return 0;
    }
    return s->field_nominal > MAGFIT_R(0.0) && s->field_strength > MAGFIT_R(0.0) &&
           s->forgetting > MAGFIT_R(0.0) && s->forgetting <= MAGFIT_R(1.0);
}

magfit_status magfit_accum_init(magfit_accumulator *accum, const magfit_settings *settings)
{
    const magfit_settings *s = settings ? settings : &magfit_settings_default;
    if (accum == NULL || !settings_valid(s)) {
        return MAGFIT_ERR_ARGUMENT;
    }
    accum->inv_nominal = MAGFIT_R(1.0) / s->field_nominal;
    accum->field_strength = s->field_strength;
    accum->forgetting = s->forgetting;
    accum->recentre_after = s->recentre_after;
    return magfit_accum_reset(accum);
}

magfit_status magfit_accum_reset(magfit_accumulator *accum)
{
    int i;
    if (accum == NULL) {
        return MAGFIT_ERR_ARGUMENT;
    }
    for (i = 0; i < MAGFIT_MOMENT_STORAGE; i++) {
        accum->moment[i] = MAGFIT_R(0.0);
    }
    accum->reference[0] = accum->reference[1] = accum->reference[2] = MAGFIT_R(0.0);
    accum->count = 0u;
    return MAGFIT_OK;
}

/* The Taylor shift along one axis works on chains: for fixed exponents (p, q) of the two
 * other axes (p + q ≤ 3), the moments with exponent j = 0 .. 4−p−q along the axis. The
 * table holds the moment indices of the ten chains per axis, grouped by length (5, 4, 4,
 * 3, 3, 3, 2, 2, 2, 2): (p, q) = (0, 0), (0, 1), (1, 0), (0, 2), (1, 1), (2, 0), (0, 3),
 * (1, 2), (2, 1), (3, 0); entries past a chain's length are unused (0). The chains of one
 * axis are disjoint, so their order does not matter. Axis 0: (j, p, q); axis 1: (q, j, p);
 * axis 2: (p, q, j). */
#define SHIFT_AXIS0(j, p, q) MAGFIT_MOMENT_INDEX(j, p, q)
#define SHIFT_AXIS1(j, p, q) MAGFIT_MOMENT_INDEX(q, j, p)
#define SHIFT_AXIS2(j, p, q) MAGFIT_MOMENT_INDEX(p, q, j)
#define SHIFT_AT(E, j, p, q) ((j) + (p) + (q) <= 4 ? E(j, p, q) : 0)
#define SHIFT_CHAIN(E, p, q)                                                                 \
    {SHIFT_AT(E, 0, p, q), SHIFT_AT(E, 1, p, q), SHIFT_AT(E, 2, p, q), SHIFT_AT(E, 3, p, q), \
     SHIFT_AT(E, 4, p, q)}
#define SHIFT_CHAINS(E)                                                                      \
    {SHIFT_CHAIN(E, 0, 0), SHIFT_CHAIN(E, 0, 1), SHIFT_CHAIN(E, 1, 0), SHIFT_CHAIN(E, 0, 2), \
     SHIFT_CHAIN(E, 1, 1), SHIFT_CHAIN(E, 2, 0), SHIFT_CHAIN(E, 0, 3), SHIFT_CHAIN(E, 1, 2), \
     SHIFT_CHAIN(E, 2, 1), SHIFT_CHAIN(E, 3, 0)}
static const unsigned char shift_chain[3][10][5] = {SHIFT_CHAINS(SHIFT_AXIS0),
                                                    SHIFT_CHAINS(SHIFT_AXIS1),
                                                    SHIFT_CHAINS(SHIFT_AXIS2)};

/* Taylor shift of one chain of length len (a constant after inlining: registers only):
 * m_j = Σ u^j · rest  →  Σ (u − c)^j · rest. */
MAGFIT_HOT_INLINE void shift_chain_by(magfit_real *m, const unsigned char *idx, int len, magfit_real c)
{
    magfit_real v[5];
    int j, k;
    MAGFIT_UNROLL_N
    for (j = 0; j < len; j++) {
        v[j] = m[idx[j]];
    }
    MAGFIT_UNROLL_N
    for (k = 1; k < len; k++) {
        MAGFIT_UNROLL_N
        for (j = len - 1; j >= k; j--) {
            v[j] -= c * v[j - 1];
        }
    }
    MAGFIT_UNROLL_N
    for (j = 1; j < len; j++) {
        m[idx[j]] = v[j];
    }
}

/* Degree of the moment stored at each index (storage order, MAGFIT_MOMENT_INDEX). */
static const unsigned char moment_degree[MAGFIT_N_MOMENTS] = {
    0, 1, 1, 2, 2, 2, 3, 3, 3, 3, /* q */
    1, 2, 2, 3, 3, 3, 4, 4, 4, 4, /* x·q */
    2, 3, 3, 4, 4, 4,             /* x²·q */
    3, 4, 4, 4,                   /* x³·q, x⁴ */
    4, 4, 4, 4, 4};               /* q of degree 4 */

int magfit_moment_index(int a, int b, int c)
{
    /* Each exponent in 0..4 first, so that the sum cannot overflow. */
    if (a < 0 || b < 0 || c < 0 || a > 4 || b > 4 || c > 4 || a + b + c > 4) {
        return -1;
    }
    return MAGFIT_MOMENT_INDEX(a, b, c); /* storage order, see magfit_internal.h */
}

/* Halve every moment: exact (a power of two), and the moments of the same samples at half
 * weight, i.e. one forgetting step by ½. Out of line: runs once per LIMIT/2 samples. */
#if defined(__GNUC__)
__attribute__((noinline, cold))
#endif
static void halve(magfit_real m[MAGFIT_MOMENT_STORAGE])
{
    int i;
    for (i = 0; i < MAGFIT_MOMENT_STORAGE; i++) {
        m[i] *= MAGFIT_R(0.5);
    }
}

/* One sample, arguments already checked (shared by the single and batch entry points). */
MAGFIT_HOT_INLINE magfit_status accumulate(magfit_accumulator *accum, const magfit_real y[3])
{
    magfit_real x, yy, z, p[MAGFIT_MOMENT_STORAGE];
    magfit_real *m;
    int i;
    if (accum->count == 0u) {
        /* The first sample becomes y_ref, so u = 0 below would hide a NaN: test it here. */
        if (!magfit_all_finite(y, 3)) {
            return MAGFIT_ERR_NOT_FINITE;
        }
        accum->reference[0] = y[0];
        accum->reference[1] = y[1];
        accum->reference[2] = y[2];
    }
    x = (y[0] - accum->reference[0]) * accum->inv_nominal;
    yy = (y[1] - accum->reference[1]) * accum->inv_nominal;
    z = (y[2] - accum->reference[2]) * accum->inv_nominal;
    /* All monomials of degree ≤ 4 in the storage order (MAGFIT_MOMENT_INDEX): the
     * yz-monomials q of degree ≤ 3 at 0..9, x·q at 10..19, x²·q (deg q ≤ 2) at 20..25, x³·q
     * (deg q ≤ 1) at 26..28, x⁴ at 29, the yz-monomials of degree 4 at 30..34. Each block is
     * a scalar times an earlier contiguous block (x·q and x²·q in one loop: p[10 + i] =
     * x·p[i], a recurrence of distance 10), so compilers vectorise it. Each monomial is one
     * product of a lower one: x³y = x·x²y, x²yy = x·xyy, y⁴ = y·y³, z⁴ = z·z³, … */
    p[0] = MAGFIT_R(1.0);
    p[1] = yy;
    p[2] = z;
    p[3] = yy * yy;
    p[4] = yy * z;
    p[5] = z * z;
    MAGFIT_UNROLL
    for (i = 0; i < 3; i++) {
        p[6 + i] = yy * p[3 + i]; /* yyy yyz yzz */
    }
    p[9] = z * p[5];
    MAGFIT_UNROLL
    for (i = 0; i < 16; i++) {
        p[10 + i] = x * p[i]; /* x·q (10), then x·(x·q) for deg q ≤ 2 (6) */
    }
    MAGFIT_UNROLL
    for (i = 0; i < 3; i++) {
        p[26 + i] = x * p[20 + i]; /* x³, x³y, x³z */
    }
    p[29] = x * p[26];
    MAGFIT_UNROLL
    for (i = 0; i < 4; i++) {
        p[30 + i] = yy * p[6 + i]; /* yyyy yyyz yyzz yzzz */
    }
    p[34] = z * p[9];
    p[35] = MAGFIT_R(0.0);
    {
        /* x⁴ + y⁴ + z⁴ is NaN or inf exactly when a coordinate is NaN/inf or a monomial
         * overflows; reject before touching the state (bit test: survives -ffast-math). */
        const magfit_real q = p[29] + p[30] + p[34];
        if (!magfit_is_finite(q)) {
            return MAGFIT_ERR_NOT_FINITE;
        }
    }
    m = accum->moment;
    if (accum->forgetting < MAGFIT_R(1.0)) {
        const magfit_real lam = accum->forgetting;
        MAGFIT_UNROLL
        for (i = 0; i < MAGFIT_MOMENT_STORAGE; i++) {
            m[i] = lam * m[i] + p[i];
        }
    } else {
        MAGFIT_UNROLL
        for (i = 0; i < MAGFIT_MOMENT_STORAGE; i++) {
            m[i] += p[i];
        }
    }
    if (m[0] >= (magfit_real)MAGFIT_ACCUM_WEIGHT_LIMIT) {
        halve(m); /* rare: caps Σw, and with it the float rounding error of the sums */
    }
    accum->count += (accum->count != UINT32_MAX); /* saturate: never wraps back to "first sample" */
    if (accum->count == accum->recentre_after) {
        magfit_real mean[3];
        const magfit_real inv_w = MAGFIT_R(1.0) / m[0];
        mean[0] = accum->reference[0] + m[MAGFIT_MOMENT_INDEX(1, 0, 0)] * inv_w / accum->inv_nominal;
        mean[1] = accum->reference[1] + m[MAGFIT_MOMENT_INDEX(0, 1, 0)] * inv_w / accum->inv_nominal;
        mean[2] = accum->reference[2] + m[MAGFIT_MOMENT_INDEX(0, 0, 1)] * inv_w / accum->inv_nominal;
        return magfit_accum_recentre(accum, mean);
    }
    return MAGFIT_OK;
}

magfit_status magfit_accum_update(magfit_accumulator *accum, const magfit_real y[3])
{
    if (accum == NULL || y == NULL) {
        return MAGFIT_ERR_ARGUMENT;
    }
    return accumulate(accum, y);
}

magfit_status magfit_accum_update_n(magfit_accumulator *accum, const magfit_real *y, size_t n)
{
    size_t k;
    if (accum == NULL || (y == NULL && n > 0u) || n > SIZE_MAX / 3u) {
        return MAGFIT_ERR_ARGUMENT;
    }
    for (k = 0; k < n; k++) {
        const magfit_status st = accumulate(accum, y + 3u * k);
        if (st != MAGFIT_OK) {
            return st;
        }
    }
    return MAGFIT_OK;
}

void magfit_moments_transform(const magfit_real in[MAGFIT_N_MOMENTS], const magfit_real c[3],
                              magfit_real scale, magfit_real out[MAGFIT_N_MOMENTS])
{
    /* Shift one axis at a time. Along axis i, for fixed exponents of the other two axes,
     * the moments m_j = Σ u_i^j · rest (j < L) become Σ (u_i − c_i)^j · rest by the Taylor
     * shift (Pascal's triangle): for k = 1..L−1, for j = L−1 down to k: m_j −= c_i m_(j−1).
     * The chains (shift_chain) hold the indices of m_0 .. m_(L−1). */
    int axis, ch, i;
    for (i = 0; i < MAGFIT_N_MOMENTS; i++) {
        out[i] = in[i];
    }
    for (axis = 0; axis < 3; axis++) {
        const unsigned char(*chain)[5] = shift_chain[axis];
        const magfit_real ci = c[axis];
        if (ci == MAGFIT_R(0.0)) {
            continue;
        }
        shift_chain_by(out, chain[0], 5, ci);
        for (ch = 1; ch < 3; ch++) {
            shift_chain_by(out, chain[ch], 4, ci);
        }
        for (ch = 3; ch < 6; ch++) {
            shift_chain_by(out, chain[ch], 3, ci);
        }
        for (ch = 6; ch < 10; ch++) {
            shift_chain_by(out, chain[ch], 2, ci);
        }
    }
    magfit_moments_scale(out, scale, MAGFIT_R(1.0));
}

void magfit_moments_scale(magfit_real m[MAGFIT_N_MOMENTS], magfit_real scale, magfit_real factor)
{
    magfit_real sp[5];
    int d, i;
    sp[0] = factor;
    for (d = 1; d <= 4; d++) {
        sp[d] = sp[d - 1] * scale;
    }
    for (i = 0; i < MAGFIT_N_MOMENTS; i++) {
        m[i] *= sp[moment_degree[i]];
    }
}

magfit_status magfit_accum_recentre(magfit_accumulator *accum, const magfit_real reference[3])
{
    magfit_real c[3], tmp[MAGFIT_N_MOMENTS];
    int i;
    if (accum == NULL || reference == NULL) {
        return MAGFIT_ERR_ARGUMENT;
    }
    if (!magfit_all_finite(reference, 3)) {
        return MAGFIT_ERR_NOT_FINITE;
    }
    if (accum->count == 0u) {
        return MAGFIT_OK; /* the first sample will set the reference */
    }
    for (i = 0; i < 3; i++) {
        c[i] = (reference[i] - accum->reference[i]) * accum->inv_nominal;
    }
    magfit_moments_transform(accum->moment, c, MAGFIT_R(1.0), tmp);
    for (i = 0; i < MAGFIT_N_MOMENTS; i++) {
        accum->moment[i] = tmp[i];
    }
    for (i = 0; i < 3; i++) {
        accum->reference[i] = reference[i];
    }
    return MAGFIT_OK;
}
