/* session.h — one connection's state machine: input byte in, reply bytes out.
 *
 * A session owns one world, one save slot (a second world, empty until the first
 * save), a scratch world that rollouts play on (allocated by the first rollout) and
 * its own PRNG stream, which a seed input replaces. It implements the input rules of protocol.h exactly and
 * never does I/O; tat-server (or a test) moves the bytes.
 *
 *   tat_session *s = tat_session_new(&params, &stream);
 *   len = tat_session_input(s, byte, out, &close);   // out: TAT_MAX_OUTPUT_LEN
 *   tat_session_free(s); */
#ifndef TAT_SESSION_H
#define TAT_SESSION_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "protocol.h"
#include "rng.h"
#include "world.h"

typedef struct tat_session tat_session;

/* A session at the initial state whose PRNG starts as a copy of *stream. NULL when
 * out of memory. `params` must outlive the session. */
tat_session *tat_session_new(const tat_params *params, const tat_rng *stream);
void tat_session_free(tat_session *s);

/* Handle one input byte: write the reply into `out` (at least TAT_MAX_OUTPUT_LEN
 * bytes) and return its length. Terminate returns 0 and sets *close; a seed input
 * (ctl 6) and the first 7 of its 8 payload bytes return 0 (no reply yet: the reply
 * comes with its last byte), whatever those bytes are; every other input sets
 * *close = false and replies with a regular output. */
size_t tat_session_input(tat_session *s, uint8_t input, uint8_t *out, bool *close);

/* Cap every later rollout of s at `steps` steps (0, the default: none, play to the
 * episode's end): tat-server's --rollout-budget. The reply is then the return of
 * the steps played. */
void tat_session_set_rollout_budget(tat_session *s, uint32_t steps);

/* Simulation steps s has played so far: accepted actions and every rollout step (the
 * work its inputs cost; tat-server budgets a connection's turn with it). */
uint64_t tat_session_steps(const tat_session *s);

/* The current world, read-only (tests and tools). */
const tat_world *tat_session_world(const tat_session *s);
/* True once a save has succeeded. */
bool tat_session_has_save(const tat_session *s);

#endif
