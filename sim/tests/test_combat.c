/* test_combat.c — combat timing, turrets (2 s per infected at 50 dps, a target drawn
 * uniformly from the range), the §6.8 example in a real world, the powering graph and
 * the geometric spawn counts. */
#include "test.h"
#include "worlds.h"

TEST(one_infected_destroys_a_house_in_five_seconds) {
    test_world tw;
    tw_open(&tw, 0.5, 1);
    int house = TAT_FIELD(1, 12);
    ASSERT(tat_world_put_building(tw.world, &tw.rng, house, TAT_HOUSE, 0));
    ASSERT(tw_spawn(&tw, 0.96, 12.5, true)); /* field [0, 12], inside the square */
    ASSERT_EQ_INT(tw.world->inf[0].mode, TAT_INF_ATTACKING);
    tw_idle(&tw, 9);
    ASSERT_NEAR(tw_health(&tw, house), 10, 1e-9); /* 100 − 4.5 s · 20 */
    tw_idle(&tw, 1);
    ASSERT_EQ_INT(tat_world_building(tw.world, house, NULL), TAT_NO_BUILDING);
    tw_close(&tw);
}

TEST(two_attackers_double_the_damage) {
    test_world tw;
    tw_open(&tw, 0.5, 1);
    int house = TAT_FIELD(1, 12);
    ASSERT(tat_world_put_building(tw.world, &tw.rng, house, TAT_HOUSE, 0));
    ASSERT(tw_spawn(&tw, 0.96, 12.5, true));
    ASSERT(tw_spawn(&tw, 1.5, 11.96, true));
    tw_idle(&tw, 4);
    ASSERT_NEAR(tw_health(&tw, house), 20, 1e-9);
    tw_idle(&tw, 1);
    ASSERT_EQ_INT(tat_world_building(tw.world, house, NULL), TAT_NO_BUILDING);
    tw_close(&tw);
}

/* §6.8, ten seconds earlier so that no wave comes near: A attacks Z (400 hp) at
 * t = 0 → destruction at 20; B joins at t = 2 (360 hp) → 11; a turret placed at t = 6
 * kills B at t = 8 (100 hp at 50 dps) with Z at 120 → 14. */
TEST(section_6_8_destruction_event_moves_in_a_world) {
    test_world tw;
    tw_open(&tw, 1.0, 1);
    int z = TAT_FIELD(1, 12);
    ASSERT(tat_world_put_building(tw.world, &tw.rng, z, TAT_WALL, 0));
    ASSERT(tat_world_set_health(tw.world, z, 400));
    ASSERT(tw_spawn(&tw, 0.96, 12.5, true)); /* A on [0, 12] */
    ASSERT_NEAR(heap_time_of(&tw.world->events, TAG_DESTROY(z)), 20, 1e-9);
    tw_idle(&tw, 2);
    ASSERT(tw_spawn(&tw, 2.04, 12.5, true)); /* B on [2, 12] */
    ASSERT_NEAR(heap_time_of(&tw.world->events, TAG_DESTROY(z)), 11, 1e-9);
    tw_idle(&tw, 4);
    /* [5, 12] is powered by the main building; its range holds [2, 12] but not [0, 12]. */
    ASSERT(tat_world_put_building(tw.world, &tw.rng, TAT_FIELD(5, 12), TAT_TURRET, 0));
    ASSERT_EQ_INT(tw.world->s.fields[TAT_FIELD(5, 12)].turret_target, 1);
    tw_idle(&tw, 2);
    ASSERT_EQ_INT(tat_world_infected_total(tw.world), 6); /* B died; the t = 5 wave of 5 */
    ASSERT_NEAR(tw_health(&tw, z), 120, 1e-9);
    ASSERT_NEAR(heap_time_of(&tw.world->events, TAG_DESTROY(z)), 14, 1e-9);
    tw_idle(&tw, 5);
    ASSERT_NEAR(tw_health(&tw, z), 20, 1e-9);
    tw_idle(&tw, 1);
    ASSERT_EQ_INT(tat_world_building(tw.world, z, NULL), TAT_NO_BUILDING);
    tw_close(&tw);
}

