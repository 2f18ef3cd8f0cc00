/* test_session.c — the session state machine: rejections change nothing, restore
 * reproduces the saved bytes while futures differ (the PRNG is never restored),
 * and many episodes with save/restore stay leak-free under ASan. */
#include "test.h"

#include "check.h"
#include "encode.h"
#include "session.h"

typedef struct {
    uint8_t bytes[TAT_MAX_OUTPUT_LEN];
    size_t len;
} msg;

/* Feed one byte; the reply lands in *m. Returns the close flag. */
static bool feed(tat_session *s, uint8_t in, msg *m) {
    bool close = false;
    m->len = tat_session_input(s, in, m->bytes, &close);
    return close;
}

/* The session's state encoded with reward 0 and no extra flags. */
static msg snapshot(const tat_session *s) {
    msg m;
    m.len = tat_encode_state(tat_session_world(s), 0.0f, 0, m.bytes);
    return m;
}

static bool msg_eq(const msg *a, const msg *b) {
    return a->len == b->len && memcmp(a->bytes, b->bytes, a->len) == 0;
}

/* The reply a rejected input must produce, given the state's snapshot. */
static msg as_rejected(msg m) {
    m.bytes[TAT_OFF_FLAGS] |= TAT_FLAG_REJECTED;
    return m;
}

/* A random action the reply marks valid (idle when none is, which is rejected). */
static uint8_t random_valid_action(const msg *m, tat_rng *rng) {
    uint16_t valid = tat_get_u16(m->bytes + TAT_OFF_VALID);
    unsigned choices[TAT_ACTIONS], n = 0;
    for (unsigned a = 0; a < TAT_ACTIONS; a++)
        if (valid & TAT_VALID_BIT(a)) choices[n++] = a;
    return n ? (uint8_t)choices[tat_rng_next(rng) % n] : 0;
}

/* === Rejections ============================================================ */

TEST(rejections_leave_the_world_unchanged) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng rng, pick;
    tat_rng_seed(&rng, 3);
    tat_rng_seed(&pick, 4);
    tat_session *s = tat_session_new(&p, &rng);
    ASSERT(s);
    static const uint8_t bad[] = {0x0a, 0x10, 0x1f, 0xa2, 0xb3, 0xbf, 0xc0, 0xe0, 0xff};
    int checked = 0, failed = 0;
    msg m = snapshot(s);
    for (int step = 0; step < 40 && !failed; step++) {
        /* Every state: each unknown input, the restore of an empty slot, and each
         * action the mask marks invalid must be rejected without any change. */
        for (unsigned i = 0; i < sizeof bad + 1 + TAT_ACTIONS; i++) {
            uint8_t in = i < sizeof bad ? bad[i] : i == sizeof bad ? 0x60 : (uint8_t)(i - sizeof bad - 1);
            msg before = snapshot(s), reply;
            double t = tat_world_time(tat_session_world(s));
            uint32_t inf = tat_world_infected_total(tat_session_world(s));
            bool invalid_action = in < TAT_ACTIONS && !(tat_get_u16(before.bytes + TAT_OFF_VALID) & TAT_VALID_BIT(in));
            if (in < TAT_ACTIONS && !invalid_action) continue;
            if (in == 0x60 && tat_session_has_save(s)) continue;
            feed(s, in, &reply);
            msg after = snapshot(s), want = as_rejected(before);
            failed += !msg_eq(&reply, &want) || !msg_eq(&after, &before);
            failed += tat_world_time(tat_session_world(s)) != t;
            failed += tat_world_infected_total(tat_session_world(s)) != inf;
            checked++;
        }
        feed(s, random_valid_action(&m, &pick), &m);
    }
    tat_session_free(s);
    ASSERT_EQ_INT(failed, 0);
    ASSERT(checked > 300);
}

