/* world.c — a world's lifecycle (new, reset, copy), what can be read of it, the
 * validity of actions (Table 6.2) and the fixture setters used by tests. */
#include <stdlib.h>
#include <string.h>

#include "world_internal.h"

/* === Lifecycle ============================================================= */

static void state_init(world_state *s) {
    memset(s, 0, sizeof *s);
    s->gold = TAT_START_GOLD;
    s->target_x = TAT_START_TARGET_X;
    s->target_y = TAT_START_TARGET_Y;
    for (int f = 0; f < TAT_FIELDS; f++) {
        s->fields[f].type = TAT_NO_BUILDING;
        s->fields[f].turret_target = -1;
        s->first_on[f] = -1;
    }
}

tat_world *tat_world_new(const tat_params *params) {
    tat_world *w = calloc(1, sizeof *w);
    if (!w) return NULL;
    w->params = params;
    if (!heap_init(&w->events, TAG_CAPACITY(0))) {
        free(w);
        return NULL;
    }
    tat_world_reset(w);
    return w;
}

void tat_world_free(tat_world *w) {
    if (!w) return;
    heap_free(&w->events);
    free(w->inf);
    free(w->free_slots);
    free(w);
}

void tat_world_reset(tat_world *w) {
    state_init(&w->s);
    heap_clear(&w->events);
    w->out_of_memory = false;
    building_place(w, NULL, TAT_MAIN_FIELD, TAT_MAIN, 0); /* no turret yet: no choice */
    heap_set(&w->events, TAG_WAVE, WAVE_PERIOD);
}

/* Grow the slot arrays (and the heap's tags) to hold at least `need` infected. */
bool world_reserve_infected(tat_world *w, uint32_t need) {
    if (need <= w->inf_cap) return true;
    uint32_t cap = w->inf_cap ? w->inf_cap : 64;
    while (cap < need) cap *= 2;
    infected *inf = realloc(w->inf, (size_t)cap * sizeof *inf);
    if (!inf) return false;
    w->inf = inf;
    uint32_t *free_slots = realloc(w->free_slots, (size_t)cap * sizeof *free_slots);
    if (!free_slots) return false;
    w->free_slots = free_slots;
    if (!heap_reserve(&w->events, TAG_CAPACITY(cap))) return false;
    w->inf_cap = cap;
    return true;
}

bool tat_world_copy(tat_world *dst, const tat_world *src) {
    if (dst == src) return true;
    if (!world_reserve_infected(dst, src->s.slots_used)) return false;
    if (!heap_copy(&dst->events, &src->events)) return false;
    dst->s = src->s;
    if (src->s.slots_used) memcpy(dst->inf, src->inf, (size_t)src->s.slots_used * sizeof *src->inf);
    if (src->s.free_count)
        memcpy(dst->free_slots, src->free_slots, (size_t)src->s.free_count * sizeof *src->free_slots);
    dst->out_of_memory = src->out_of_memory;
    return true;
}

size_t tat_world_memory(const tat_world *w) {
    return sizeof *w + (size_t)w->inf_cap * (sizeof *w->inf + sizeof *w->free_slots) +
           (size_t)w->events.tag_cap * (sizeof *w->events.entries + sizeof *w->events.pos);
}

/* === Reading the state ===================================================== */

double tat_world_time(const tat_world *w) { return w->s.time; }
double tat_world_gold(const tat_world *w) { return w->s.gold; }
bool tat_world_terminal(const tat_world *w) { return w->s.terminal; }
bool tat_world_truncated(const tat_world *w) { return w->s.truncated; }
uint32_t tat_world_infected_total(const tat_world *w) { return w->s.alive_count; }

void tat_world_target(const tat_world *w, int *x, int *y) {
    *x = w->s.target_x;
    *y = w->s.target_y;
}

tat_building_type tat_world_building(const tat_world *w, int field, double *health) {
    if (field < 0 || field >= TAT_FIELDS) return TAT_NO_BUILDING;
    const building *b = &w->s.fields[field];
    if (health) *health = b->type == TAT_NO_BUILDING ? 0 : building_health_now(w, field);
    return (tat_building_type)b->type;
}

