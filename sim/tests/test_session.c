/* test_session.c — the session state machine: rejections change nothing, restore
 * reproduces the saved bytes while futures differ (the PRNG is never restored), a
 * seed input makes the moves after it replayable on any connection, and many
 * episodes with save/restore stay leak-free under ASan. */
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
    static const uint8_t bad[] = {0x0a, 0x10, 0x1f, 0xa2, 0xb3, 0xbf, 0xe0, 0xf3, 0xff};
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

/* === Seed ================================================================== */

/* Feed a seed input (opening byte `ctl`, then the u64 big-endian); returns the number
 * of bytes that answered anything before the last, which must be 0. */
static int feed_seed(tat_session *s, uint8_t ctl, uint64_t seed, msg *m, bool *closed) {
    int early = 0;
    *closed = feed(s, ctl, m);
    early += m->len != 0;
    for (int i = 7; i >= 0; i--) {
        *closed |= feed(s, (uint8_t)(seed >> (8 * i)), m);
        early += i > 0 && m->len != 0;
    }
    return early;
}

TEST(seed_replies_once_with_the_state_whatever_its_bytes) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng rng;
    tat_rng_seed(&rng, 8);
    tat_session *s = tat_session_new(&p, &rng);
    ASSERT(s);
    msg m;
    for (int i = 0; i < 7; i++) feed(s, 0x00, &m);
    msg before = snapshot(s);
    bool closed = false;
    /* a payload of terminate, reset and seed bytes is only a payload */
    int early = feed_seed(s, 0xc0, 0x8020c0c0c0c0c080ULL, &m, &closed);
    ASSERT_EQ_INT(early, 0);
    ASSERT(!closed);
    ASSERT(msg_eq(&m, &before));
    early = feed_seed(s, 0xdf, 1, &m, &closed); /* the low 5 bits are ignored */
    ASSERT_EQ_INT(early, 0);
    ASSERT(msg_eq(&m, &before));
    msg after = snapshot(s);
    tat_session_free(s);
    ASSERT(msg_eq(&after, &before));
}

/* An episode of random valid moves, each after a search-like burst (a save, random
 * steps, restores) that draws from the stream, and with `seeded` a seed input of
 * base + t before move t. Move t's action goes to actions[t], its reply to
 * replies[t]; returns the moves played. */
static int play_searched(tat_session *s, tat_rng *pick, uint64_t base, bool seeded, uint8_t *actions,
                         msg *replies, int max_moves) {
    msg m, r;
    bool closed = false;
    feed(s, 0x20, &m);
    int t = 0;
    for (; t < max_moves && !(m.bytes[TAT_OFF_FLAGS] & (TAT_FLAG_TERMINAL | TAT_FLAG_TRUNCATED)); t++) {
        feed(s, 0x40, &r);
        for (int k = 0; k < 3; k++) {
            feed(s, 0x60, &r);
            for (int d = 0; d < 4; d++) feed(s, random_valid_action(&r, pick), &r);
        }
        feed(s, 0x60, &r);
        if (seeded) feed_seed(s, 0xc0, base + (uint64_t)t, &r, &closed);
        actions[t] = random_valid_action(&m, pick);
        feed(s, actions[t], &m);
        replies[t] = m;
    }
    return t;
}

/* Reset, then the moves with their seeds and no search: the replies of each move. */
static int replay_seeded(tat_session *s, uint64_t base, const uint8_t *actions, const msg *want, int moves) {
    msg m;
    bool closed = false;
    int mismatched = 0;
    feed(s, 0x20, &m);
    for (int t = 0; t < moves; t++) {
        feed_seed(s, 0xc0, base + (uint64_t)t, &m, &closed);
        feed(s, actions[t], &m);
        mismatched += !msg_eq(&m, &want[t]);
    }
    return mismatched;
}

TEST(seeded_moves_replay_on_another_stream) {
    enum { MOVES = 40 };
    const uint64_t base = 0xfeedULL << 20;
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng a_stream, b_stream, pick;
    tat_rng_seed(&a_stream, 11);
    tat_rng_seed(&b_stream, 12);
    tat_rng_seed(&pick, 13);
    uint8_t actions[MOVES], unseeded_actions[MOVES];
    msg played[MOVES], unseeded[MOVES];
    tat_session *a = tat_session_new(&p, &a_stream), *b = tat_session_new(&p, &b_stream);
    ASSERT(a && b);
    int moves = play_searched(a, &pick, base, true, actions, played, MOVES);
    int mismatched = replay_seeded(b, base, actions, played, moves);
    /* without the seeds the search's draws change the moves' futures */
    tat_session *c = tat_session_new(&p, &a_stream);
    ASSERT(c);
    tat_rng_seed(&pick, 13);
    int unseeded_moves = play_searched(c, &pick, base, false, unseeded_actions, unseeded, MOVES);
    int differing = replay_seeded(b, base, unseeded_actions, unseeded, unseeded_moves);
    tat_session_free(a);
    tat_session_free(b);
    tat_session_free(c);
    ASSERT(moves > 15); /* past t = 5: the waves roam, so the stream matters */
    ASSERT_EQ_INT(mismatched, 0);
    ASSERT(differing > 0);
}

TEST(a_seed_gives_the_stream_of_the_servers_first_connection) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng seeded, other;
    tat_rng_seed(&seeded, 777);
    tat_rng_seed(&other, 1);
    tat_session *a = tat_session_new(&p, &seeded), *b = tat_session_new(&p, &other);
    ASSERT(a && b);
    msg ma, mb;
    bool closed = false;
    feed_seed(b, 0xc0, 777, &mb, &closed);
    int mismatched = 0;
    for (int t = 0; t < 30; t++) {
        feed(a, 0x00, &ma);
        feed(b, 0x00, &mb);
        mismatched += !msg_eq(&ma, &mb);
    }
    tat_session_free(a);
    tat_session_free(b);
    ASSERT_EQ_INT(mismatched, 0);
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
