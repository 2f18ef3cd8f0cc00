/* test_rollout.c — the ROLLOUT input (docs/protocol.md): the reply is the unchanged
 * state with the return as its reward and the O flag; the world and the save slot are
 * untouched; the return is exactly what stepping the policy to the end with the same
 * stream sums, and the stream runs on by exactly those draws; the random policy plays
 * only valid actions; unknown policies are rejected; ended episodes return 0. */
#include "test.h"

#include "check.h"
#include "encode.h"
#include "rollout.h"
#include "session.h"
#include "worlds.h"

typedef struct {
    uint8_t bytes[TAT_MAX_OUTPUT_LEN];
    size_t len;
} msg;

static const uint8_t ROLLOUT_IDLE = TAT_INPUT(TAT_CTL_ROLLOUT, TAT_ROLLOUT_IDLE);     /* 0xa0 */
static const uint8_t ROLLOUT_RANDOM = TAT_INPUT(TAT_CTL_ROLLOUT, TAT_ROLLOUT_RANDOM); /* 0xa1 */

static void feed(tat_session *s, uint8_t in, msg *m) {
    bool close = false;
    m->len = tat_session_input(s, in, m->bytes, &close);
}

static msg encode(const tat_world *w, uint8_t flags) {
    msg m;
    m.len = tat_encode_state(w, 0.0f, flags, m.bytes);
    return m;
}

static bool msg_eq(const msg *a, const msg *b) {
    return a->len == b->len && memcmp(a->bytes, b->bytes, a->len) == 0;
}

/* The reply's state: reward zeroed, O cleared (what the state alone encodes to). */
static msg state_of(msg m) {
    memset(m.bytes + TAT_OFF_REWARD, 0, 4);
    m.bytes[TAT_OFF_FLAGS] &= (uint8_t)~TAT_FLAG_ROLLOUT;
    return m;
}

static float reward_of(const msg *m) { return tat_get_f32(m->bytes + TAT_OFF_REWARD); }

/* The test's own pick of the random policy (rollout.h: the k-th valid action in
 * increasing id order, k = tat_rng_below(n)), written independently of rollout.c. */
static unsigned pick_random_valid(const tat_world *w, tat_rng *rng) {
    unsigned n = 0;
    for (unsigned a = 0; a < TAT_ACTIONS; a++) n += tat_world_action_valid(w, a);
    uint32_t k = tat_rng_below(rng, n);
    for (unsigned a = 0; a < TAT_ACTIONS; a++)
        if (tat_world_action_valid(w, a) && k-- == 0) return a;
    return TAT_ACT_IDLE;
}

/* A byte-exact image of a world's mutable memory (state struct, live slots, heap). */
typedef struct {
    world_state s;
    size_t inf_bytes, free_bytes, heap_bytes, pos_bytes;
    unsigned char *inf, *free_slots, *heap, *pos;
} image;

static image take_image(const tat_world *w) {
    image im;
    memcpy(&im.s, &w->s, sizeof im.s); /* memcpy: padding included */
    im.inf_bytes = (size_t)w->s.slots_used * sizeof *w->inf;
    im.free_bytes = (size_t)w->s.free_count * sizeof *w->free_slots;
    im.heap_bytes = (size_t)w->events.size * sizeof *w->events.entries;
    im.pos_bytes = (size_t)w->events.tag_cap * sizeof *w->events.pos;
    im.inf = malloc(im.inf_bytes + 1);
    im.free_slots = malloc(im.free_bytes + 1);
    im.heap = malloc(im.heap_bytes + 1);
    im.pos = malloc(im.pos_bytes + 1);
    if (im.inf_bytes) memcpy(im.inf, w->inf, im.inf_bytes);
    if (im.free_bytes) memcpy(im.free_slots, w->free_slots, im.free_bytes);
    if (im.heap_bytes) memcpy(im.heap, w->events.entries, im.heap_bytes);
    if (im.pos_bytes) memcpy(im.pos, w->events.pos, im.pos_bytes);
    return im;
}

