/* worlds.h — helpers for tests that drive a world directly (header-only). */
#ifndef TAT_TEST_WORLDS_H
#define TAT_TEST_WORLDS_H

#include "fixtures.h"
#include "world_internal.h"

typedef struct {
    tat_params params;
    tat_rng rng;
    tat_world *world;
} test_world;

static inline void tw_open(test_world *tw, double dt, uint64_t seed) {
    tat_params_init(&tw->params, dt, 1000);
    tat_rng_seed(&tw->rng, seed);
    tw->world = tat_world_new(&tw->params);
}

static inline void tw_close(test_world *tw) { tat_world_free(tw->world); }

static inline tat_step_result tw_step(test_world *tw, unsigned action) {
    return tat_world_step(tw->world, &tw->rng, action);
}

static inline void tw_idle(test_world *tw, int steps) {
    for (int i = 0; i < steps; i++) tw_step(tw, TAT_ACT_IDLE);
}

static inline bool tw_spawn(test_world *tw, double x, double y, bool biased) {
    return tat_world_spawn_infected(tw->world, &tw->rng, x, y, biased);
}

/* The most recently spawned infected (slots are reused; the highest live slot is
 * the newest while nothing has died). */
static inline infected *tw_last_infected(test_world *tw) {
    for (int32_t slot = (int32_t)tw->world->s.slots_used - 1; slot >= 0; slot--)
        if (tw->world->inf[slot].alive) return &tw->world->inf[slot];
    return NULL;
}

static inline double tw_health(test_world *tw, int field) {
    double health = -1;
    if (tat_world_building(tw->world, field, &health) == TAT_NO_BUILDING) return -1;
    return health;
}

#endif
