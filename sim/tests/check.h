/* check.h — structural checks of protocol messages for tests (header-only).
 *
 *   const char *why = check_output(msg, len);   // NULL: a well-formed regular output
 *
 * Checks everything a client may rely on without knowing the state: lengths
 * (dense 182, sparse 15 + 3n with n <= 56), flags and mask use only known bits,
 * targets and sparse coordinates lie on the map, sparse entries are non-empty and
 * strictly increasing, building types are 0-4, a dense map has more than 56
 * non-empty fields, rejected replies carry reward 0 and no rollout flag, a rollout
 * of an ended episode returns 0, an ended episode has no valid action, and the
 * main building stands unless the state is terminal. */
#ifndef TAT_TEST_CHECK_H
#define TAT_TEST_CHECK_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "encode.h"
#include "protocol.h"

/* A well-formed field byte (a building of a known type, or any count). */
static inline bool check_field_byte(uint8_t b) {
    return !TAT_FIELD_IS_BUILDING(b) || TAT_FIELD_TYPE(b) < TAT_WIRE_BUILDING_TYPES;
}

/* The map part of a regular output; NULL when well-formed. `main` receives the
 * main building's field byte, 0 when absent. */
static inline const char *check_map(const uint8_t *msg, size_t len, uint8_t *main) {
    *main = 0;
    if (!(msg[TAT_OFF_FLAGS] & TAT_FLAG_SPARSE)) {
        if (len != TAT_DENSE_LEN) return "dense output is not 182 bytes";
        int nonempty = 0;
        for (int f = 0; f < TAT_WIRE_FIELDS; f++) {
            uint8_t b = msg[TAT_OFF_MAP + f];
            if (!check_field_byte(b)) return "unknown building type";
            nonempty += b != 0;
        }
        if (nonempty <= TAT_SPARSE_MAX) return "dense map with at most 56 non-empty fields";
        *main = msg[TAT_OFF_MAP + TAT_FIELD(6, 11)];
        return NULL;
    }
    if (len < TAT_SPARSE_LEN(0)) return "sparse output shorter than 15 bytes";
    unsigned n = tat_get_u16(msg + TAT_OFF_SPARSE_COUNT);
    if (n > TAT_SPARSE_MAX) return "sparse count above 56";
    if (len != TAT_SPARSE_LEN(n)) return "sparse length is not 15 + 3n";
    int last = -1;
    for (unsigned i = 0; i < n; i++) {
        const uint8_t *e = msg + TAT_OFF_SPARSE_ENTRIES + TAT_SPARSE_ENTRY_LEN * i;
        if (e[1] >= TAT_WIRE_MAP_SIZE || e[2] >= TAT_WIRE_MAP_SIZE) return "sparse field off the map";
        int f = e[1] + TAT_WIRE_MAP_SIZE * e[2];
        if (f <= last) return "sparse fields not strictly increasing";
        if (e[0] == 0) return "sparse entry for an empty field";
        if (!check_field_byte(e[0])) return "unknown building type";
        if (f == TAT_FIELD(6, 11)) *main = e[0];
        last = f;
    }
    return NULL;
}

/* A whole regular output; NULL when well-formed. */
static inline const char *check_output(const uint8_t *msg, size_t len) {
    if (len < TAT_HEADER_LEN) return "shorter than the 13-byte header";
    uint8_t flags = msg[TAT_OFF_FLAGS];
    uint16_t valid = tat_get_u16(msg + TAT_OFF_VALID);
    float reward = tat_get_f32(msg + TAT_OFF_REWARD), gold = tat_get_f32(msg + TAT_OFF_GOLD);
    if (flags & ~TAT_FLAGS_KNOWN) return "unknown flag bits";
    if (valid & ~TAT_VALID_KNOWN) return "unknown valid-mask bits";
    if (msg[TAT_OFF_TARGET_X] >= TAT_WIRE_MAP_SIZE || msg[TAT_OFF_TARGET_Y] >= TAT_WIRE_MAP_SIZE)
        return "target off the map";
    if (!isfinite(reward) || reward < 0) return "reward not finite and >= 0";
    if (!isfinite(gold) || gold < 0) return "gold not finite and >= 0";
    if ((flags & TAT_FLAG_REJECTED) && reward != 0) return "rejected with a non-zero reward";
    if ((flags & TAT_FLAG_REJECTED) && (flags & TAT_FLAG_ROLLOUT)) return "rejected and rollout both set";
    if ((flags & TAT_FLAG_ROLLOUT) && (flags & (TAT_FLAG_TERMINAL | TAT_FLAG_TRUNCATED)) && reward != 0)
        return "rollout of an ended episode with a non-zero return";
    if ((flags & (TAT_FLAG_TERMINAL | TAT_FLAG_TRUNCATED)) && valid != 0)
        return "valid actions after the episode ended";
    if (!(flags & (TAT_FLAG_TERMINAL | TAT_FLAG_TRUNCATED)) && !(valid & TAT_VALID_BIT(0)))
        return "idle invalid while the episode runs";
    uint8_t main = 0;
    const char *why = check_map(msg, len, &main);
    if (why) return why;
    bool main_stands = TAT_FIELD_IS_BUILDING(main) && TAT_FIELD_TYPE(main) == 0;
    if (main_stands == ((flags & TAT_FLAG_TERMINAL) != 0))
        return "main building present iff not terminal violated";
    return NULL;
}

/* Length of the regular output at the start of buf (given at least 15 bytes when
 * sparse, 13 otherwise), from its header alone. */
static inline size_t check_output_len(const uint8_t *buf) {
    if (!(buf[TAT_OFF_FLAGS] & TAT_FLAG_SPARSE)) return TAT_DENSE_LEN;
    return TAT_SPARSE_LEN((size_t)tat_get_u16(buf + TAT_OFF_SPARSE_COUNT));
}

#endif
