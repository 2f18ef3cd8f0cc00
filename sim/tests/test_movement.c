/* test_movement.c — the infected's movement: the bias distribution of Algorithm 6.1,
 * roam steps of Algorithm 6.2 (length, reflection, the 1 s wait), charge headings on
 * the 0.55 square, and the target choices of Algorithm 6.3. */
#include "test.h"
#include "worlds.h"

enum { SAMPLES = 40000, SECTORS = 8 };

/* P(offset k from the focus index) straight from Algorithm 6.1, p = 256, e = 0.8. */
static void expected_bias(double prob[256]) {
    double sum = 0;
    for (int k = 0; k < 256; k++) {
        prob[k] = (1 - 0.64) / (1 - 0.8 * cos(TAT_TAU * k / 256));
        sum += prob[k];
    }
    for (int k = 0; k < 256; k++) prob[k] /= sum;
}

/* Spawn SAMPLES infected at (x, y); histogram the angle index of their first heading
 * relative to `focus`, in SECTORS sectors centred on offsets 0, 32, 64, … */
static void heading_sectors(bool biased, double x, double y, int focus, double *sector, double *mean_r) {
    test_world tw;
    tw_open(&tw, 1.0, 42);
    double r_sum = 0;
    for (int i = 0; i < SECTORS; i++) sector[i] = 0;
    for (int i = 0; i < SAMPLES; i++) {
        tw_spawn(&tw, x, y, biased);
        infected *in = tw_last_infected(&tw);
        double dx = in->hx - x, dy = in->hy - y;
        r_sum += sqrt(dx * dx + dy * dy);
        int index = (int)lround(atan2(dy, dx) * 256 / TAT_TAU);
        int k = ((index - focus) % 256 + 256 + 16) % 256;
        sector[k / 32] += 1.0 / SAMPLES;
    }
    *mean_r = r_sum / SAMPLES;
    tw_close(&tw);
}

TEST(bias_distribution_matches_algorithm_6_1) {
    double prob[256], expected[SECTORS] = {0}, sector[SECTORS], mean_r;
    expected_bias(prob);
    for (int k = 0; k < 256; k++) expected[((k + 16) % 256) / 32] += prob[k];
    ASSERT_NEAR(prob[0] / prob[128], 9.0, 1e-9); /* (1 + e) / (1 − e) */
    /* At (6.5, 5.5) the main building's centre (6.5, 11.5) is straight ahead along
     * +y: α_f = π/2, focus index 64. Nothing is in view, so it roams. */
    heading_sectors(true, 6.5, 5.5, 64, sector, &mean_r);
    for (int s = 0; s < SECTORS; s++) {
        double sigma = sqrt(expected[s] * (1 - expected[s]) / SAMPLES);
        ASSERT_NEAR(sector[s], expected[s], 5 * sigma + 1e-4);
    }
    ASSERT(sector[0] > 6 * sector[4]); /* towards the main building, rarely away */
}

TEST(uniform_bias_for_former_occupants) {
    double sector[SECTORS], mean_r;
    heading_sectors(false, 6.5, 5.5, 0, sector, &mean_r);
    double sigma = sqrt(0.125 * 0.875 / SAMPLES);
    for (int s = 0; s < SECTORS; s++) ASSERT_NEAR(sector[s], 0.125, 5 * sigma);
}

TEST(roam_steps_are_between_two_and_three_units) {
    test_world tw;
    tw_open(&tw, 1.0, 3);
    double sum = 0;
    for (int i = 0; i < SAMPLES; i++) {
        tw_spawn(&tw, 6.5, 5.5, i % 2);
        infected *in = tw_last_infected(&tw);
        double r = hypot(in->hx - 6.5, in->hy - 5.5);
        ASSERT(r >= 2 - 1e-5 && r <= 3 + 1e-5);
        sum += r;
    }
    ASSERT_NEAR(sum / SAMPLES, 2.5, 0.01); /* U(2, 3) */
    tw_close(&tw);
}