static bool image_matches(const image *im, const tat_world *w) {
    image now = take_image(w);
    bool same = memcmp(&im->s, &now.s, sizeof im->s) == 0 && im->inf_bytes == now.inf_bytes &&
                im->free_bytes == now.free_bytes && im->heap_bytes == now.heap_bytes &&
                im->pos_bytes == now.pos_bytes && memcmp(im->inf, now.inf, im->inf_bytes) == 0 &&
                memcmp(im->free_slots, now.free_slots, im->free_bytes) == 0 &&
                memcmp(im->heap, now.heap, im->heap_bytes) == 0 && memcmp(im->pos, now.pos, im->pos_bytes) == 0;
    free(now.inf), free(now.free_slots), free(now.heap), free(now.pos);
    return same;
}

static void free_image(image *im) { free(im->inf), free(im->free_slots), free(im->heap), free(im->pos); }

/* === The reply and the world =============================================== */

TEST(rollout_reply_is_the_unchanged_state_with_its_return) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng stream, pick;
    tat_rng_seed(&stream, 11);
    tat_rng_seed(&pick, 12);
    int bad = 0, checked = 0;
    for (int trial = 0; trial < 20; trial++) {
        tat_session *s = tat_session_new(&p, &stream);
        ASSERT(s);
        tat_rng_jump(&stream);
        msg m;
        int depth = (int)(tat_rng_next(&pick) % 24); /* s0 up to mid-game */
        for (int i = 0; i < depth && !tat_world_terminal(tat_session_world(s)); i++)
            feed(s, (uint8_t)pick_random_valid(tat_session_world(s), &pick), &m);
        for (int k = 0; k < 4; k++) {
            const tat_world *w = tat_session_world(s);
            msg before = encode(w, 0), r;
            image im = take_image(w);
            feed(s, k % 2 ? ROLLOUT_RANDOM : ROLLOUT_IDLE, &r);
            msg after = encode(w, 0), st = state_of(r);
            bad += check_output(r.bytes, r.len) != NULL;
            bad += !(r.bytes[TAT_OFF_FLAGS] & TAT_FLAG_ROLLOUT) || (r.bytes[TAT_OFF_FLAGS] & TAT_FLAG_REJECTED);
            bad += !msg_eq(&st, &before) || !msg_eq(&after, &before) || !image_matches(&im, w);
            bad += !(reward_of(&r) >= 0) || reward_of(&r) > p.max_time - tat_world_time(w);
            bad += !tat_world_terminal(w) && !(reward_of(&r) > 0); /* the main building stands now */
            free_image(&im);
            checked++;
        }
        tat_session_free(s);
    }
    ASSERT_EQ_INT(bad, 0);
    ASSERT_EQ_INT(checked, 80);
}

TEST(rollout_leaves_the_save_slot_alone) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng stream;
    tat_rng_seed(&stream, 21);
    tat_session *s = tat_session_new(&p, &stream);
    ASSERT(s);
    msg m, saved, restored;
    feed(s, ROLLOUT_IDLE, &m); /* no slot yet: the rollout must not make one */
    ASSERT(!tat_session_has_save(s));
    feed(s, TAT_INPUT(TAT_CTL_RESTORE, 0), &m);
    ASSERT(m.bytes[TAT_OFF_FLAGS] & TAT_FLAG_REJECTED);
    for (int i = 0; i < 7; i++) feed(s, i == 2 ? TAT_ACT_BUILD_WALL : TAT_ACT_IDLE, &m);
    feed(s, TAT_INPUT(TAT_CTL_SAVE, 0), &saved);
    for (int i = 0; i < 3; i++) feed(s, TAT_ACT_X_PLUS, &m); /* save, step, rollout, restore */
    for (int i = 0; i < 3; i++) feed(s, i % 2 ? ROLLOUT_RANDOM : ROLLOUT_IDLE, &m);
    feed(s, TAT_INPUT(TAT_CTL_RESTORE, 0), &restored);
    ASSERT(msg_eq(&restored, &saved));
    feed(s, ROLLOUT_RANDOM, &m); /* rollout straight after the restore, then restore again */
    msg st = state_of(m);
    ASSERT(msg_eq(&st, &saved));
    feed(s, TAT_INPUT(TAT_CTL_RESTORE, 0), &restored);
    ASSERT(msg_eq(&restored, &saved));
    tat_session_free(s);
}

