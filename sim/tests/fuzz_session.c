/* fuzz_session.c — a libFuzzer target: arbitrary bytes through a session and through
 * the server's read loop (conn.h: tat-server's input buffer, turn budget and output
 * queue), checking what every reply must be and that both paths send the same bytes.
 *
 *   make -C sim fuzz         60 s of clang -fsanitize=fuzzer,address,undefined
 *   make -C sim fuzz-long    one hour
 *   build/san/fuzz_replay FILE...    replays files under gcc (make test: the corpus)
 *
 * The input: byte 0 picks dt (bits 0-1), max_time (bits 2-3) and the rollout budget
 * (bits 4-7: 0 none, else 2^(k-1) steps); byte 1 is the turn budget of
 * tat_conn_consume (0 none); byte 2 picks the connection's high-water mark (bits
 * 6-7: 64 KiB, 1, 200 or 2000 bytes) and seeds the sizes of the simulated reads and
 * writes (bits 0-5); the rest is the input stream, one connection's bytes. Any broken
 * invariant prints why and aborts, which libFuzzer reports as a crash. */
#include <stdio.h>
#include <stdlib.h>

#include "check.h"
#include "conn.h"
#include "encode.h"
#include "session.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

enum {
    HEADER_BYTES = 3,
    MAX_STREAM = 4096, /* inputs looked at; libFuzzer's -max_len keeps inputs shorter */
};

typedef struct {
    uint8_t bytes[TAT_MAX_OUTPUT_LEN];
    size_t len;
} msg;

/* The growing byte string a path sends. */
typedef struct {
    uint8_t *bytes;
    size_t len, cap;
} sink;

/* Print why and abort: the fuzzer's crash. */
static void broken(const char *why, size_t at) {
    fprintf(stderr, "fuzz_session: input %zu: %s\n", at, why);
    abort();
}

static void sink_add(sink *s, const uint8_t *bytes, size_t n) {
    if (s->len + n > s->cap) {
        size_t cap = s->cap ? s->cap : 4096;
        while (cap < s->len + n) cap *= 2;
        uint8_t *p = realloc(s->bytes, cap);
        if (!p) broken("out of memory in the harness", 0);
        s->bytes = p;
        s->cap = cap;
    }
    memcpy(s->bytes + s->len, bytes, n);
    s->len += n;
}

/* The state of a reply: reward cleared, R and O cleared. */
static msg state_of(const msg *m) {
    msg s = *m;
    memset(s.bytes + TAT_OFF_REWARD, 0, 4);
    s.bytes[TAT_OFF_FLAGS] &= (uint8_t)~(TAT_FLAG_REJECTED | TAT_FLAG_ROLLOUT);
    return s;
}

static bool same(const msg *a, const msg *b) { return a->len == b->len && !memcmp(a->bytes, b->bytes, a->len); }

/* === The session, byte by byte ============================================ */

typedef struct {
    const tat_params *p;
    uint32_t rollout_budget;
    msg initial, prev, saved;
    bool has_save;
} history;

/* What the reply r to input `in` (the opening byte for a seed) must be, given the
 * history; `left` is the episode time before the input. */