TEST(roam_reflects_at_the_borders) {
    test_world tw;
    tw_open(&tw, 1.0, 5);
    for (int i = 0; i < 5000; i++) {
        double x = (i % 2) ? 0.2 : 12.9, y = (i % 3) ? 12.8 : 0.1;
        tw_spawn(&tw, x, y, false);
        infected *in = tw_last_infected(&tw);
        ASSERT(in->hx >= 0 && in->hx < 13 && in->hy >= 0 && in->hy < 13);
        double r = hypot(in->hx - (float)x, in->hy - (float)y);
        ASSERT(r >= 2 - 1e-4 && r <= 3 + 1e-4);
    }
    tw_close(&tw);
}

TEST(walk_then_wait_one_second_then_walk_again) {
    test_world tw;
    tw_open(&tw, 0.01, 11);
    tw_spawn(&tw, 6.5, 5.5, true);
    infected *in = &tw.world->inf[0];
    double r = hypot(in->hx - 6.5, in->hy - 5.5);
    while (in->mode == TAT_INF_WALKING && tat_world_time(tw.world) < 4) tw_step(&tw, 0);
    ASSERT_EQ_INT(in->mode, TAT_INF_WAITING);
    ASSERT_NEAR(tat_world_time(tw.world), r, 0.0101);
    double arrived = tat_world_time(tw.world), x = in->x, y = in->y;
    while (in->mode == TAT_INF_WAITING && tat_world_time(tw.world) < 6) tw_step(&tw, 0);
    ASSERT_EQ_INT(in->mode, TAT_INF_WALKING);
    ASSERT_NEAR(tat_world_time(tw.world) - arrived, 1.0, 0.0101);
    ASSERT_NEAR(in->x, x, 0.02);
    ASSERT_NEAR(in->y, y, 0.02);
    tw_close(&tw);
}

/* Charging heads for the crossing of segment (infected → centre) and the square. */
TEST(charge_headings_on_the_square) {
    struct { double x, y; int bx, by; double hx, hy; } cases[] = {
        {6.5, 2.5, 6, 6, 6.5, 5.95},   /* straight down onto the top side */
        {2.5, 2.5, 4, 4, 3.95, 3.95},  /* diagonal: the corner */
        {1.3, 2.9, 3, 4, 2.95, 4.1},   /* d = (−2.2, −1.6): s = 0.55 / 2.2 */
        {10.5, 8.5, 8, 7, 9.05, 7.775}, /* d = (2, 1): s = 0.275 */
    };
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        test_world tw;
        tw_open(&tw, 1.0, 1);
        ASSERT(tat_world_put_building(tw.world, &tw.rng, TAT_FIELD(cases[i].bx, cases[i].by), TAT_WALL, 0));
        ASSERT(tw_spawn(&tw, cases[i].x, cases[i].y, true));
        infected *in = tw_last_infected(&tw);
        ASSERT_EQ_INT(in->mode, TAT_INF_CHARGING);
        ASSERT_EQ_INT(in->target, TAT_FIELD(cases[i].bx, cases[i].by));
        ASSERT_NEAR(in->hx, cases[i].hx, 1e-5);
        ASSERT_NEAR(in->hy, cases[i].hy, 1e-5);
        tw_close(&tw);
    }
}

TEST(arrival_at_the_square_starts_the_attack) {
    test_world tw;
    tw_open(&tw, 0.5, 1);
    ASSERT(tat_world_put_building(tw.world, &tw.rng, TAT_FIELD(6, 6), TAT_WALL, 0));
    ASSERT(tw_spawn(&tw, 6.5, 2.5, true)); /* 3.45 units from its heading */
    tw_idle(&tw, 7);                       /* t = 3.5 */
    ASSERT_EQ_INT(tw.world->inf[0].mode, TAT_INF_ATTACKING);
    ASSERT_NEAR(tw_health(&tw, TAT_FIELD(6, 6)), 500 - 20 * 0.05, 1e-4);
    tw_close(&tw);
}