/* === Exactly the steps of the policy ======================================== */

/* From the state after `depth` random moves, a session's rollout of `policy` returns
 * what a reference world sums stepping that policy to the end with a copy of the
 * same stream, and the session's stream then continues exactly like the reference's:
 * the next `after` idle steps give the same bytes. Returns the number of mismatches. */
static int rollout_matches_reference(const tat_params *p, uint64_t seed, int depth, unsigned policy, int after) {
    tat_rng stream, ref_rng, pick;
    tat_rng_seed(&stream, seed);
    tat_rng_seed(&pick, seed ^ 0x5eed);
    ref_rng = stream;
    tat_session *s = tat_session_new(p, &stream);
    tat_world *ref = tat_world_new(p), *scratch = tat_world_new(p);
    if (!s || !ref || !scratch) return 1000;
    int bad = 0;
    msg m, want;
    for (int i = 0; i < depth && !tat_world_terminal(ref); i++) { /* the same inputs, in lockstep */
        unsigned a = pick_random_valid(ref, &pick);
        tat_world_step(ref, &ref_rng, a);
        feed(s, (uint8_t)a, &m);
    }
    double sum = 0;
    bad += !tat_world_copy(scratch, ref);
    while (!tat_world_terminal(scratch) && !tat_world_truncated(scratch)) {
        unsigned a = policy == TAT_ROLLOUT_RANDOM ? pick_random_valid(scratch, &ref_rng) : TAT_ACT_IDLE;
        tat_step_result r = tat_world_step(scratch, &ref_rng, a);
        bad += r.rejected;
        sum += r.reward;
    }
    feed(s, TAT_INPUT(TAT_CTL_ROLLOUT, policy), &m);
    float got = reward_of(&m), expect = (float)sum;
    bad += memcmp(&got, &expect, sizeof got) != 0;
    want = encode(ref, TAT_FLAG_ROLLOUT);
    tat_put_f32(want.bytes + TAT_OFF_REWARD, expect);
    bad += !msg_eq(&m, &want);
    for (int i = 0; i < after; i++) {
        tat_step_result r = tat_world_step(ref, &ref_rng, TAT_ACT_IDLE);
        feed(s, TAT_ACT_IDLE, &m);
        want.len = tat_encode_state(ref, r.rejected ? 0.0f : r.reward, r.rejected ? TAT_FLAG_REJECTED : 0, want.bytes);
        bad += !msg_eq(&m, &want);
    }
    tat_world_free(scratch);
    tat_world_free(ref);
    tat_session_free(s);
    return bad;
}

TEST(idle_rollout_equals_stepping_idle_to_the_end) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    int bad = 0;
    for (uint64_t seed = 1; seed <= 30; seed++)
        bad += rollout_matches_reference(&p, seed, (int)(seed % 4) * 6, TAT_ROLLOUT_IDLE, 12);
    ASSERT(tat_params_init(&p, 0.3, 19.0)); /* a partial last step, and truncation */
    for (uint64_t seed = 1; seed <= 10; seed++)
        bad += rollout_matches_reference(&p, seed, (int)seed, TAT_ROLLOUT_IDLE, 4);
    ASSERT_EQ_INT(bad, 0);
}

TEST(random_rollout_equals_stepping_random_valid_actions) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    int bad = 0;
    for (uint64_t seed = 100; seed < 130; seed++)
        bad += rollout_matches_reference(&p, seed, (int)(seed % 4) * 6, TAT_ROLLOUT_RANDOM, 12);
    ASSERT(tat_params_init(&p, 0.5, 21.25));
    for (uint64_t seed = 1; seed <= 10; seed++)
        bad += rollout_matches_reference(&p, seed, (int)seed, TAT_ROLLOUT_RANDOM, 4);
    ASSERT_EQ_INT(bad, 0);
}

