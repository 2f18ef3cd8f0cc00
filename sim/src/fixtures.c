/* Fixtures (fixtures.h): tests and benchmarks build states directly. */
#include "fixtures.h"

#include "world_internal.h"

bool tat_world_put_building(tat_world *w, tat_rng *rng, int field, tat_building_type type, double health) {
    if (field < 0 || field >= TAT_FIELDS || field == TAT_SPAWNER_FIELD) return false;
    if (type >= TAT_BUILDING_TYPES || w->s.fields[field].type != TAT_NO_BUILDING) return false;
    if (type == TAT_MAIN) return false; /* unique, placed by reset */
    building_place(w, rng, field, type, health);
    return true;
}

bool tat_world_spawn_infected(tat_world *w, tat_rng *rng, double x, double y, bool biased) {
    if (!(x >= 0 && x < TAT_MAP_SIZE && y >= 0 && y < TAT_MAP_SIZE)) return false;
    return infected_spawn(w, rng, x, y, biased) >= 0;
}

bool tat_world_set_health(tat_world *w, int field, double health) {
    if (field < 0 || field >= TAT_FIELDS) return false;
    building *b = &w->s.fields[field];
    if (b->type == TAT_NO_BUILDING || !(health > 0) || health > TAT_BUILDING_MAX_HEALTH[b->type])
        return false;
    b->health = health;
    b->health_t = w->s.time;
    building_add_attacker(w, field, 0); /* reschedules its destruction */
    return true;
}

void tat_world_set_gold(tat_world *w, double gold) { w->s.gold = gold; }

bool tat_world_set_target(tat_world *w, int x, int y) {
    if (x < 0 || x >= TAT_MAP_SIZE || y < 0 || y >= TAT_MAP_SIZE) return false;
    w->s.target_x = x;
    w->s.target_y = y;
    return true;
}
