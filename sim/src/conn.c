/* conn.c — a connection's input buffer, output queue and turn budget (conn.h). */
#include "conn.h"

#include <stdlib.h>
#include <string.h>

#include "encode.h"

/* === Lifecycle ============================================================= */

bool tat_conn_init(tat_conn *c, const tat_params *params, const tat_rng *stream, uint32_t rollout_budget) {
    memset(c, 0, sizeof *c);
    uint8_t first[TAT_FIRST_OUTPUT_LEN];
    size_t n = tat_encode_first_output(first);
    c->high_water = TAT_CONN_HIGH_WATER;
    c->session = tat_session_new(params, stream);
    if (c->session && tat_conn_queue(c, first, n)) {
        tat_session_set_rollout_budget(c->session, rollout_budget);
        return true;
    }
    tat_conn_free(c);
    return false;
}

/* Free the session and the queue; the struct may be initialised again. */
void tat_conn_free(tat_conn *c) {
    tat_session_free(c->session);
    free(c->out);
    memset(c, 0, sizeof *c);
}

/* === Output ================================================================ */

/* Moving the unsent bytes to the front first when the queue would grow, so a slow
 * reader never grows it past the high-water mark plus one turn's replies. */
bool tat_conn_queue(tat_conn *c, const uint8_t *bytes, size_t n) {
    if (c->sent > 0 && c->len + n > c->cap) {
        memmove(c->out, c->out + c->sent, c->len - c->sent);
        c->len -= c->sent;
        c->sent = 0;
    }
    if (c->len + n > c->cap) {
        size_t cap = c->cap ? c->cap : 1024;
        while (cap < c->len + n) cap *= 2;
        uint8_t *p = realloc(c->out, cap);
        if (!p) return false;
        c->out = p;
        c->cap = cap;
    }
    memcpy(c->out + c->len, bytes, n);
    c->len += n;
    return true;
}

const uint8_t *tat_conn_unsent(const tat_conn *c, size_t *n) {
    *n = c->len - c->sent;
    return c->out + c->sent;
}

/* Written bytes leave the queue; an emptied queue starts again at its front. */
void tat_conn_sent(tat_conn *c, size_t n) {
    c->sent += n <= c->len - c->sent ? n : c->len - c->sent;
    if (c->sent == c->len) c->sent = c->len = 0;
}

/* === Input ================================================================= */

bool tat_conn_wants_input(const tat_conn *c) { return !c->terminated && c->in_pos == c->in_len; }

uint8_t *tat_conn_in_space(tat_conn *c, size_t *room) {
    if (c->in_pos == c->in_len) c->in_pos = c->in_len = 0;
    *room = sizeof c->in - c->in_len;
    return c->in + c->in_len;
}

void tat_conn_in_added(tat_conn *c, size_t n) {
    size_t room = sizeof c->in - c->in_len;
    c->in_len += n <= room ? n : room;
}

bool tat_conn_ready(const tat_conn *c) {
    return !c->terminated && c->in_pos < c->in_len && c->len - c->sent < c->high_water;
}

/* Handle one waiting input byte: queue its reply, or see the terminate; false when
 * out of memory. */
static bool conn_handle_byte(tat_conn *c) {
    uint8_t reply[TAT_MAX_OUTPUT_LEN];
    bool close_now = false;
    size_t n = tat_session_input(c->session, c->in[c->in_pos++], reply, &close_now);
    if (close_now) {
        c->terminated = true;
        c->in_pos = c->in_len = 0; /* bytes after a terminate are ignored */
        return true;
    }
    return tat_conn_queue(c, reply, n);
}

bool tat_conn_consume(tat_conn *c, uint64_t budget) {
    uint64_t start = tat_session_steps(c->session), inputs = 0;
    while (tat_conn_ready(c)) {
        if (budget && inputs > 0 && inputs + (tat_session_steps(c->session) - start) >= budget) break;
        if (!conn_handle_byte(c)) return false;
        inputs++;
    }
    return true;
}
