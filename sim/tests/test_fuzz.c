/* test_fuzz.c — random input streams through many sessions (a few seconds, under
 * ASan/UBSan): every reply must be well-formed (check.h), rejections must repeat
 * the previous state, restores must repeat the save, resets the initial state,
 * rollouts must repeat the state with a return no longer than the time left, a seed
 * input must answer nothing until its eighth payload byte, then the state. */
#include "test.h"

#include <time.h>

#include "check.h"
#include "encode.h"
#include "session.h"

enum {
    MAX_SESSIONS = 20000,     /* upper bound on sessions per run */
    MAX_INPUTS = 600,        /* upper bound on inputs per session */
    TIME_BUDGET_MS = 2500,   /* stop earlier when this much time has passed */
};

typedef struct {
    uint8_t bytes[TAT_MAX_OUTPUT_LEN];
    size_t len;
} msg;

/* Milliseconds of process CPU time. */
static long cpu_ms(void) { return (long)(clock() / (CLOCKS_PER_SEC / 1000)); }

/* A random input byte: mostly actions 0-9, some controls (rollouts mostly with a
 * known policy), some anything; about one in 300 terminates, so sessions get deep
 * into their episodes. */
static uint8_t random_input(tat_rng *rng) {
    uint64_t r = tat_rng_next(rng);
    unsigned kind = (unsigned)(r % 1000);
    uint8_t low = (uint8_t)((r >> 10) & TAT_INPUT_ACTION_MASK);
    if (kind < 700) return (uint8_t)((r >> 16) % TAT_ACTIONS);
    if (kind < 730) return TAT_INPUT(TAT_CTL_RESET, kind < 705 ? low : 0);
    if (kind < 790) return TAT_INPUT(TAT_CTL_SAVE, kind < 750 ? 0 : low);
    if (kind < 850) return TAT_INPUT(TAT_CTL_RESTORE, kind < 810 ? 0 : low);
    if (kind < 852) return TAT_INPUT(TAT_CTL_TERMINATE, low);
    if (kind < 872) return TAT_INPUT(TAT_CTL_ROLLOUT, kind < 867 ? low % TAT_ROLLOUT_POLICIES : low);
    if (kind < 882) return TAT_INPUT(TAT_CTL_SEED, low);
    uint8_t any = (uint8_t)(r >> 24);
    return TAT_INPUT_CTL(any) == TAT_CTL_TERMINATE ? (uint8_t)(any | 0x20) : any; /* ctl 5: a rollout */
}

/* prev with reward 0, the rejected flag and no rollout flag: what a rejected input
 * must answer. */
static msg rejected_of(const msg *prev) {
    msg m = *prev;
    memset(m.bytes + TAT_OFF_REWARD, 0, 4);
    m.bytes[TAT_OFF_FLAGS] &= (uint8_t)~TAT_FLAG_ROLLOUT;
    m.bytes[TAT_OFF_FLAGS] |= TAT_FLAG_REJECTED;
    return m;
}

/* The state bytes of a reply, rejected and rollout flags cleared, for comparing states. */
static msg state_of(const msg *m) {
    msg s = *m;
    s.bytes[TAT_OFF_FLAGS] &= (uint8_t)~(TAT_FLAG_REJECTED | TAT_FLAG_ROLLOUT);
    return s;
}

static bool msg_eq(const msg *a, const msg *b) {
    return a->len == b->len && memcmp(a->bytes, b->bytes, a->len) == 0;
}

/* Check one reply against what the input and history imply; NULL when fine. `left`
 * is the time the episode had left before the input. */
