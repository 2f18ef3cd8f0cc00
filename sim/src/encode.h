/* encode.h — world -> bytes: the first output and the regular output of protocol.h.
 *
 * Pure functions over the public observation accessors of world.h; the caller owns
 * every buffer. Big-endian writes are done byte by byte, never through host order. */
#ifndef TAT_ENCODE_H
#define TAT_ENCODE_H

#include <stddef.h>
#include <stdint.h>

#include "protocol.h"
#include "world.h"

/* === Numbers =============================================================== */

void tat_put_u16(uint8_t *p, uint16_t v);
void tat_put_f32(uint8_t *p, float v);
uint16_t tat_get_u16(const uint8_t *p);
float tat_get_f32(const uint8_t *p);

/* === Messages ============================================================== */

/* The 23-byte first output; returns TAT_FIRST_OUTPUT_LEN. */
size_t tat_encode_first_output(uint8_t *out);

/* One field byte: a building (type != TAT_NO_BUILDING) with `health`, otherwise
 * `infected` clipped to 127. */
uint8_t tat_encode_field(tat_building_type type, double health, uint32_t infected);

/* World mask (bit a = action a) -> wire mask (bit 9 - a = action a). */
uint16_t tat_encode_valid(uint16_t world_mask);

/* The regular output of `w` into `out` (at least TAT_MAX_OUTPUT_LEN bytes);
 * returns its length. `extra_flags` may carry TAT_FLAG_REJECTED or TAT_FLAG_ROLLOUT
 * (or terminal / truncated, which are also read from the world); the sparse bit is
 * decided here and unknown bits are dropped. */
size_t tat_encode_state(const tat_world *w, float reward, uint8_t extra_flags, uint8_t *out);

#endif