TEST(terminate_replies_nothing) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng rng;
    tat_rng_seed(&rng, 5);
    tat_session *s = tat_session_new(&p, &rng);
    ASSERT(s);
    msg m;
    bool close_a = feed(s, 0x00, &m), close_b = feed(s, 0x80, &m);
    tat_session_free(s);
    ASSERT(!close_a);
    ASSERT(close_b);
    ASSERT_EQ_INT(m.len, 0);
}

/* === Save and restore ====================================================== */

TEST(restore_reproduces_the_save_while_futures_differ) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng rng;
    tat_rng_seed(&rng, 99);
    tat_session *s = tat_session_new(&p, &rng);
    ASSERT(s);
    msg m, saved, first_future = {{0}, 0};
    for (int i = 0; i < 6; i++) feed(s, 0x00, &m); /* t = 6: the first wave roams */
    feed(s, 0x40, &saved);
    int distinct = 0, mismatched = 0;
    enum { TRIALS = 30, AHEAD = 8 };
    for (int trial = 0; trial < TRIALS; trial++) {
        msg r, future;
        feed(s, 0x60, &r);
        mismatched += !msg_eq(&r, &saved);
        for (int k = 0; k < AHEAD; k++) feed(s, 0x00, &future);
        if (trial == 0) first_future = future;
        else distinct += !msg_eq(&future, &first_future);
    }
    msg again;
    feed(s, 0x60, &again);
    tat_session_free(s);
    ASSERT_EQ_INT(mismatched, 0);
    ASSERT(msg_eq(&again, &saved));
    ASSERT(distinct > 0); /* a copied PRNG would replay one future */
}

TEST(save_reply_is_the_state_with_reward_zero) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng rng;
    tat_rng_seed(&rng, 1);
    tat_session *s = tat_session_new(&p, &rng);
    ASSERT(s);
    msg m, r;
    ASSERT(!tat_session_has_save(s));
    for (int i = 0; i < 9; i++) feed(s, i % 3 == 0 ? 0x05 : 0x02, &m);
    msg before = snapshot(s);
    feed(s, 0x40, &r);
    ASSERT(tat_session_has_save(s));
    tat_session_free(s);
    ASSERT(msg_eq(&r, &before));
}

/* === Many episodes ========================================================= */

/* One episode of random valid actions with random saves and restores; returns
 * the number of malformed replies. */
static int run_episode(tat_session *s, tat_rng *pick, int max_inputs) {
    msg m, saved = {{0}, 0};
    int bad = 0;
    bool have_save = false;
    feed(s, 0x20, &m); /* reset */
    for (int i = 0; i < max_inputs; i++) {
        uint64_t r = tat_rng_next(pick) % 100;
        if (r < 4) {
            feed(s, 0x40, &saved);
            have_save = true;
            bad += check_output(saved.bytes, saved.len) != NULL;
            m = saved;
            continue;
        }
        if (r < 8 && have_save) {
            feed(s, 0x60, &m);
            bad += !msg_eq(&m, &saved);
            continue;
        }
        uint8_t flags = m.bytes[TAT_OFF_FLAGS];
        if (flags & (TAT_FLAG_TERMINAL | TAT_FLAG_TRUNCATED)) break;
        feed(s, random_valid_action(&m, pick), &m);
        bad += check_output(m.bytes, m.len) != NULL;
        bad += (m.bytes[TAT_OFF_FLAGS] & TAT_FLAG_REJECTED) != 0; /* it was valid */
    }
    return bad;
}

TEST(thousand_episodes_with_save_restore) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 60.0));
    tat_rng rng, pick;
    tat_rng_seed(&rng, 2024);
    tat_rng_seed(&pick, 7);
    int bad = 0;
    for (int e = 0; e < 1000; e++) {
        tat_session *s = tat_session_new(&p, &rng);
        ASSERT(s);
        tat_rng_jump(&rng);
        bad += run_episode(s, &pick, 120);
        if (e % 3 == 0) bad += run_episode(s, &pick, 120); /* a reset mid-session */
        tat_session_free(s);
    }
    ASSERT_EQ_INT(bad, 0);
}

int main(void) { return RUN_TESTS(); }