TEST(random_policy_plays_only_valid_actions) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng rng;
    tat_rng_seed(&rng, 31);
    tat_world *w = tat_world_new(&p);
    ASSERT(w);
    int invalid = 0, rejected = 0;
    long steps = 0;
    unsigned used = 0;
    for (int e = 0; e < 200; e++) {
        tat_world_reset(w);
        while (!tat_world_terminal(w) && !tat_world_truncated(w)) {
            unsigned a = tat_rollout_action(w, &rng, TAT_ROLLOUT_RANDOM);
            invalid += !tat_world_action_valid(w, a);
            used |= 1u << a;
            rejected += tat_world_step(w, &rng, a).rejected;
            steps++;
        }
        tat_world_reset(w);
        tat_rollout_result r = tat_rollout_play(w, &rng, TAT_ROLLOUT_RANDOM);
        rejected += (int)r.rejected;
        invalid += r.steps == 0 || !tat_world_terminal(w);
    }
    tat_world_free(w);
    ASSERT_EQ_INT(invalid, 0);
    ASSERT_EQ_INT(rejected, 0);
    ASSERT(steps > 200 * 15);
    ASSERT_EQ_INT(used, 0x3ff); /* every action gets played somewhere */
}

/* === Rejections and ended episodes ========================================== */

TEST(unknown_policy_is_rejected) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng stream;
    tat_rng_seed(&stream, 41);
    tat_session *s = tat_session_new(&p, &stream);
    ASSERT(s);
    msg m;
    for (int i = 0; i < 8; i++) feed(s, TAT_ACT_IDLE, &m);
    int bad = 0;
    for (unsigned policy = TAT_ROLLOUT_POLICIES; policy <= TAT_INPUT_ACTION_MASK; policy++) {
        msg before = encode(tat_session_world(s), 0), want = encode(tat_session_world(s), TAT_FLAG_REJECTED), r;
        feed(s, TAT_INPUT(TAT_CTL_ROLLOUT, policy), &r);
        msg after = encode(tat_session_world(s), 0);
        bad += !msg_eq(&r, &want) || !msg_eq(&after, &before);
    }
    tat_session_free(s);
    ASSERT_EQ_INT(bad, 0);
}

/* Rollouts of both policies once the episode is over: reward 0, the state's own flags
 * plus O, not rejected, nothing changes. */
static int ended_rollouts(tat_session *s) {
    int bad = 0;
    for (unsigned policy = 0; policy < TAT_ROLLOUT_POLICIES; policy++) {
        msg want = encode(tat_session_world(s), TAT_FLAG_ROLLOUT), r;
        feed(s, TAT_INPUT(TAT_CTL_ROLLOUT, policy), &r);
        bad += !msg_eq(&r, &want) || reward_of(&r) != 0.0f || check_output(r.bytes, r.len) != NULL;
    }
    return bad;
}

TEST(ended_episode_rollout_returns_zero) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng stream;
    tat_rng_seed(&stream, 51);
    tat_session *s = tat_session_new(&p, &stream);
    ASSERT(s);
    msg m;
    for (int i = 0; i < 200 && !tat_world_terminal(tat_session_world(s)); i++) feed(s, TAT_ACT_IDLE, &m);
    ASSERT(tat_world_terminal(tat_session_world(s)));
    ASSERT_EQ_INT(m.bytes[TAT_OFF_FLAGS] & TAT_FLAG_TERMINAL, TAT_FLAG_TERMINAL);
    ASSERT_EQ_INT(ended_rollouts(s), 0);
    tat_session_free(s);

    ASSERT(tat_params_init(&p, 1.0, 3.0));
    s = tat_session_new(&p, &stream);
    ASSERT(s);
    for (int i = 0; i < 3; i++) feed(s, TAT_ACT_IDLE, &m);
    ASSERT(tat_world_truncated(tat_session_world(s)));
    ASSERT_EQ_INT(ended_rollouts(s), 0);
    tat_session_free(s);
}

/* === Returns ================================================================ */

