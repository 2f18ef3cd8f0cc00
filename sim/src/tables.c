/* tables.c — the constants of Table 6.1 and the tables derived once per run:
 * the rasterised ranges and the movement-bias distribution of Algorithm 6.1. */
#include <math.h>

#include "world_internal.h"

const double TAT_BUILDING_COST[TAT_BUILDING_TYPES] = {0, 10, 40, 50, 20};
const double TAT_BUILDING_MAX_HEALTH[TAT_BUILDING_TYPES] = {500, 100, 500, 100, 500};
const double TAT_BUILDING_SPAWN_MEAN[TAT_BUILDING_TYPES] = {0, 4, 4, 0.5, 1.5};

/* Fill offsets (dx, dy) with dx² + dy² <= r2, in (dy, dx) order; returns the count. */
static int disc_offsets(int8_t (*offsets)[2], int r2) {
    int count = 0, r = (int)sqrt((double)r2);
    for (int dy = -r; dy <= r; dy++)
        for (int dx = -r; dx <= r; dx++)
            if (dx * dx + dy * dy <= r2) {
                offsets[count][0] = (int8_t)dx;
                offsets[count][1] = (int8_t)dy;
                count++;
            }
    return count;
}

/* Algorithm 6.1 with the focus at index 0: both half-loops give B(±k) the polar
 * ellipse a(1 − e²) / (1 − e cos θ) at θ = 2πk/p, normalised (line 15). */
static void bias_distribution(double cdf[TAT_BIAS_PRECISION]) {
    const double e = TAT_BIAS_ECCENTRICITY;
    double weight[TAT_BIAS_PRECISION], sum = 0;
    for (int k = 0; k < TAT_BIAS_PRECISION; k++) {
        double theta = TAT_TAU * k / TAT_BIAS_PRECISION;
        weight[k] = (1 - e * e) / (1 - e * cos(theta));
        sum += weight[k];
    }
    double acc = 0;
    for (int k = 0; k < TAT_BIAS_PRECISION; k++) {
        acc += weight[k] / sum;
        cdf[k] = acc;
    }
    cdf[TAT_BIAS_PRECISION - 1] = 1.0;
}

bool tat_params_init(tat_params *params, double dt, double max_time) {
    if (!(dt > 0) || !isfinite(dt) || !(max_time > 0) || !isfinite(max_time)) return false;
    params->dt = dt;
    params->max_time = max_time;
    params->vision_count = disc_offsets(params->vision_offsets, VISION_R2);
    params->turret_count = disc_offsets(params->turret_offsets, TURRET_R2);
    bias_distribution(params->bias_cdf);
    for (int i = 0; i < TAT_BIAS_PRECISION; i++) {
        params->angle_cos[i] = cos(TAT_TAU * i / TAT_BIAS_PRECISION);
        params->angle_sin[i] = sin(TAT_TAU * i / TAT_BIAS_PRECISION);
    }
    return true;
}