static const char *check_reply(uint8_t in, const msg *r, const msg *prev, const msg *initial,
                               const msg *saved, bool has_save, double left) {
    const char *why = check_output(r->bytes, r->len);
    if (why) return why;
    bool rejected = (r->bytes[TAT_OFF_FLAGS] & TAT_FLAG_REJECTED) != 0;
    bool rollout = (r->bytes[TAT_OFF_FLAGS] & TAT_FLAG_ROLLOUT) != 0;
    unsigned ctl = TAT_INPUT_CTL(in);
    if (rejected) {
        msg want = rejected_of(prev);
        return msg_eq(r, &want) ? NULL : "a rejection changed the state";
    }
    if (rollout != (ctl == TAT_CTL_ROLLOUT)) return "the rollout flag on a non-rollout reply, or missing";
    bool must_reject = ctl == 7 || (ctl == TAT_CTL_ROLLOUT && TAT_INPUT_ACTION(in) >= TAT_ROLLOUT_POLICIES) ||
                       (ctl == TAT_CTL_ACTION && TAT_INPUT_ACTION(in) >= TAT_ACTIONS) ||
                       (ctl == TAT_CTL_RESTORE && !has_save) ||
                       (ctl == TAT_CTL_ACTION && !(tat_get_u16(prev->bytes + TAT_OFF_VALID) &
                                                   TAT_VALID_BIT(TAT_INPUT_ACTION(in))));
    if (must_reject) return "an invalid input was accepted";
    msg st = state_of(r);
    if (ctl == TAT_CTL_RESET && !msg_eq(&st, initial)) return "reset is not the initial state";
    if (ctl == TAT_CTL_RESTORE && !msg_eq(&st, saved)) return "restore is not the saved state";
    if (ctl == TAT_CTL_SAVE || ctl == TAT_CTL_ROLLOUT || ctl == TAT_CTL_SEED) {
        msg want = state_of(prev);
        memset(want.bytes + TAT_OFF_REWARD, 0, 4);
        memset(st.bytes + TAT_OFF_REWARD, 0, 4);
        if (!msg_eq(&st, &want)) return ctl == TAT_CTL_SAVE ? "save changed the state"
                                        : ctl == TAT_CTL_SEED ? "seed changed the state" : "rollout changed the state";
    }
    if (ctl == TAT_CTL_ROLLOUT) {
        float ret = tat_get_f32(r->bytes + TAT_OFF_REWARD);
        bool ended = (prev->bytes[TAT_OFF_FLAGS] & (TAT_FLAG_TERMINAL | TAT_FLAG_TRUNCATED)) != 0;
        if (ended ? ret != 0 : !(ret > 0)) return "rollout return is not 0 exactly when the episode is over";
        if (ret > left * (1 + 1e-6)) return "rollout return longer than the time left";
    }
    return NULL;
}

/* Run one session on random input; returns a failure reason or NULL. */
static const char *fuzz_session(const tat_params *p, tat_rng *stream, tat_rng *inputs, long *replies) {
    tat_session *s = tat_session_new(p, stream);
    if (!s) return "out of memory";
    msg initial, prev, saved = {{0}, 0}, r;
    initial.len = tat_encode_state(tat_session_world(s), 0.0f, 0, initial.bytes);
    prev = initial;
    bool has_save = false;
    const char *why = NULL;
    uint8_t opening = 0; /* the input a reply answers: a seed's first byte for its payload */
    int payload_left = 0;
    for (int i = 0; i < MAX_INPUTS && !why; i++) {
        /* a payload byte is anything: half of them as random bytes, half as inputs */
        uint8_t in = payload_left && (tat_rng_next(inputs) & 1) ? (uint8_t)tat_rng_next(inputs) : random_input(inputs);
        double left = p->max_time - tat_world_time(tat_session_world(s));
        bool close = false;
        r.len = tat_session_input(s, in, r.bytes, &close);
        if (payload_left > 0 || TAT_INPUT_CTL(in) == TAT_CTL_SEED) {
            bool opens = payload_left == 0;
            if (opens) opening = in;
            payload_left = opens ? TAT_SEED_PAYLOAD_LEN : payload_left - 1;
            if (payload_left > 0) {
                if (close || r.len != 0) why = "a seed answered before its last payload byte";
                continue;
            }
            if (close) why = "a seed's payload closed the connection";
            in = opening;
        }
        if (why) {
            fprintf(stderr, "  input %02x at %d: %s\n", in, i, why);
            break;
        }
        if (close) {
            why = TAT_INPUT_CTL(in) != TAT_CTL_TERMINATE || r.len != 0 ? "bad terminate" : NULL;
            break;
        }
        if (TAT_INPUT_CTL(in) == TAT_CTL_TERMINATE) why = "terminate did not close";
        else why = check_reply(in, &r, &prev, &initial, &saved, has_save, left);
        if (!why && TAT_INPUT_CTL(in) == TAT_CTL_SAVE && !(r.bytes[TAT_OFF_FLAGS] & TAT_FLAG_REJECTED)) {
            saved = state_of(&r);
            has_save = true;
        }
        if (why) fprintf(stderr, "  input %02x at %d: %s\n", in, i, why);
        prev = r;
        (*replies)++;
    }
    tat_session_free(s);
    return why;
}

