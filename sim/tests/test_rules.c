/* test_rules.c — spawn waves, gold, the rasterised ranges and the validity table
 * (Table 6.2), with the expected numbers taken from the thesis. */
#include "test.h"
#include "worlds.h"

TEST(range_field_counts) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1, 1000));
    ASSERT_EQ_INT(p.vision_count, 97); /* fields within sqrt(29) of a central field */
    ASSERT_EQ_INT(p.turret_count, 37); /* fields within sqrt(10) */
    ASSERT(!tat_params_init(&p, 0, 1000));
    ASSERT(!tat_params_init(&p, 1, -1));
}

TEST(spawn_waves_five_at_t5_ten_more_at_t10) {
    test_world tw;
    tw_open(&tw, 1.0, 1);
    tw_idle(&tw, 4);
    ASSERT_EQ_INT(tat_world_infected_total(tw.world), 0);
    tw_idle(&tw, 1);
    ASSERT_NEAR(tat_world_time(tw.world), 5, 1e-12);
    ASSERT_EQ_INT(tat_world_infected_total(tw.world), 5);
    ASSERT_EQ_INT(tat_world_infected_on(tw.world, TAT_SPAWNER_FIELD), 5);
    tw_idle(&tw, 5);
    ASSERT_EQ_INT(tat_world_infected_total(tw.world), 15);
    tw_idle(&tw, 5);
    ASSERT_EQ_INT(tat_world_infected_total(tw.world), 30);
    tw_close(&tw);
}

TEST(gold_three_per_second_plus_two_per_house) {
    test_world tw;
    tw_open(&tw, 1.0, 1);
    ASSERT_NEAR(tat_world_gold(tw.world), 30, 1e-9);
    tw_idle(&tw, 1);
    ASSERT_NEAR(tat_world_gold(tw.world), 33, 1e-9);
    /* A house at t = 1 costs 10; the step then earns 3 + 2. */
    tat_step_result r = tw_step(&tw, TAT_ACT_BUILD_HOUSE);
    ASSERT(!r.rejected);
    ASSERT_NEAR(tat_world_gold(tw.world), 33 - 10 + 5, 1e-9);
    tw_step(&tw, TAT_ACT_X_PLUS);
    tw_step(&tw, TAT_ACT_BUILD_HOUSE);
    ASSERT_NEAR(tat_world_gold(tw.world), 28 + 5 - 10 + 7, 1e-9);
    tw_idle(&tw, 2);
    ASSERT_NEAR(tat_world_gold(tw.world), 30 + 14, 1e-9);
    tw_close(&tw);
}

TEST(reward_is_seconds_the_main_building_stood) {
    test_world tw;
    tw_open(&tw, 0.25, 1);
    tat_step_result r = tw_step(&tw, TAT_ACT_IDLE);
    ASSERT_NEAR(r.reward, 0.25, 1e-7);
    ASSERT(!r.rejected);
    tw_close(&tw);
}

static uint16_t bits(const unsigned *actions, int n) {
    uint16_t mask = 0;
    for (int i = 0; i < n; i++) mask |= (uint16_t)(1u << actions[i]);
    return mask;
}

TEST(validity_at_the_start) {
    test_world tw;
    tw_open(&tw, 1.0, 1);
    /* gold 30: house (10) and wall (20) affordable, turret (40) and tesla (50) not. */
    unsigned valid[] = {0, 1, 2, 3, 4, 5, 8};
    ASSERT_EQ_INT(tat_world_valid_actions(tw.world), bits(valid, 7));
    tw_close(&tw);
}

TEST(validity_of_moves_at_the_borders) {
    test_world tw;
    tw_open(&tw, 1.0, 1);
    ASSERT(tat_world_set_target(tw.world, 0, 0));
    ASSERT(!tat_world_action_valid(tw.world, TAT_ACT_X_MINUS));
    ASSERT(!tat_world_action_valid(tw.world, TAT_ACT_Y_MINUS));
    ASSERT(tat_world_action_valid(tw.world, TAT_ACT_X_PLUS));
    ASSERT(tat_world_action_valid(tw.world, TAT_ACT_Y_PLUS));
    ASSERT(tat_world_set_target(tw.world, 12, 12));
    ASSERT(!tat_world_action_valid(tw.world, TAT_ACT_X_PLUS));
    ASSERT(!tat_world_action_valid(tw.world, TAT_ACT_Y_PLUS));
    ASSERT(tat_world_action_valid(tw.world, TAT_ACT_X_MINUS));
    tat_step_result r = tw_step(&tw, TAT_ACT_X_PLUS);
    ASSERT(r.rejected);
    ASSERT_NEAR(tat_world_time(tw.world), 0, 0); /* a rejected input changes nothing */
    tw_close(&tw);
}