static const char *check_reply(const history *h, uint8_t in, const msg *r, double left) {
    const char *why = check_output(r->bytes, r->len);
    if (why) return why;
    unsigned ctl = TAT_INPUT_CTL(in), low = TAT_INPUT_ACTION(in);
    uint8_t flags = r->bytes[TAT_OFF_FLAGS];
    msg st = state_of(r), before = state_of(&h->prev);
    if (flags & TAT_FLAG_REJECTED) return same(&st, &before) ? NULL : "a rejection changed the state";
    if (((flags & TAT_FLAG_ROLLOUT) != 0) != (ctl == TAT_CTL_ROLLOUT))
        return "O flag without a rollout, or missing";
    if (ctl == 7 || (ctl == TAT_CTL_ACTION && low >= TAT_ACTIONS) ||
        (ctl == TAT_CTL_ROLLOUT && low >= TAT_ROLLOUT_POLICIES) || (ctl == TAT_CTL_RESTORE && !h->has_save))
        return "an unknown input or an empty restore was accepted";
    if (ctl == TAT_CTL_ACTION && !(tat_get_u16(h->prev.bytes + TAT_OFF_VALID) & TAT_VALID_BIT(low)))
        return "an invalid action was accepted";
    if (ctl == TAT_CTL_RESET && !same(&st, &h->initial)) return "reset is not s0";
    if (ctl == TAT_CTL_RESTORE && !same(&st, &h->saved)) return "restore is not the save";
    if ((ctl == TAT_CTL_SAVE || ctl == TAT_CTL_SEED || ctl == TAT_CTL_ROLLOUT) && !same(&st, &before))
        return "save, seed or rollout changed the state";
    if (ctl == TAT_CTL_ROLLOUT) {
        double ret = tat_get_f32(r->bytes + TAT_OFF_REWARD);
        if (ret > left * (1 + 1e-6) + 1e-9) return "a rollout returned more than the time left";
        if (h->rollout_budget && ret > h->rollout_budget * h->p->dt * (1 + 1e-6)) return "a rollout beat its budget";
    }
    return NULL;
}

/* Remember what a checked reply means for the next one. */
static void remember(history *h, uint8_t in, const msg *r) {
    if (TAT_INPUT_CTL(in) == TAT_CTL_SAVE && !(r->bytes[TAT_OFF_FLAGS] & TAT_FLAG_REJECTED)) {
        h->saved = state_of(r);
        h->has_save = true;
    }
    h->prev = *r;
}

/* Feed the stream byte by byte into a fresh session and check every reply; the
 * replies' bytes go to out. */
static void run_session(const tat_params *p, uint32_t rollout_budget, const tat_rng *stream, const uint8_t *in,
                        size_t n, sink *out) {
    tat_session *s = tat_session_new(p, stream);
    if (!s) broken("out of memory", 0);
    tat_session_set_rollout_budget(s, rollout_budget);
    history h = {.p = p, .rollout_budget = rollout_budget};
    h.initial.len = tat_encode_state(tat_session_world(s), 0.0f, 0, h.initial.bytes);
    h.prev = h.initial;
    unsigned payload_left = 0;
    uint8_t opening = 0;
    for (size_t i = 0; i < n; i++) {
        double left = p->max_time - tat_world_time(tat_session_world(s));
        bool close = false;
        msg r;
        r.len = tat_session_input(s, in[i], r.bytes, &close);
        bool in_seed = payload_left > 0 || TAT_INPUT_CTL(in[i]) == TAT_CTL_SEED;
        if (in_seed) {
            if (payload_left == 0) opening = in[i];
            payload_left = payload_left == 0 ? TAT_SEED_PAYLOAD_LEN : payload_left - 1;
            if (close) broken("a seed's byte closed the connection", i);
            if (payload_left > 0 && r.len != 0) broken("a seed answered before its last byte", i);
            if (payload_left > 0) continue;
        }
        uint8_t kind = in_seed ? opening : in[i];
        if (close != (TAT_INPUT_CTL(kind) == TAT_CTL_TERMINATE)) broken("close without terminate, or none", i);
        if (close) {
            if (r.len != 0) broken("terminate answered", i);
            break;
        }
        const char *why = check_reply(&h, kind, &r, left);
        if (why) broken(why, i);
        remember(&h, kind, &r);
        sink_add(out, r.bytes, r.len);
    }
    tat_session_free(s);
}

/* === The server's read loop =============================================== */

/* A number in [lo, hi] from the harness's own stream. */
static size_t draw(tat_rng *rng, size_t lo, size_t hi) { return lo + (size_t)tat_rng_below(rng, (uint32_t)(hi - lo + 1)); }

/* One turn as tat-server takes it: consume under the budget, then check what the
 * turn did. `at` is the stream offset for messages. */