uint32_t tat_world_infected_on(const tat_world *w, int field) {
    return field >= 0 && field < TAT_FIELDS ? w->s.infected_on[field] : 0;
}

const uint32_t *tat_world_infected_counts(const tat_world *w) { return w->s.infected_on; }

int tat_world_building_fields(const tat_world *w, uint8_t fields[TAT_FIELDS]) {
    memcpy(fields, w->s.building_list, (size_t)w->s.building_count);
    return w->s.building_count;
}

bool tat_world_powered(const tat_world *w, int field) {
    return field >= 0 && field < TAT_FIELDS && w->s.powered_field[field];
}

bool tat_world_infected(const tat_world *w, uint32_t index, tat_infected_view *out) {
    for (uint32_t slot = 0; slot < w->s.slots_used; slot++) {
        const infected *in = &w->inf[slot];
        if (!in->alive || index-- > 0) continue;
        infected_position(w, in, &out->x, &out->y);
        out->hx = in->hx;
        out->hy = in->hy;
        out->health = infected_health_now(w, in);
        out->field = in->field;
        out->target = in->target;
        out->mode = (tat_infected_mode)in->mode;
        out->biased = in->biased;
        return true;
    }
    return false;
}

/* === Validity of actions (Table 6.2) ======================================= */

static int target_field(const tat_world *w) { return TAT_FIELD(w->s.target_x, w->s.target_y); }

static bool can_build(const tat_world *w, tat_building_type type) {
    int f = target_field(w);
    return w->s.gold >= TAT_BUILDING_COST[type] && w->s.fields[f].type == TAT_NO_BUILDING &&
           w->s.infected_on[f] == 0 && f != TAT_SPAWNER_FIELD;
}

bool tat_world_action_valid(const tat_world *w, unsigned action) {
    if (w->s.terminal || w->s.truncated) return false;
    const building *b = &w->s.fields[target_field(w)];
    switch (action) {
    case TAT_ACT_IDLE: return true;
    case TAT_ACT_X_MINUS: return w->s.target_x > 0;
    case TAT_ACT_X_PLUS: return w->s.target_x < TAT_MAP_SIZE - 1;
    case TAT_ACT_Y_MINUS: return w->s.target_y > 0;
    case TAT_ACT_Y_PLUS: return w->s.target_y < TAT_MAP_SIZE - 1;
    case TAT_ACT_BUILD_HOUSE: return can_build(w, TAT_HOUSE);
    case TAT_ACT_BUILD_TURRET: return can_build(w, TAT_TURRET);
    case TAT_ACT_BUILD_TESLA: return can_build(w, TAT_TESLA);
    case TAT_ACT_BUILD_WALL: return can_build(w, TAT_WALL);
    case TAT_ACT_REMOVE:
        return b->type != TAT_NO_BUILDING && b->type != TAT_MAIN && b->pursuers == 0;
    default: return false;
    }
}

uint16_t tat_world_valid_actions(const tat_world *w) {
    uint16_t mask = 0;
    for (unsigned a = 0; a < TAT_ACTIONS; a++)
        if (tat_world_action_valid(w, a)) mask |= (uint16_t)(1u << a);
    return mask;
}

/* Carry out a valid action at the current time. */
void world_apply_action(tat_world *w, tat_rng *rng, unsigned action) {
    int f = target_field(w);
    switch (action) {
    case TAT_ACT_X_MINUS: w->s.target_x--; break;
    case TAT_ACT_X_PLUS: w->s.target_x++; break;
    case TAT_ACT_Y_MINUS: w->s.target_y--; break;
    case TAT_ACT_Y_PLUS: w->s.target_y++; break;
    case TAT_ACT_BUILD_HOUSE:
    case TAT_ACT_BUILD_TURRET:
    case TAT_ACT_BUILD_TESLA:
    case TAT_ACT_BUILD_WALL: {
        tat_building_type type = (tat_building_type)(TAT_HOUSE + (action - TAT_ACT_BUILD_HOUSE));
        w->s.gold -= TAT_BUILDING_COST[type];
        building_place(w, rng, f, type, 0);
        break;
    }
    case TAT_ACT_REMOVE: building_remove(w, rng, f); break;
    default: break;
    }
}