TEST(new_building_closer_than_the_target_is_charged) {
    test_world tw;
    tw_open(&tw, 1.0, 1);
    ASSERT(tat_world_put_building(tw.world, &tw.rng, TAT_FIELD(6, 6), TAT_WALL, 0));
    ASSERT(tw_spawn(&tw, 6.5, 2.5, true));
    infected *in = &tw.world->inf[0];
    ASSERT_EQ_INT(in->target, TAT_FIELD(6, 6));
    ASSERT(tat_world_put_building(tw.world, &tw.rng, TAT_FIELD(2, 2), TAT_WALL, 0)); /* farther */
    ASSERT_EQ_INT(in->target, TAT_FIELD(6, 6));
    ASSERT(tat_world_put_building(tw.world, &tw.rng, TAT_FIELD(7, 4), TAT_WALL, 0)); /* closer */
    ASSERT_EQ_INT(in->target, TAT_FIELD(7, 4));
    ASSERT_EQ_INT(tw.world->s.fields[TAT_FIELD(6, 6)].pursuers, 0);
    ASSERT_EQ_INT(tw.world->s.fields[TAT_FIELD(7, 4)].pursuers, 1);
    tw_close(&tw);
}

TEST(target_destroyed_charge_the_closest_else_roam_at_once) {
    test_world tw;
    tw_open(&tw, 0.25, 1);
    int near = TAT_FIELD(2, 2), far = TAT_FIELD(4, 4);
    ASSERT(tat_world_put_building(tw.world, &tw.rng, near, TAT_HOUSE, 0));
    ASSERT(tat_world_put_building(tw.world, &tw.rng, far, TAT_HOUSE, 0));
    ASSERT(tat_world_set_health(tw.world, near, 5));
    ASSERT(tw_spawn(&tw, 2.5, 1.96, true)); /* inside near's square: attacks */
    infected *in = &tw.world->inf[0];
    ASSERT_EQ_INT(in->mode, TAT_INF_ATTACKING);
    tw_idle(&tw, 1); /* 5 hp at 20 dps: gone at 0.25 s */
    ASSERT_EQ_INT(tat_world_building(tw.world, near, NULL), TAT_NO_BUILDING);
    in = &tw.world->inf[0];
    ASSERT_EQ_INT(in->target, far);
    ASSERT_EQ_INT(in->mode, TAT_INF_CHARGING);
    /* Now destroy `far` while charging: nothing else in view → a heading at once. */
    ASSERT(tat_world_set_health(tw.world, far, 1e-3));
    int32_t s2 = -1;
    tw_spawn(&tw, 4.5, 3.96, true);
    for (uint32_t s = 1; s < tw.world->s.slots_used; s++)
        if (tw.world->inf[s].alive && tw.world->inf[s].mode == TAT_INF_ATTACKING) s2 = (int32_t)s;
    ASSERT(s2 > 0);
    tw_idle(&tw, 1);
    ASSERT_EQ_INT(tat_world_building(tw.world, far, NULL), TAT_NO_BUILDING);
    in = &tw.world->inf[0];
    ASSERT_EQ_INT(in->target, -1);
    ASSERT_EQ_INT(in->mode, TAT_INF_WALKING);
    tw_close(&tw);
}

/* Far from every building a walk queues only its arrival; a building placed where it
 * now watches the rest of the way turns the crossings back on, and the walker charges
 * the moment the building comes into view. */
TEST(quiet_walks_wake_when_a_building_watches) {
    test_world tw;
    tw_open(&tw, 0.05, 21);
    ASSERT(tw_spawn(&tw, 6.5, 0.5, false)); /* the main building at [6, 11] is far away */
    infected *in = &tw.world->inf[0];
    ASSERT(in->quiet);
    ASSERT_EQ_INT(in->pending, PENDING_ARRIVE);
    tw_idle(&tw, 1);
    int hx = (int)floor(in->hx), hy = (int)floor(in->hy);
    int wall = TAT_FIELD(hx, hy < 7 ? hy + 5 : hy - 5); /* watches the heading's field */
    ASSERT(tat_world_put_building(tw.world, &tw.rng, wall, TAT_WALL, 0));
    ASSERT(!in->quiet || in->target == wall);
    for (int i = 0; i < 200 && in->target < 0; i++) {
        ASSERT(dist2_fields(in->field, wall) > VISION_R2); /* unseen until it charges */
        tw_idle(&tw, 1);
    }
    ASSERT_EQ_INT(in->target, wall);
    tw_close(&tw);
}

int main(void) { return RUN_TESTS(); }
