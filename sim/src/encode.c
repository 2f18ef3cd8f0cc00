/* encode.c — the byte layout of protocol.h, written from the world's accessors. */
#include "encode.h"

#include <assert.h>
#include <math.h>
#include <string.h>

static_assert(TAT_WIRE_FIELDS == TAT_FIELDS, "protocol.h and world.h disagree on the map");
static_assert(TAT_WIRE_ACTIONS == TAT_ACTIONS, "protocol.h and world.h disagree on actions");
static_assert(TAT_WIRE_BUILDING_TYPES == TAT_BUILDING_TYPES, "building types differ");
static_assert(TAT_MAX_OUTPUT_LEN == 183, "the longest message is a 56-field sparse map");
static_assert(sizeof(float) == 4, "f32 on the wire needs a 32-bit float");

/* === Numbers =============================================================== */

/* Write v big-endian at p. */
void tat_put_u16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)(v >> 8);
    p[1] = (uint8_t)v;
}

/* Write the IEEE 754 bits of v big-endian at p. */
void tat_put_f32(uint8_t *p, float v) {
    uint32_t bits;
    memcpy(&bits, &v, sizeof bits);
    p[0] = (uint8_t)(bits >> 24);
    p[1] = (uint8_t)(bits >> 16);
    p[2] = (uint8_t)(bits >> 8);
    p[3] = (uint8_t)bits;
}

/* Read a big-endian u16 at p. */
uint16_t tat_get_u16(const uint8_t *p) { return (uint16_t)((p[0] << 8) | p[1]); }

/* Read a big-endian f32 at p. */
float tat_get_f32(const uint8_t *p) {
    uint32_t bits = ((uint32_t)p[0] << 24) | ((uint32_t)p[1] << 16) | ((uint32_t)p[2] << 8) | p[3];
    float v;
    memcpy(&v, &bits, sizeof v);
    return v;
}

/* === First output ========================================================== */

/* Map size, action count, building types, then the maximum healths. */
size_t tat_encode_first_output(uint8_t *out) {
    out[TAT_FIRST_OFF_SIZE] = TAT_WIRE_MAP_SIZE;
    out[TAT_FIRST_OFF_ACTIONS] = TAT_WIRE_ACTIONS;
    out[TAT_FIRST_OFF_TYPES] = TAT_WIRE_BUILDING_TYPES;
    for (int t = 0; t < TAT_BUILDING_TYPES; t++)
        tat_put_f32(out + TAT_FIRST_OFF_HEALTH + 4 * t, (float)TAT_BUILDING_MAX_HEALTH[t]);
    return TAT_FIRST_OUTPUT_LEN;
}

/* === Fields ================================================================ */

/* Sixteenths of the maximum health, reduced by one: ceil(16 hp / max) - 1 in [0, 15]. */
static unsigned health_sixteenths(tat_building_type type, double health) {
    double q = ceil(TAT_FIELD_HEALTH_STEPS * health / TAT_BUILDING_MAX_HEALTH[type]) - 1.0;
    if (!(q > 0.0)) return 0; /* also NaN */
    if (q > TAT_FIELD_HEALTH_MASK) return TAT_FIELD_HEALTH_MASK;
    return (unsigned)q;
}

/* `1ttt hhhh` for a building, `0ccc cccc` otherwise. */
uint8_t tat_encode_field(tat_building_type type, double health, uint32_t infected) {
    if ((unsigned)type < TAT_BUILDING_TYPES)
        return (uint8_t)(TAT_FIELD_BUILDING | ((unsigned)type << TAT_FIELD_TYPE_SHIFT) |
                         health_sixteenths(type, health));
    return (uint8_t)(infected > TAT_FIELD_INFECTED_MAX ? TAT_FIELD_INFECTED_MAX : infected);
}

/* Bit a -> bit 9 - a, for the ten actions. */
uint16_t tat_encode_valid(uint16_t world_mask) {
    uint16_t wire = 0;
    for (unsigned a = 0; a < TAT_WIRE_ACTIONS; a++)
        if (world_mask & (1u << a)) wire |= TAT_VALID_BIT(a);
    return wire;
}