TEST(validity_of_building_and_removing) {
    test_world tw;
    tw_open(&tw, 1.0, 1);
    tat_world_set_gold(tw.world, 1000);
    ASSERT(tat_world_set_target(tw.world, 6, 0)); /* the spawner's field */
    for (unsigned a = TAT_ACT_BUILD_HOUSE; a <= TAT_ACT_BUILD_WALL; a++) ASSERT(!tat_world_action_valid(tw.world, a));
    ASSERT(tat_world_set_target(tw.world, 6, 11)); /* the main building */
    for (unsigned a = TAT_ACT_BUILD_HOUSE; a <= TAT_ACT_REMOVE; a++) ASSERT(!tat_world_action_valid(tw.world, a));
    ASSERT(tw_spawn(&tw, 2.5, 2.5, true)); /* sees no building: roams */
    ASSERT(tat_world_set_target(tw.world, 2, 2));
    for (unsigned a = TAT_ACT_BUILD_HOUSE; a <= TAT_ACT_BUILD_WALL; a++) ASSERT(!tat_world_action_valid(tw.world, a));
    ASSERT(tat_world_set_target(tw.world, 0, 12));
    ASSERT(tat_world_action_valid(tw.world, TAT_ACT_BUILD_TESLA));
    ASSERT(!tat_world_action_valid(tw.world, TAT_ACT_REMOVE));
    ASSERT(!tw_step(&tw, TAT_ACT_BUILD_WALL).rejected);
    ASSERT_NEAR(tat_world_gold(tw.world), 1000 - 20 + 3, 1e-9);
    ASSERT(tat_world_action_valid(tw.world, TAT_ACT_REMOVE)); /* nobody charges it */
    ASSERT(!tat_world_action_valid(tw.world, TAT_ACT_BUILD_HOUSE));
    ASSERT(!tw_step(&tw, TAT_ACT_REMOVE).rejected);
    ASSERT_EQ_INT(tat_world_building(tw.world, TAT_FIELD(0, 12), NULL), TAT_NO_BUILDING);
    ASSERT_NEAR(tat_world_gold(tw.world), 1000 - 20 + 6, 1e-9); /* no refund */
    tat_world_set_gold(tw.world, 9.99);
    ASSERT(!tat_world_action_valid(tw.world, TAT_ACT_BUILD_HOUSE));
    ASSERT(tw_step(&tw, 10).rejected);
    ASSERT(tw_step(&tw, 31).rejected);
    tw_close(&tw);
}

TEST(a_charged_building_cannot_be_removed) {
    test_world tw;
    tw_open(&tw, 1.0, 1);
    ASSERT(tat_world_put_building(tw.world, &tw.rng, TAT_FIELD(2, 6), TAT_WALL, 0));
    ASSERT(tw_spawn(&tw, 2.5, 2.5, true)); /* sees the wall 4 fields away: charges */
    ASSERT_EQ_INT(tw_last_infected(&tw)->target, TAT_FIELD(2, 6));
    ASSERT(tat_world_set_target(tw.world, 2, 6));
    ASSERT(!tat_world_action_valid(tw.world, TAT_ACT_REMOVE));
    tw_close(&tw);
}

TEST(nothing_is_valid_once_the_main_building_falls) {
    test_world tw;
    tw_open(&tw, 1.0, 1);
    ASSERT(tat_world_set_health(tw.world, TAT_MAIN_FIELD, 10));
    ASSERT(tw_spawn(&tw, 6.5, 10.96, true)); /* inside the 0.55 square: attacks at once */
    tat_step_result r = tw_step(&tw, TAT_ACT_IDLE);
    ASSERT(tat_world_terminal(tw.world));
    ASSERT_NEAR(r.reward, 0.5, 1e-6); /* 10 health at 20 dps */
    ASSERT_EQ_INT(tat_world_valid_actions(tw.world), 0);
    ASSERT(tw_step(&tw, TAT_ACT_IDLE).rejected);
    tat_world_reset(tw.world);
    ASSERT(!tat_world_terminal(tw.world));
    ASSERT_EQ_INT(tat_world_building(tw.world, TAT_MAIN_FIELD, NULL), TAT_MAIN);
    tw_close(&tw);
}

TEST(truncated_at_max_time) {
    tat_params p;
    tat_rng rng;
    ASSERT(tat_params_init(&p, 1.0, 3.0));
    tat_rng_seed(&rng, 1);
    tat_world *w = tat_world_new(&p);
    for (int i = 0; i < 3; i++) ASSERT(!tat_world_step(w, &rng, 0).rejected);
    ASSERT(tat_world_truncated(w));
    ASSERT(!tat_world_terminal(w));
    ASSERT(tat_world_step(w, &rng, 0).rejected);
    tat_world_free(w);
}

int main(void) { return RUN_TESTS(); }
