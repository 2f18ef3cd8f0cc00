/* Fixtures: build a world's state directly, for the tests and the benchmarks.
 *
 * Not part of libtat (the Makefile links fixtures.c into the tests and benchmarks only),
 * as Lua keeps ltests.c out of its library: tat-server cannot put a building for free. */
#ifndef TAT_FIXTURES_H
#define TAT_FIXTURES_H

#include <stdbool.h>

#include "rng.h"
#include "world.h"

/* Place a building as if built now (no gold is spent; infected react, power is
 * recomputed, turrets pick their targets from rng). health <= 0 means full health.
 * False if the field is taken, is the spawner's, or type is not a building. */
bool tat_world_put_building(tat_world *world, tat_rng *rng, int field, tat_building_type type, double health);
/* Spawn one infected at (x, y) as a spawner (biased) or a destroyed building
 * (uniform) would: it charges the closest building it sees or starts roaming. */
bool tat_world_spawn_infected(tat_world *world, tat_rng *rng, double x, double y, bool biased);
/* Set a building's current health (0 < health <= max), the main building's too. */
bool tat_world_set_health(tat_world *world, int field, double health);
void tat_world_set_gold(tat_world *world, double gold);
bool tat_world_set_target(tat_world *world, int x, int y);

#endif