static void turn(tat_conn *c, uint64_t budget, size_t at) {
    bool was_ready = tat_conn_ready(c);
    size_t unsent_before = 0;
    tat_conn_unsent(c, &unsent_before);
    size_t pos = c->in_pos, len = c->in_len;
    uint64_t steps = tat_session_steps(c->session);
    if (!tat_conn_consume(c, budget)) broken("out of memory", at);
    uint64_t inputs = c->terminated ? 1 : c->in_pos - pos, work = inputs + tat_session_steps(c->session) - steps;
    size_t unsent = 0;
    tat_conn_unsent(c, &unsent);
    if (was_ready && inputs == 0) broken("a ready connection handled nothing", at);
    if (!c->terminated && (c->in_len != len || c->in_pos < pos)) broken("consume moved the input window", at);
    if (tat_conn_ready(c) && budget && work < budget) broken("a turn stopped before its budget", at);
    if (unsent >= c->high_water + TAT_MAX_OUTPUT_LEN && unsent_before < c->high_water)
        broken("a turn queued past the high-water mark", at);
}

/* Move up to `most` unsent bytes to out, as a write of that size would. */
static void drain(tat_conn *c, size_t most, sink *out) {
    size_t n = 0;
    const uint8_t *p = tat_conn_unsent(c, &n);
    if (n > most) n = most;
    sink_add(out, p, n);
    tat_conn_sent(c, n);
}

/* The stream through tat_conn in reads and writes of random sizes; every byte the
 * connection queues goes to out. */
static void run_conn(const tat_params *p, uint32_t rollout_budget, const tat_rng *stream, uint64_t budget,
                     size_t high_water, tat_rng *sizes, const uint8_t *in, size_t n, sink *out) {
    tat_conn c;
    if (!tat_conn_init(&c, p, stream, rollout_budget)) broken("out of memory", 0);
    c.high_water = high_water;
    size_t fed = 0;
    for (;;) { /* each pass reads, handles an input or (past the high-water mark) writes */
        bool pending = !c.terminated && c.in_pos < c.in_len;
        bool reads = fed < n && tat_conn_wants_input(&c);
        if (!reads && !pending) break;
        if (reads) {
            size_t room = 0;
            uint8_t *space = tat_conn_in_space(&c, &room);
            size_t k = draw(sizes, 1, room < n - fed ? room : n - fed);
            memcpy(space, in + fed, k);
            tat_conn_in_added(&c, k);
            fed += k;
        }
        turn(&c, budget, fed);
        size_t unsent = 0;
        tat_conn_unsent(&c, &unsent);
        drain(&c, draw(sizes, unsent >= high_water, 2 * high_water), out);
    }
    drain(&c, SIZE_MAX, out);
    tat_conn_free(&c);
}

/* === Entry ================================================================ */

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    static const double dts[] = {1.0, 0.5, 2.0, 0.25}, max_times[] = {5.0, 15.0, 60.0, 120.0};
    static const size_t high_waters[] = {TAT_CONN_HIGH_WATER, 1, 200, 2000};
    if (size < HEADER_BYTES) return 0;
    tat_params p;
    if (!tat_params_init(&p, dts[data[0] & 3], max_times[(data[0] >> 2) & 3])) broken("params", 0);
    uint32_t rollout_budget = data[0] >> 4 ? 1u << ((data[0] >> 4) - 1) : 0;
    tat_rng stream, sizes;
    tat_rng_seed(&stream, 0x5eed);
    tat_rng_seed(&sizes, data[2] & 0x3f);
    const uint8_t *in = data + HEADER_BYTES;
    size_t n = size - HEADER_BYTES < MAX_STREAM ? size - HEADER_BYTES : MAX_STREAM;

    sink direct = {0}, served = {0};
    uint8_t first[TAT_FIRST_OUTPUT_LEN];
    sink_add(&direct, first, tat_encode_first_output(first));
    run_session(&p, rollout_budget, &stream, in, n, &direct);
    run_conn(&p, rollout_budget, &stream, data[1], high_waters[data[2] >> 6], &sizes, in, n, &served);
    if (direct.len != served.len || memcmp(direct.bytes, served.bytes, direct.len) != 0)
        broken("the server's read loop sent other bytes than the session", n);
    free(direct.bytes);
    free(served.bytes);
    return 0;
}
