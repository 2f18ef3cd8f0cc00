/* test_invariants.c — whole episodes under a random valid policy, checking after
 * every step the invariants the rules imply; determinism under a seed; save/restore
 * reproducing the saved state while the futures differ. */
#include "test.h"
#include "worlds.h"

/* Returns NULL when every invariant holds, else what broke. */
static const char *check_invariants(const tat_world *w) {
    const world_state *s = &w->s;
    uint32_t on_fields = 0, attackers[TAT_FIELDS] = {0}, pursuers[TAT_FIELDS] = {0}, turrets[4096] = {0};
    for (int f = 0; f < TAT_FIELDS; f++) on_fields += s->infected_on[f];
    if (on_fields != s->alive_count) return "field counts do not add up to the infected";
    if (!(s->gold >= 0)) return "negative gold";
    for (uint32_t slot = 0; slot < s->slots_used; slot++) {
        const infected *in = &w->inf[slot];
        if (!in->alive) continue;
        double x, y;
        infected_position(w, in, &x, &y);
        if (!(x >= -1e-4 && x < 13 + 1e-4 && y >= -1e-4 && y < 13 + 1e-4)) return "infected off the map";
        int fx = TAT_FIELD_X(in->field), fy = TAT_FIELD_Y(in->field);
        if (x < fx - 1e-3 || x > fx + 1 + 1e-3 || y < fy - 1e-3 || y > fy + 1 + 1e-3) return "field does not match position";
        if (infected_health_now(w, in) < -1e-6) return "a dead infected lives";
        if (in->target < 0) {
            if (in->mode == TAT_INF_CHARGING || in->mode == TAT_INF_ATTACKING) return "charging nothing";
            if (closest_visible_building(w, in) >= 0) return "an infected without target sees a building";
            continue;
        }
        const building *b = &s->fields[in->target];
        if (b->type == TAT_NO_BUILDING) return "target is gone";
        pursuers[in->target]++;
        if (in->mode == TAT_INF_ATTACKING) {
            attackers[in->target]++;
            double dx = fabs(x - field_centre_x(in->target)), dy = fabs(y - field_centre_y(in->target));
            if (fmax(dx, dy) > CHARGE_HALF_SIDE + 1e-4) return "attacking from outside the square";
        } else if (in->mode != TAT_INF_CHARGING) return "roaming with a target";
    }
    for (int i = 0; i < s->building_count; i++) {
        int f = s->building_list[i];
        const building *b = &s->fields[f];
        if (b->attackers != attackers[f] || b->pursuers != pursuers[f]) return "building's combat counts are wrong";
        if (building_health_now(w, f) < -1e-6) return "a destroyed building stands";
        if (b->type != TAT_TURRET) continue;
        if (b->turret_target >= 0) {
            const infected *in = &w->inf[b->turret_target];
            if (!in->alive) return "turret shoots the dead";
            if (!b->powered) return "unpowered turret shoots";
            if (dist2_fields(f, in->field) > TURRET_R2) return "turret shoots out of range";
            if (b->turret_target < 4096) turrets[b->turret_target]++;
        } else if (b->powered) {
            for (uint32_t slot = 0; slot < s->slots_used; slot++)
                if (w->inf[slot].alive && dist2_fields(f, w->inf[slot].field) <= TURRET_R2) return "idle turret ignores an infected";
        }
    }
    for (uint32_t slot = 0; slot < s->slots_used && slot < 4096; slot++)
        if (w->inf[slot].alive && w->inf[slot].turrets != turrets[slot]) return "infected's turret count is wrong";
    return NULL;
}

static unsigned random_valid_action(const tat_world *w, tat_rng *policy) {
    uint16_t mask = tat_world_valid_actions(w);
    unsigned valid[TAT_ACTIONS], n = 0;
    for (unsigned a = 0; a < TAT_ACTIONS; a++)
        if (mask & (1u << a)) valid[n++] = a;
    return n ? valid[tat_rng_next(policy) % n] : 0;
}