TEST(repeated_rollouts_sample_fresh_futures) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng stream;
    tat_rng_seed(&stream, 61);
    tat_session *s = tat_session_new(&p, &stream);
    ASSERT(s);
    enum { N = 300 };
    double sum[2] = {0, 0};
    float first[2] = {0, 0};
    int distinct[2] = {0, 0};
    for (int i = 0; i < N; i++)
        for (unsigned policy = 0; policy < 2; policy++) {
            msg r;
            feed(s, TAT_INPUT(TAT_CTL_ROLLOUT, policy), &r);
            float ret = reward_of(&r);
            if (i == 0) first[policy] = ret;
            distinct[policy] += ret != first[policy];
            sum[policy] += ret;
        }
    tat_session_free(s);
    ASSERT(distinct[0] > N / 2);
    ASSERT(distinct[1] > N / 2);
    ASSERT_NEAR(sum[0] / N, 25.72, 0.5);  /* docs/benchmarks.md: idle survives 25.72 s */
    ASSERT_NEAR(sum[1] / N, 26.27, 1.0);  /* random valid: 26.27 s */
}

/* A running episode whose clock cannot advance (dt below the clock's resolution at
 * t = 999) would never end: the rollout stops after the first such step. */
TEST(rollout_stops_when_the_clock_stalls) {
    test_world tw;
    tw_open(&tw, 1e-14, 1);
    ASSERT(tw.world);
    tw.world->s.time = 999.0;
    ASSERT(999.0 + 1e-14 == 999.0);
    tat_rollout_result r = tat_rollout_play(tw.world, &tw.rng, TAT_ROLLOUT_IDLE);
    ASSERT_EQ_INT(r.steps, 1);
    ASSERT_EQ_INT(r.rejected, 0);
    ASSERT(r.ret == 0.0);
    tw_close(&tw);
}

/* === Budgets ================================================================ */

/* --rollout-budget: a rollout plays at most that many steps, its return theirs; the
 * session counts every step it played, actions and rollouts alike. */
TEST(rollout_budget_cuts_the_horizon) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng stream;
    tat_rng_seed(&stream, 71);
    tat_session *s = tat_session_new(&p, &stream);
    ASSERT(s);
    tat_session_set_rollout_budget(s, 10);
    msg before = encode(tat_session_world(s), 0), r;
    feed(s, ROLLOUT_RANDOM, &r);
    ASSERT(reward_of(&r) == 10.0f); /* nothing reaches the main building by t = 10 */
    ASSERT(r.bytes[TAT_OFF_FLAGS] & TAT_FLAG_ROLLOUT);
    msg st = state_of(r);
    ASSERT(msg_eq(&st, &before));
    ASSERT_EQ_INT(tat_session_steps(s), 10);
    feed(s, TAT_ACT_IDLE, &r);
    feed(s, 10, &r); /* rejected: no step */
    ASSERT_EQ_INT(tat_session_steps(s), 11);
    tat_session_set_rollout_budget(s, 0);
    feed(s, ROLLOUT_IDLE, &r);
    ASSERT(reward_of(&r) > 20.0f);
    ASSERT(tat_session_steps(s) > 11 + 20);
    tat_session_free(s);
}

/* A budget beyond the episode's end changes nothing; tat_rollout_play_for says when it cut. */
TEST(rollout_budget_beyond_the_end_plays_to_the_end) {
    test_world tw;
    tw_open(&tw, 1.0, 1);
    ASSERT(tw.world);
    tat_world *copy = tat_world_new(&tw.params);
    ASSERT(copy && tat_world_copy(copy, tw.world));
    tat_rollout_result cut = tat_rollout_play_for(copy, &tw.rng, TAT_ROLLOUT_IDLE, 3);
    ASSERT(cut.cut && cut.steps == 3 && cut.ret == 3.0 && !tat_world_terminal(copy));
    tat_rollout_result full = tat_rollout_play_for(tw.world, &tw.rng, TAT_ROLLOUT_IDLE, 100000);
    ASSERT(!full.cut && tat_world_terminal(tw.world) && full.steps > 20 && full.steps < 100000);
    tat_world_free(copy);
    tw_close(&tw);
}

int main(void) { return RUN_TESTS(); }
