/* session.c — input byte -> world change -> reply, per ../shared/tat-rules.md. */
#include "session.h"

#include <stdlib.h>

#include "encode.h"

struct tat_session {
    const tat_params *params; /* shared, read-only */
    tat_world *world;         /* the live episode */
    tat_world *saved;         /* save slot; NULL until the first save */
    bool has_save;            /* the slot holds a state */
    tat_rng rng;              /* this connection's stream, never saved or restored */
};

/* === Lifecycle ============================================================= */

/* A fresh world, an empty slot (allocated on the first save) and a copy of the stream. */
tat_session *tat_session_new(const tat_params *params, const tat_rng *stream) {
    tat_session *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->params = params;
    s->rng = *stream;
    s->world = tat_world_new(params);
    if (!s->world) {
        free(s);
        return NULL;
    }
    return s;
}

/* Free the world, the slot and the session; NULL is a no-op. */
void tat_session_free(tat_session *s) {
    if (!s) return;
    tat_world_free(s->world);
    tat_world_free(s->saved);
    free(s);
}

/* Read-only accessors for tests and tools. */
const tat_world *tat_session_world(const tat_session *s) { return s->world; }

bool tat_session_has_save(const tat_session *s) { return s->has_save; }

/* === Control actions ======================================================= */

/* Copy the world into the slot (allocated on first use); false when out of memory,
 * the slot then keeps what it held. */
static bool session_save(tat_session *s) {
    if (!s->saved) {
        s->saved = tat_world_new(s->params);
        if (!s->saved) return false;
    }
    if (!tat_world_copy(s->saved, s->world)) return false;
    s->has_save = true;
    return true;
}

/* Copy the slot back into the world, leaving the PRNG running; false when the slot
 * is empty or memory runs out (the world is then unchanged). */
static bool session_restore(tat_session *s) {
    return s->has_save && tat_world_copy(s->world, s->saved);
}

/* === Input ================================================================= */

/* The regular output of the current state. */
static size_t reply(const tat_session *s, float reward, bool rejected, uint8_t *out) {
    return tat_encode_state(s->world, reward, rejected ? TAT_FLAG_REJECTED : 0, out);
}

/* Action ids 0-9 go to the world, which rejects what is invalid now; 10-31 are
 * rejected here. */
static size_t session_action(tat_session *s, unsigned action, uint8_t *out) {
    if (action >= TAT_ACTIONS) return reply(s, 0.0f, true, out);
    tat_step_result r = tat_world_step(s->world, &s->rng, action);
    return reply(s, r.rejected ? 0.0f : r.reward, r.rejected, out);
}

/* Dispatch on the control id in the top 3 bits. */
size_t tat_session_input(tat_session *s, uint8_t input, uint8_t *out, bool *close) {
    *close = false;
    switch (TAT_INPUT_CTL(input)) {
    case TAT_CTL_ACTION:
        return session_action(s, TAT_INPUT_ACTION(input), out);
    case TAT_CTL_RESET:
        tat_world_reset(s->world);
        return reply(s, 0.0f, false, out);
    case TAT_CTL_SAVE:
        return reply(s, 0.0f, !session_save(s), out);
    case TAT_CTL_RESTORE:
        return reply(s, 0.0f, !session_restore(s), out);
    case TAT_CTL_TERMINATE:
        *close = true;
        return 0;
    default: /* control ids 5-7 are unknown */
        return reply(s, 0.0f, true, out);
    }
}