/* One pass over the map writing both forms: every field byte into `dense`, and the
 * (byte, x, y) triplets of the non-empty ones, in field order, into `triplets`; returns
 * how many are non-empty. The buildings come as a short list, the infected as one array:
 * this runs on every step. */
static int encode_fields(const tat_world *w, uint8_t dense[TAT_WIRE_FIELDS],
                         uint8_t triplets[TAT_WIRE_FIELDS * TAT_SPARSE_ENTRY_LEN]) {
    uint8_t building_byte[TAT_FIELDS] = {0}, with_building[TAT_FIELDS];
    int buildings = tat_world_building_fields(w, with_building);
    for (int i = 0; i < buildings; i++) {
        double health = 0.0;
        tat_building_type type = tat_world_building(w, with_building[i], &health);
        building_byte[with_building[i]] = tat_encode_field(type, health, 0);
    }
    const uint32_t *counts = tat_world_infected_counts(w);
    int n = 0;
    for (int y = 0, f = 0; y < TAT_WIRE_MAP_SIZE; y++)
        for (int x = 0; x < TAT_WIRE_MAP_SIZE; x++, f++) {
            uint32_t c = counts[f];
            uint8_t byte = building_byte[f] ? building_byte[f]
                                            : (uint8_t)(c > TAT_FIELD_INFECTED_MAX ? TAT_FIELD_INFECTED_MAX : c);
            dense[f] = byte;
            if (!byte) continue;
            if (n < TAT_WIRE_FIELDS) {
                uint8_t *t = triplets + TAT_SPARSE_ENTRY_LEN * n;
                t[0] = byte, t[1] = (uint8_t)x, t[2] = (uint8_t)y;
            }
            n++;
        }
    return n;
}

/* === Regular output ======================================================== */

/* The 13-byte header. */
static void encode_header(const tat_world *w, float reward, uint8_t flags, uint8_t *out) {
    int x = 0, y = 0;
    tat_world_target(w, &x, &y);
    tat_put_f32(out + TAT_OFF_REWARD, reward);
    tat_put_f32(out + TAT_OFF_GOLD, (float)tat_world_gold(w));
    out[TAT_OFF_TARGET_X] = (uint8_t)x;
    out[TAT_OFF_TARGET_Y] = (uint8_t)y;
    tat_put_u16(out + TAT_OFF_VALID, tat_encode_valid(tat_world_valid_actions(w)));
    out[TAT_OFF_FLAGS] = flags;
}

/* Header, then the sparse map when at most 56 fields are non-empty, else the dense one. */
size_t tat_encode_state(const tat_world *w, float reward, uint8_t extra_flags, uint8_t *out) {
    uint8_t dense[TAT_WIRE_FIELDS], triplets[TAT_WIRE_FIELDS * TAT_SPARSE_ENTRY_LEN];
    int nonempty = encode_fields(w, dense, triplets);
    uint8_t flags =
        extra_flags & (TAT_FLAG_TERMINAL | TAT_FLAG_TRUNCATED | TAT_FLAG_REJECTED | TAT_FLAG_ROLLOUT);
    if (tat_world_terminal(w)) flags |= TAT_FLAG_TERMINAL;
    if (tat_world_truncated(w)) flags |= TAT_FLAG_TRUNCATED;
    if (nonempty <= TAT_SPARSE_MAX) flags |= TAT_FLAG_SPARSE;
    encode_header(w, reward, flags, out);
    if (flags & TAT_FLAG_SPARSE) { /* count, then the triplets in increasing field index */
        tat_put_u16(out + TAT_OFF_SPARSE_COUNT, (uint16_t)nonempty);
        memcpy(out + TAT_OFF_SPARSE_ENTRIES, triplets, (size_t)nonempty * TAT_SPARSE_ENTRY_LEN);
        return TAT_SPARSE_LEN((size_t)nonempty);
    }
    memcpy(out + TAT_OFF_MAP, dense, TAT_WIRE_FIELDS);
    return TAT_DENSE_LEN;
}