TEST(a_turret_kills_an_infected_every_two_seconds) {
    test_world tw;
    tw_open(&tw, 0.5, 1);
    int turret = TAT_FIELD(3, 12);
    ASSERT(tat_world_put_building(tw.world, &tw.rng, turret, TAT_TURRET, 0));
    ASSERT(tat_world_powered(tw.world, turret));
    ASSERT(tw_spawn(&tw, 0.5, 12.5, true)); /* [0, 12]: 3 fields away, in range */
    ASSERT(tw_spawn(&tw, 0.5, 11.5, true));
    tw_idle(&tw, 2);
    ASSERT_EQ_INT(tat_world_infected_total(tw.world), 2);
    tw_idle(&tw, 2);
    ASSERT_EQ_INT(tat_world_infected_total(tw.world), 1);
    tw_idle(&tw, 2);
    tat_infected_view v;
    ASSERT(tat_world_infected(tw.world, 0, &v));
    ASSERT_NEAR(v.health, 50, 1e-6);
    tw_idle(&tw, 2);
    ASSERT_EQ_INT(tat_world_infected_total(tw.world), 0);
    tw_close(&tw);
}

TEST(an_unpowered_turret_idles) {
    test_world tw;
    tw_open(&tw, 1.0, 1);
    int turret = TAT_FIELD(1, 1);
    ASSERT(tat_world_put_building(tw.world, &tw.rng, turret, TAT_TURRET, 0));
    ASSERT(!tat_world_powered(tw.world, turret));
    ASSERT(tw_spawn(&tw, 2.5, 2.5, true));
    tw_idle(&tw, 3);
    tat_infected_view v;
    ASSERT(tat_world_infected(tw.world, 0, &v));
    ASSERT_NEAR(v.health, 100, 0);
    tw_close(&tw);
}

/* Infected on four fields of the range of a turret at [6, 8] (powered by the main
 * building), the last field holding three: [6, 5] is first in (dy, dx) order and the
 * old "first field of the range" rule always took it. The turret is placed last and
 * picks with the trial's own seed: every infected must come out 1/6 of the time. */
static const int PICK_FIELDS[][3] = {{6, 5, 1}, {3, 8, 1}, {9, 8, 1}, {7, 10, 3}};
enum { PICK_CANDIDATES = 6 };

static int32_t turret_pick(test_world *tw, uint64_t seed) {
    int turret = TAT_FIELD(6, 8);
    tat_world_reset(tw->world);
    for (int i = 0; i < 4; i++)
        for (int k = 0; k < PICK_FIELDS[i][2]; k++)
            if (!tw_spawn(tw, PICK_FIELDS[i][0] + 0.5, PICK_FIELDS[i][1] + 0.5, false)) return -2;
    tat_rng pick;
    tat_rng_seed(&pick, seed);
    if (!tat_world_put_building(tw->world, &pick, turret, TAT_TURRET, 0)) return -2;
    if (!tat_world_powered(tw->world, turret)) return -2;
    return tw->world->s.fields[turret].turret_target;
}

TEST(a_turret_picks_uniformly_among_every_infected_in_range) {
    enum { TRIALS = 12000 };
    test_world tw;
    tw_open(&tw, 1.0, 3);
    int count[PICK_CANDIDATES] = {0};
    for (uint64_t trial = 0; trial < TRIALS; trial++) {
        int32_t slot = turret_pick(&tw, 1000 + trial);
        ASSERT(slot >= 0 && slot < PICK_CANDIDATES); /* slots 0..5 in spawn order after reset */
        ASSERT_EQ_INT(tw.world->inf[slot].turrets, 1);
        count[slot]++;
    }
    double p = 1.0 / PICK_CANDIDATES, sigma = sqrt(TRIALS * p * (1 - p));
    for (int c = 0; c < PICK_CANDIDATES; c++) ASSERT_NEAR(count[c], TRIALS * p, 5 * sigma);
    tw_close(&tw);
}

/* One infected in range: taken without a draw, so the stream is untouched. */
TEST(a_single_candidate_draws_nothing) {
    test_world tw;
    tw_open(&tw, 1.0, 3);
    int turret = TAT_FIELD(6, 8);
    ASSERT(tw_spawn(&tw, 3.5, 8.5, false));
    tat_rng pick, before;
    tat_rng_seed(&pick, 42);
    before = pick;
    ASSERT(tat_world_put_building(tw.world, &pick, turret, TAT_TURRET, 0));
    ASSERT_EQ_INT(tw.world->s.fields[turret].turret_target, 0);
    ASSERT(pick.s[0] == before.s[0] && pick.s[1] == before.s[1]);
    tw_close(&tw);
}

/* The target dies: the turret draws again among those left, here three infected
 * sharing one field, each of which must come up. */