TEST(invariants_hold_through_random_episodes) {
    test_world tw;
    tw_open(&tw, 1.0, 2024);
    tat_rng policy;
    tat_rng_seed(&policy, 99);
    long steps = 0;
    for (int episode = 0; episode < 1500; episode++) {
        tat_world_reset(tw.world);
        if (episode % 3 == 2) tat_world_set_gold(tw.world, 3000); /* fortresses: long fights */
        while (!tat_world_terminal(tw.world) && !tat_world_truncated(tw.world)) {
            /* Odd episodes favour turrets, to get fights. */
            unsigned a = random_valid_action(tw.world, &policy);
            if (episode % 2 && tat_world_action_valid(tw.world, TAT_ACT_BUILD_TURRET)) a = TAT_ACT_BUILD_TURRET;
            ASSERT(!tw_step(&tw, a).rejected);
            steps++;
            if (tat_world_terminal(tw.world)) break; /* the main building is gone: over */
            const char *broken = check_invariants(tw.world);
            if (broken) FAIL_("episode %d, t = %g: %s", episode, tat_world_time(tw.world), broken);
        }
    }
    printf("  %ld steps checked\n", steps);
    tw_close(&tw);
}

/* A digest of everything observable, and of the infected's exact floats. */
static uint64_t digest(const tat_world *w) {
    uint64_t h = 1469598103934665603ULL;
#define MIX(v) do { double d_ = (double)(v); uint64_t u_; memcpy(&u_, &d_, 8); h = (h ^ u_) * 1099511628211ULL; } while (0)
    MIX(tat_world_time(w));
    MIX(tat_world_gold(w));
    for (int f = 0; f < TAT_FIELDS; f++) {
        double health = 0;
        MIX(tat_world_building(w, f, &health));
        MIX(health);
        MIX(tat_world_infected_on(w, f));
    }
    tat_infected_view v;
    for (uint32_t i = 0; tat_world_infected(w, i, &v); i++) {
        MIX(v.x); MIX(v.y); MIX(v.hx); MIX(v.hy); MIX(v.health); MIX(v.mode);
    }
#undef MIX
    return h;
}

static uint64_t play(uint64_t seed, int steps) {
    test_world tw;
    tw_open(&tw, 1.0, seed);
    tat_rng policy;
    tat_rng_seed(&policy, 5);
    for (int i = 0; i < steps && !tat_world_terminal(tw.world); i++)
        tw_step(&tw, random_valid_action(tw.world, &policy));
    uint64_t d = digest(tw.world);
    tw_close(&tw);
    return d;
}

TEST(same_seed_same_world_other_seed_other_world) {
    ASSERT(play(17, 40) == play(17, 40));
    ASSERT(play(17, 40) != play(18, 40));
}

TEST(restore_reproduces_the_saved_state_and_futures_differ) {
    test_world tw;
    tw_open(&tw, 1.0, 77);
    tw_idle(&tw, 12); /* 15 infected roaming */
    tat_world *slot = tat_world_new(&tw.params);
    ASSERT(tat_world_copy(slot, tw.world));
    uint64_t saved = digest(tw.world);
    uint64_t futures[20];
    int distinct = 0;
    for (int trial = 0; trial < 20; trial++) {
        ASSERT(tat_world_copy(tw.world, slot));
        ASSERT(digest(tw.world) == saved);
        tw_idle(&tw, 6);
        futures[trial] = digest(tw.world);
        int seen = 0;
        for (int j = 0; j < trial; j++) seen |= futures[j] == futures[trial];
        distinct += !seen;
    }
    ASSERT(distinct >= 19); /* the generator was not restored */
    tat_world_free(slot);
    tw_close(&tw);
}

TEST(a_thousand_episodes_with_save_and_restore) {
    tat_params p;
    tat_rng rng, policy;
    ASSERT(tat_params_init(&p, 1.0, 60));
    tat_rng_seed(&rng, 3);
    tat_rng_seed(&policy, 4);
    tat_world *w = tat_world_new(&p), *slot = tat_world_new(&p);
    for (int episode = 0; episode < 1000; episode++) {
        tat_world_reset(w);
        for (int i = 0; !tat_world_terminal(w) && !tat_world_truncated(w); i++) {
            if (i % 7 == 3) ASSERT(tat_world_copy(slot, w));
            if (i % 11 == 5) ASSERT(tat_world_copy(w, slot));
            tat_world_step(w, &rng, random_valid_action(w, &policy));
        }
    }
    tat_world_free(slot);
    tat_world_free(w);
}

int main(void) { return RUN_TESTS(); }