TEST(random_input_streams) {
    static const double dts[] = {1.0, 0.5, 2.0, 0.1};
    tat_rng stream, inputs;
    tat_rng_seed(&stream, 0xf00d);
    tat_rng_seed(&inputs, 0xbeef);
    long start = cpu_ms(), replies = 0;
    int sessions = 0, failures = 0;
    while (sessions < MAX_SESSIONS && cpu_ms() - start < TIME_BUDGET_MS && failures == 0) {
        tat_params p;
        ASSERT(tat_params_init(&p, dts[sessions % 4], sessions % 5 == 0 ? 15.0 : 120.0));
        failures += fuzz_session(&p, &stream, &inputs, &replies) != NULL;
        tat_rng_jump(&stream);
        sessions++;
    }
    printf("  %d sessions, %ld replies\n", sessions, replies);
    ASSERT_EQ_INT(failures, 0);
    ASSERT(sessions >= 50);
}

TEST(every_single_byte_from_the_initial_state) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    tat_rng stream;
    tat_rng_seed(&stream, 1);
    for (unsigned b = 0; b < 256; b++) {
        tat_session *s = tat_session_new(&p, &stream);
        ASSERT(s);
        msg r;
        bool close = false;
        r.len = tat_session_input(s, (uint8_t)b, r.bytes, &close);
        tat_session_free(s);
        if (TAT_INPUT_CTL(b) == TAT_CTL_TERMINATE || TAT_INPUT_CTL(b) == TAT_CTL_SEED) {
            ASSERT_EQ_INT(close, TAT_INPUT_CTL(b) == TAT_CTL_TERMINATE); /* a seed waits for its payload */
            ASSERT_EQ_INT(r.len, 0);
            continue;
        }
        ASSERT(!close);
        ASSERT(check_output(r.bytes, r.len) == NULL);
        bool rejected = (r.bytes[TAT_OFF_FLAGS] & TAT_FLAG_REJECTED) != 0;
        /* From s0 exactly these are accepted: idle, the 4 moves, house, wall,
         * reset, save and the rollouts of policies 0 and 1; restore has no slot,
         * tesla/turret lack gold. */
        unsigned ctl = TAT_INPUT_CTL(b), a = TAT_INPUT_ACTION(b);
        bool accepted = (ctl == 0 && (a <= 5 || a == 8)) || ctl == TAT_CTL_RESET || ctl == TAT_CTL_SAVE ||
                        (ctl == TAT_CTL_ROLLOUT && a < TAT_ROLLOUT_POLICIES);
        ASSERT_EQ_INT(rejected, !accepted);
        ASSERT_EQ_INT((r.bytes[TAT_OFF_FLAGS] & TAT_FLAG_ROLLOUT) != 0, ctl == TAT_CTL_ROLLOUT && accepted);
    }
}

int main(void) { return RUN_TESTS(); }