TEST(after_a_kill_the_turret_draws_among_those_left) {
    enum { TRIALS = 3000 };
    test_world tw;
    tw_open(&tw, 0.5, 3);
    int turret = TAT_FIELD(6, 8), count[3] = {0};
    for (uint64_t trial = 0; trial < TRIALS; trial++) {
        tat_world_reset(tw.world);
        tat_rng_seed(&tw.rng, 77 + trial);
        ASSERT(tw_spawn(&tw, 6.5, 5.5, false)); /* slot 0, alone in range: the first target */
        ASSERT(tat_world_put_building(tw.world, &tw.rng, turret, TAT_TURRET, 0));
        ASSERT_EQ_INT(tw.world->s.fields[turret].turret_target, 0);
        for (int k = 0; k < 3; k++) ASSERT(tw_spawn(&tw, 7.5, 10.5, false)); /* slots 1..3 */
        ASSERT_EQ_INT(tw.world->s.fields[turret].turret_target, 0);
        tw_idle(&tw, 4); /* slot 0 dies at t = 2 */
        int32_t slot = tw.world->s.fields[turret].turret_target;
        ASSERT(!tw.world->inf[0].alive);
        ASSERT(slot >= 1 && slot <= 3);
        count[slot - 1]++;
    }
    double p = 1.0 / 3, sigma = sqrt(TRIALS * p * (1 - p));
    for (int c = 0; c < 3; c++) ASSERT_NEAR(count[c], TRIALS * p, 5 * sigma);
    tw_close(&tw);
}

/* main [6, 11] → tesla [6, 6] → tesla [6, 1] (each 25 ≤ 29 apart) powers [2, 0],
 * which neither the main building nor the first tesla reaches. */
TEST(a_tesla_chain_carries_power_and_loses_it) {
    test_world tw;
    tw_open(&tw, 1.0, 1);
    int t1 = TAT_FIELD(6, 6), t2 = TAT_FIELD(6, 1), far = TAT_FIELD(2, 0), turret = TAT_FIELD(2, 1);
    ASSERT(!tat_world_powered(tw.world, t1 - 13));
    ASSERT(tat_world_put_building(tw.world, &tw.rng, t2, TAT_TESLA, 0));
    ASSERT(!tat_world_powered(tw.world, far)); /* t2 alone is not connected */
    ASSERT(tat_world_put_building(tw.world, &tw.rng, turret, TAT_TURRET, 0));
    ASSERT(!tw.world->s.fields[turret].powered);
    ASSERT(tat_world_put_building(tw.world, &tw.rng, t1, TAT_TESLA, 0));
    ASSERT(tat_world_powered(tw.world, far));
    ASSERT(tw.world->s.fields[turret].powered);
    ASSERT(tw_spawn(&tw, 0.5, 2.5, true)); /* sees the turret, is in its range */
    ASSERT_EQ_INT(tw.world->s.fields[turret].turret_target, 0);
    ASSERT(tat_world_set_target(tw.world, 6, 6));
    ASSERT(!tw_step(&tw, TAT_ACT_REMOVE).rejected); /* t1 goes: the chain breaks */
    ASSERT(!tat_world_powered(tw.world, far));
    ASSERT(!tw.world->s.fields[turret].powered);
    ASSERT_EQ_INT(tw.world->s.fields[turret].turret_target, -1);
    ASSERT_EQ_INT(tw.world->inf[0].turrets, 0);
    tw_close(&tw);
}

/* Destroy a nearly dead building of each type many times and count who comes out:
 * mean c_b (Table 6.1), P(0) = 1 / (1 + c_b). */
TEST(destruction_spawns_geometric_counts_with_mean_c_b) {
    enum { TRIALS = 20000 };
    tat_building_type types[] = {TAT_HOUSE, TAT_TURRET, TAT_TESLA, TAT_WALL};
    test_world tw;
    tw_open(&tw, 0.1, 9);
    for (int t = 0; t < 4; t++) {
        double c = TAT_BUILDING_SPAWN_MEAN[types[t]], sum = 0, zeros = 0;
        for (int i = 0; i < TRIALS; i++) {
            tat_world_reset(tw.world);
            ASSERT(tat_world_put_building(tw.world, &tw.rng, TAT_FIELD(1, 1), types[t], 1));
            ASSERT(tw_spawn(&tw, 1.5, 0.96, true));
            tw_idle(&tw, 1);
            ASSERT_EQ_INT(tat_world_building(tw.world, TAT_FIELD(1, 1), NULL), TAT_NO_BUILDING);
            double spawned = tat_world_infected_total(tw.world) - 1.0;
            sum += spawned;
            zeros += spawned == 0;
        }
        double sigma = sqrt(c * (1 + c) / TRIALS);
        ASSERT_NEAR(sum / TRIALS, c, 5 * sigma);
        ASSERT_NEAR(zeros / TRIALS, 1 / (1 + c), 0.02);
    }
    tw_close(&tw);
}

int main(void) { return RUN_TESTS(); }
