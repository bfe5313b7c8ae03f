/**
 * @file magfit_accumulate.h
 * @brief Streaming sufficient statistic for every algebraic fit (docs/theory.md §4.7).
 *
 * The accumulator keeps the 35 raw moments `Σ w_k u_k^α` (all monomials of degree ≤ 4 in
 * the three coordinates) of the pre-conditioned samples `u_k = (y_k − y_ref) / F_nominal`
 * (§4.7 rule 1). Every normal matrix of the linear fits — the sphere's `XᵀX`, `XᵀY`
 * (§4.1), Method A's `ΦᵀΦ`, `Φᵀ1` (§3.1.2) and the 10×10 scatter matrices of NXP-10
 * (§4.2) and Li–Griffiths (§4.3) — is a rearrangement of these moments, so one state of
 * 35 numbers serves all four methods (45 + 9 for Method A alone, 55 for S10).
 * Because the moments are polynomial in the reference point, magfit_solve() moves them
 * exactly to the sample mean and scales them to unit RMS radius (the batch pre-conditioning
 * of §2.2, as in the Python reference) before solving.
 *
 * Lifecycle: magfit_accum_init() → magfit_accum_update() per sample → magfit_solve() on
 * demand (magfit_solve.h). Memory: O(1), no heap; the caller owns the state.
 */
#ifndef MAGFIT_ACCUMULATE_H
#define MAGFIT_ACCUMULATE_H

#include <stddef.h>
#include <stdint.h>

#include "magfit_types.h"

#ifdef __cplusplus
extern "C" {
#endif

/** Number of moments of degree ≤ 4 in three variables. */
#define MAGFIT_N_MOMENTS 35
/** Stored moments: padded to a multiple of 4 so that compilers vectorise the update. */
#define MAGFIT_MOMENT_STORAGE 36

/**
 * Largest weight sum Σw (moment[0]) the accumulator lets build up. When an update brings Σw
 * to this limit, every moment is halved: exact in binary floating point, and the state is
 * then exactly that of the same samples at half weight — one forgetting step by ½. From
 * then on the fit is a weighted least-squares fit in which older samples weigh ½, ¼, …
 * (Σw stays in [limit/2, limit)), not the plain batch fit; `count` keeps counting samples.
 *
 * Default in float 2^16 = 65536: the rounding error of float sums grows with Σw (a float
 * sum of unit weights even stops growing at 2^24, while the other moments go on, and the
 * fit drifts with status OK); capping Σw caps it, at about the error of a 2^16-sample
 * batch, however long the run (docs/c-core.md, "Float limit"). In double 2^52 (never
 * reached: the batch fit). Define it (> 1) when building the library to trade memory of
 * the past against float rounding differently, e.g. -DMAGFIT_ACCUM_WEIGHT_LIMIT=8388608.0f
 * (2^23, the largest Σw at which every unit weight is still added exactly).
 */
#ifndef MAGFIT_ACCUM_WEIGHT_LIMIT
#ifdef MAGFIT_USE_DOUBLE
#define MAGFIT_ACCUM_WEIGHT_LIMIT 4503599627370496.0 /* 2^52 */
#else
#define MAGFIT_ACCUM_WEIGHT_LIMIT 65536.0f /* 2^16 */
#endif
#endif

/** Accumulator settings; start from magfit_settings_default. */
typedef struct {
    magfit_real field_nominal;  /**< expected radius of the raw data, raw units (e.g. 50 for µT); sets the scale 1/F_nominal (> 0) */
    magfit_real field_strength; /**< F: magnitude of the calibrated output, output units (> 0; 1 = normalised) */
    magfit_real forgetting;     /**< λ in (0, 1]: S ← λ S + φφᵀ per sample; 1 = batch (no forgetting), else N_eff = 1/(1 − λ) samples */
    uint32_t recentre_after;    /**< after this many samples move y_ref to the running mean (exact, keeps float sums small); 0 = never */
} magfit_settings;

/** Defaults: F_nominal = 1, F = 1, λ = 1, re-centre after 32 samples. */
extern const magfit_settings magfit_settings_default;

/** Caller-owned accumulator state (treat members as private). */
typedef struct {
    magfit_real moment[MAGFIT_MOMENT_STORAGE]; /**< Σ w u^α, |α| ≤ 4, at magfit_moment_index() (moment[0] = Σ w; moment[35] = 0 padding), dimensionless */
    magfit_real reference[3];   /**< y_ref, raw units (first sample until re-centred) */
    magfit_real inv_nominal;    /**< 1/F_nominal, 1/raw unit */
    magfit_real field_strength; /**< F, output units */
    magfit_real forgetting;     /**< λ, dimensionless */
    uint32_t count;             /**< samples added since init/reset (saturates at UINT32_MAX), count */
    uint32_t recentre_after;    /**< see magfit_settings, count */
} magfit_accumulator;

/** Validate @p settings (NULL = defaults) and clear @p accum. */
magfit_status magfit_accum_init(magfit_accumulator *accum, const magfit_settings *settings);

/** Forget all samples, keep the settings. */
magfit_status magfit_accum_reset(magfit_accumulator *accum);

/**
 * Add one raw sample @p y (raw units). The first sample becomes y_ref.
 * Returns MAGFIT_ERR_NOT_FINITE (and leaves the state untouched) for NaN/inf, or when a
 * monomial of degree 4 of the scaled sample overflows.
 */
magfit_status magfit_accum_update(magfit_accumulator *accum, const magfit_real y[3]);

/**
 * Add @p n samples stored as consecutive triplets `y[3k..3k+2]`; stops at the first error
 * (the samples before it stay added). MAGFIT_ERR_ARGUMENT if @p y is NULL with n > 0 or
 * 3n overflows size_t.
 */
magfit_status magfit_accum_update_n(magfit_accumulator *accum, const magfit_real *y, size_t n);

/**
 * Move y_ref to @p reference (raw units), transforming the moments exactly.
 * Use with the last valid offset (§4.7 rule 1) to keep float sums well scaled.
 */
magfit_status magfit_accum_recentre(magfit_accumulator *accum, const magfit_real reference[3]);

/**
 * Index (0..MAGFIT_N_MOMENTS−1) of the moment Σ x^a y^b z^c in magfit_accumulator::moment;
 * −1 (sentinel) unless a, b, c ≥ 0 and a + b + c ≤ 4.
 */
int magfit_moment_index(int a, int b, int c);

/**
 * Moments of `v = (u − c) · scale` from moments of u (exact binomial shift, then scaling).
 * @p in and @p out may not alias.
 */
void magfit_moments_transform(const magfit_real in[MAGFIT_N_MOMENTS], const magfit_real c[3],
                              magfit_real scale, magfit_real out[MAGFIT_N_MOMENTS]);

/** In place: multiply every moment of degree d by `factor · scale^d` (moments of `scale · u`, times factor). */
void magfit_moments_scale(magfit_real m[MAGFIT_N_MOMENTS], magfit_real scale, magfit_real factor);

#ifdef __cplusplus
}
#endif

#endif /* MAGFIT_ACCUMULATE_H */
