/**
 * @file magfit_gate.c
 * @brief Cube-map direction bins and the minimum-step gate (§4.7 rule 4).
 */
#include "magfit_gate.h"

#include <stddef.h>

#include "magfit_internal.h"

const magfit_gate_settings magfit_gate_settings_default = {
    MAGFIT_R(1.0),  /* field_nominal */
    MAGFIT_R(0.02), /* min_step */
    16u             /* max_per_bin */
};

magfit_status magfit_gate_init(magfit_gate *gate, const magfit_gate_settings *settings)
{
    const magfit_gate_settings *s = settings ? settings : &magfit_gate_settings_default;
    magfit_real step;
    int i;
    if (gate == NULL) {
        return MAGFIT_ERR_ARGUMENT;
    }
    if (!magfit_is_finite(s->field_nominal) || !magfit_is_finite(s->min_step) ||
        !(s->field_nominal > MAGFIT_R(0.0)) ||
        !(s->min_step >= MAGFIT_R(0.0) && s->min_step < MAGFIT_R(1e6)) || s->max_per_bin == 0u) {
        return MAGFIT_ERR_ARGUMENT;
    }
    step = s->min_step * s->field_nominal;
    gate->min_step_sq = step * step;
    gate->max_per_bin = s->max_per_bin;
    gate->has_centre = 0u;
    gate->has_last = 0u;
    for (i = 0; i < 3; i++) {
        gate->centre[i] = MAGFIT_R(0.0);
        gate->last[i] = MAGFIT_R(0.0);
    }
    for (i = 0; i < MAGFIT_GATE_BINS; i++) {
        gate->count[i] = 0u;
    }
    return MAGFIT_OK;
}

magfit_status magfit_gate_set_centre(magfit_gate *gate, const magfit_real centre[3])
{
    int i;
    if (gate == NULL || centre == NULL) {
        return MAGFIT_ERR_ARGUMENT;
    }
    if (!magfit_all_finite(centre, 3)) {
        return MAGFIT_ERR_NOT_FINITE;
    }
    for (i = 0; i < 3; i++) {
        gate->centre[i] = centre[i];
    }
    for (i = 0; i < MAGFIT_GATE_BINS; i++) {
        gate->count[i] = 0u;
    }
    gate->has_centre = 1u;
    return MAGFIT_OK;
}

static int cell(magfit_real r)
{
    /* r ∈ [−1, 1] → 0..CELLS−1 */
    int c = (int)((r + MAGFIT_R(1.0)) * (MAGFIT_R(0.5) * (magfit_real)MAGFIT_GATE_CELLS));
    if (c < 0) {
        c = 0;
    }
    if (c > MAGFIT_GATE_CELLS - 1) {
        c = MAGFIT_GATE_CELLS - 1;
    }
    return c;
}

int magfit_gate_bin(const magfit_real d[3])
{
    magfit_real ax, ay, az, big, u, v;
    int face, i, j;
    if (d == NULL || !magfit_all_finite(d, 3)) {
        return -1;
    }
    ax = MAGFIT_FABS(d[0]);
    ay = MAGFIT_FABS(d[1]);
    az = MAGFIT_FABS(d[2]);
    if (ax >= ay && ax >= az) {
        big = ax;
        face = d[0] >= MAGFIT_R(0.0) ? 0 : 1;
        u = d[1];
        v = d[2];
    } else if (ay >= az) {
        big = ay;
        face = d[1] >= MAGFIT_R(0.0) ? 2 : 3;
        u = d[0];
        v = d[2];
    } else {
        big = az;
        face = d[2] >= MAGFIT_R(0.0) ? 4 : 5;
        u = d[0];
        v = d[1];
    }
    if (!(big > MAGFIT_R(0.0))) {
        return -1;
    }
    i = cell(u / big);
    j = cell(v / big);
    return (face * MAGFIT_GATE_CELLS + i) * MAGFIT_GATE_CELLS + j;
}

magfit_status magfit_gate_check(magfit_gate *gate, const magfit_real y[3], int *accept)
{
    int bin = -1;
    if (gate == NULL || y == NULL || accept == NULL) {
        return MAGFIT_ERR_ARGUMENT;
    }
    if (!magfit_all_finite(y, 3)) {
        return MAGFIT_ERR_NOT_FINITE;
    }
    *accept = 0;
    if (gate->has_last) {
        const magfit_real dx = y[0] - gate->last[0];
        const magfit_real dy = y[1] - gate->last[1];
        const magfit_real dz = y[2] - gate->last[2];
        if (dx * dx + dy * dy + dz * dz < gate->min_step_sq) {
            return MAGFIT_OK;
        }
    }
    if (gate->has_centre) {
        magfit_real d[3];
        d[0] = y[0] - gate->centre[0];
        d[1] = y[1] - gate->centre[1];
        d[2] = y[2] - gate->centre[2];
        bin = magfit_gate_bin(d);
        if (bin < 0 || gate->count[bin] >= gate->max_per_bin) {
            return MAGFIT_OK;
        }
        gate->count[bin]++;
    }
    gate->last[0] = y[0];
    gate->last[1] = y[1];
    gate->last[2] = y[2];
    gate->has_last = 1u;
    *accept = 1;
    return MAGFIT_OK;
}
