/* integrate.c — one agent input: the action at time t, then Algorithm 6.4: handle
 * every linearity-breaking event up to t + Δt in time order, each after the world
 * has been carried linearly to it (Algorithm 6.5). */
#include <math.h>

#include "world_internal.h"

/* Algorithm 6.5. Positions and healths are lazy (world_internal.h); gold is not,
 * since its rate changes whenever a house appears or goes. */
static void simulate_until(tat_world *w, double t) {
    double rate = GOLD_PER_S_MAIN + GOLD_PER_S_HOUSE * w->s.houses;
    w->s.gold += rate * (t - w->s.time);
    w->s.time = t;
}

static void spawn_wave(tat_world *w, tat_rng *rng) {
    long count = lround(w->s.time); /* t infected at every t = 5, 10, 15, … */
    double x = field_centre_x(TAT_SPAWNER_FIELD), y = field_centre_y(TAT_SPAWNER_FIELD);
    for (long i = 0; i < count && !w->out_of_memory; i++) infected_spawn(w, rng, x, y, true);
    heap_set(&w->events, TAG_WAVE, w->s.time + WAVE_PERIOD);
}

static void handle(tat_world *w, tat_rng *rng, uint32_t tag) {
    if (tag == TAG_WAVE) {
        spawn_wave(w, rng);
    } else if (tag < TAG_INFECTED0) {
        building_destroyed(w, rng, (int)(tag - TAG_BUILDING0));
    } else {
        int32_t slot = (int32_t)((tag - TAG_INFECTED0) / 2);
        if ((tag - TAG_INFECTED0) % 2) infected_killed(w, rng, slot);
        else infected_on_motion_event(w, rng, slot);
    }
}

/* Algorithm 6.4 up to t_end. A chain of events that never lets time advance would
 * be a bug; it is cut off (ending the episode) rather than hanging the server. */
static void integrate(tat_world *w, tat_rng *rng, double t_end) {
    double last_time = -1;
    uint64_t same_time = 0;
    while (!heap_empty(&w->events) && heap_peek(&w->events).time <= t_end) {
        heap_entry e = heap_pop(&w->events);
        same_time = e.time == last_time ? same_time + 1 : 0;
        last_time = e.time;
        if (same_time > 1000000 + 16ull * w->s.alive_count) w->out_of_memory = true;
        if (e.time > w->s.time) simulate_until(w, e.time);
        handle(w, rng, e.tag);
        if (w->s.terminal || w->out_of_memory) return;
    }
    simulate_until(w, t_end);
}

tat_step_result tat_world_step(tat_world *w, tat_rng *rng, unsigned action) {
    tat_step_result result = {0.0f, true};
    if (!tat_world_action_valid(w, action)) return result;
    world_apply_action(w, rng, action);
    double start = w->s.time;
    double t_end = fmin(start + w->params->dt, w->params->max_time);
    integrate(w, rng, t_end);
    infected_settle_quiet(w); /* what the step's output reads is exact */
    if (w->out_of_memory) w->s.terminal = true;
    if (!w->s.terminal && w->s.time >= w->params->max_time) w->s.truncated = true;
    result.reward = (float)(w->s.time - start);
    result.rejected = false;
    return result;
}
