/* test_conn.c — a connection's buffers (conn.h) as tat-server drives them: the first
 * output is queued at once; a turn stops at its budget of work, at least one input
 * in, and the replies are the bytes a session fed directly gives; a full output queue
 * stops the input until it drains; terminate ignores what follows. */
#include "test.h"

#include "conn.h"
#include "encode.h"

static const uint8_t ROLLOUT_IDLE = TAT_INPUT(TAT_CTL_ROLLOUT, TAT_ROLLOUT_IDLE);

/* Put n bytes into c's input buffer (it must want input and have room). */
static bool put(tat_conn *c, const uint8_t *bytes, size_t n) {
    size_t room = 0;
    uint8_t *space = tat_conn_in_space(c, &room);
    if (!tat_conn_wants_input(c) || room < n) return false;
    memcpy(space, bytes, n);
    tat_conn_in_added(c, n);
    return true;
}

/* The bytes the queue holds unsent, then marked sent. */
static size_t take(tat_conn *c, uint8_t *out, size_t cap) {
    size_t n = 0;
    const uint8_t *p = tat_conn_unsent(c, &n);
    if (n > cap) n = cap;
    memcpy(out, p, n);
    tat_conn_sent(c, n);
    return n;
}

static tat_params params(double dt) {
    tat_params p;
    tat_params_init(&p, dt, 1000.0);
    return p;
}

TEST(first_output_is_queued_on_init) {
    tat_params p = params(1.0);
    tat_rng rng;
    tat_rng_seed(&rng, 1);
    tat_conn c;
    ASSERT(tat_conn_init(&c, &p, &rng, 0));
    uint8_t got[64], want[TAT_FIRST_OUTPUT_LEN];
    tat_encode_first_output(want);
    ASSERT_EQ_INT(take(&c, got, sizeof got), TAT_FIRST_OUTPUT_LEN);
    ASSERT_MEM_EQ(got, want, TAT_FIRST_OUTPUT_LEN);
    ASSERT(tat_conn_wants_input(&c) && !tat_conn_ready(&c));
    tat_conn_free(&c);
}

/* 40 pipelined rollouts at dt 0.25 (about 100 steps each) under a budget of 50: one
 * rollout per turn, the replies byte for byte those of a session fed directly. */
TEST(a_turn_stops_at_its_budget_and_the_bytes_stay_the_same) {
    enum { N = 40 };
    tat_params p = params(0.25);
    tat_rng rng;
    tat_rng_seed(&rng, 2);
    tat_conn c;
    ASSERT(tat_conn_init(&c, &p, &rng, 0));
    tat_session *direct = tat_session_new(&p, &rng);
    ASSERT(direct);
    static uint8_t want[N * TAT_MAX_OUTPUT_LEN], got[N * TAT_MAX_OUTPUT_LEN];
    size_t want_len = 0, got_len = 0;
    for (int i = 0; i < N; i++) {
        bool close = false;
        want_len += tat_session_input(direct, ROLLOUT_IDLE, want + want_len, &close);
    }
    tat_session_free(direct);
    uint8_t in[N];
    memset(in, ROLLOUT_IDLE, N);
    ASSERT(put(&c, in, N));
    uint8_t first[TAT_FIRST_OUTPUT_LEN];
    take(&c, first, sizeof first);
    int turns = 0;
    while (tat_conn_ready(&c) && turns < 10 * N) {
        size_t before = c.in_pos;
        ASSERT(tat_conn_consume(&c, 50));
        ASSERT_EQ_INT(c.in_pos - before, 1);
        got_len += take(&c, got + got_len, sizeof got - got_len);
        turns++;
    }
    ASSERT_EQ_INT(turns, N);
    ASSERT_EQ_INT(got_len, want_len);
    ASSERT_MEM_EQ(got, want, want_len);
    ASSERT(tat_conn_wants_input(&c));
    tat_conn_free(&c);
}

/* Budget 0 handles all that was read in one turn; actions cost 2 (input + step). */
TEST(budget_zero_is_unlimited_and_actions_cost_two) {
    tat_params p = params(1.0);
    tat_rng rng;
    tat_rng_seed(&rng, 3);
    tat_conn c;
    ASSERT(tat_conn_init(&c, &p, &rng, 0));
    uint8_t idles[TAT_CONN_READ_CHUNK] = {0};
    ASSERT(put(&c, idles, 20));
    ASSERT(tat_conn_consume(&c, 0));
    ASSERT(tat_conn_wants_input(&c));
    ASSERT(put(&c, idles, 20));
    ASSERT(tat_conn_consume(&c, 10));
    ASSERT_EQ_INT(c.in_pos, 5); /* 2 + 2 + 2 + 2 < 10 <= 2 * 5 */
    tat_conn_free(&c);
}

/* Past the high-water mark nothing more is handled until the queue drains. */
TEST(a_full_queue_stops_the_input) {
    tat_params p = params(1.0);
    tat_rng rng;
    tat_rng_seed(&rng, 4);
    tat_conn c;
    ASSERT(tat_conn_init(&c, &p, &rng, 0));
    c.high_water = 100; /* the first output (23 bytes) is under it */
    uint8_t idles[10] = {0}, sink[4096];
    ASSERT(put(&c, idles, sizeof idles));
    ASSERT(tat_conn_ready(&c));
    ASSERT(tat_conn_consume(&c, 0));
    size_t unsent = 0;
    tat_conn_unsent(&c, &unsent);
    ASSERT(unsent >= 100 && unsent < 100 + TAT_MAX_OUTPUT_LEN);
    ASSERT(!tat_conn_ready(&c) && !tat_conn_wants_input(&c));
    take(&c, sink, sizeof sink);
    ASSERT(tat_conn_ready(&c));
    tat_conn_free(&c);
}

TEST(terminate_ignores_what_follows) {
    tat_params p = params(1.0);
    tat_rng rng;
    tat_rng_seed(&rng, 5);
    tat_conn c;
    ASSERT(tat_conn_init(&c, &p, &rng, 0));
    const uint8_t in[] = {0x00, 0x80, 0x00, 0x00};
    ASSERT(put(&c, in, sizeof in));
    ASSERT(tat_conn_consume(&c, 0));
    ASSERT(c.terminated && !tat_conn_ready(&c) && !tat_conn_wants_input(&c));
    size_t unsent = 0;
    tat_conn_unsent(&c, &unsent);
    ASSERT(unsent > TAT_FIRST_OUTPUT_LEN && unsent <= TAT_FIRST_OUTPUT_LEN + TAT_MAX_OUTPUT_LEN); /* one reply */
    tat_conn_free(&c);
}

int main(void) { return RUN_TESTS(); }
