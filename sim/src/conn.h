/* conn.h — one connection's bytes between the socket and its session, without I/O.
 *
 * tat-server reads into the input buffer, lets the connection handle what it read
 * for at most one turn's budget of work, and writes the queued replies out:
 *
 *   tat_conn c;
 *   tat_conn_init(&c, &params, &stream, rollout_budget);   // first output queued
 *   if (tat_conn_wants_input(&c)) {
 *       uint8_t *space = tat_conn_in_space(&c, &room);
 *       tat_conn_in_added(&c, read(fd, space, room));        // (when > 0)
 *   }
 *   tat_conn_consume(&c, budget);                           // replies queued
 *   const uint8_t *p = tat_conn_unsent(&c, &len);
 *   tat_conn_sent(&c, write(fd, p, len));                   // (when >= 0)
 *   tat_conn_free(&c);
 *
 * A turn ends when the input read so far is handled, the connection terminated, the
 * replies queued pass the high-water mark, or the turn's work (one per input plus
 * every simulation step it played) reaches the budget; what is left is handled in
 * later turns, in order, so the replies are the same bytes whatever the budget. */
#ifndef TAT_CONN_H
#define TAT_CONN_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "session.h"

enum {
    TAT_CONN_READ_CHUNK = 512,           /* input bytes read at a time */
    TAT_CONN_HIGH_WATER = 64 * 1024,     /* no input is handled while this much is unsent */
};

typedef struct {
    tat_session *session;
    uint8_t in[TAT_CONN_READ_CHUNK]; /* bytes read: in[in_pos .. in_len) not yet handled */
    size_t in_pos, in_len;
    uint8_t *out;                    /* queued replies: out[sent .. len) not yet written */
    size_t len, sent, cap;
    size_t high_water;               /* TAT_CONN_HIGH_WATER (tests may lower it) */
    bool terminated;                 /* a terminate input was handled: no more input */
} tat_conn;

/* A connection with a new session (a copy of *stream, rollouts capped at
 * rollout_budget steps, 0 none) and the first output queued; false when out of
 * memory (c then holds nothing to free). */
bool tat_conn_init(tat_conn *c, const tat_params *params, const tat_rng *stream, uint32_t rollout_budget);
void tat_conn_free(tat_conn *c);

/* True when every byte read has been handled and no terminate was seen: the caller
 * may read more, at most *room bytes, into tat_conn_in_space, then report them. */
bool tat_conn_wants_input(const tat_conn *c);
uint8_t *tat_conn_in_space(tat_conn *c, size_t *room);
void tat_conn_in_added(tat_conn *c, size_t n);

/* True when input is waiting that tat_conn_consume would handle now. */
bool tat_conn_ready(const tat_conn *c);

/* Handle waiting input for one turn of at most `budget` work (at least one input
 * when any is ready; 0: no limit); false when out of memory (drop the connection). */
bool tat_conn_consume(tat_conn *c, uint64_t budget);

/* Append n bytes to the output queue; false when out of memory. */
bool tat_conn_queue(tat_conn *c, const uint8_t *bytes, size_t n);

/* The queued bytes not yet written (*n of them), and how many were written. */
const uint8_t *tat_conn_unsent(const tat_conn *c, size_t *n);
void tat_conn_sent(tat_conn *c, size_t n);

#endif
