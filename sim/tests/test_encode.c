/* test_encode.c — encode.c against protocol.h: numbers, field bytes, the mask,
 * the sparse/dense choice, and the board fixture helper. */
#include "test.h"

#include "board.h"
#include "check.h"
#include "encode.h"

/* === Numbers =============================================================== */

TEST(f32_and_u16_are_big_endian) {
    uint8_t b[4];
    tat_put_f32(b, 1.0f);
    ASSERT_MEM_EQ(b, "\x3f\x80\x00\x00", 4);
    tat_put_f32(b, 30.0f);
    ASSERT_MEM_EQ(b, "\x41\xf0\x00\x00", 4);
    tat_put_f32(b, -2.5f);
    ASSERT_MEM_EQ(b, "\xc0\x20\x00\x00", 4);
    ASSERT(tat_get_f32(b) == -2.5f);
    tat_put_u16(b, 0x03f2);
    ASSERT_MEM_EQ(b, "\x03\xf2", 2);
    ASSERT_EQ_INT(tat_get_u16(b), 0x03f2);
}

TEST(layout_macros_follow_the_drawing) {
    ASSERT_EQ_INT(TAT_FIRST_OUTPUT_LEN, 23);
    ASSERT_EQ_INT(TAT_HEADER_LEN, 13);
    ASSERT_EQ_INT(TAT_DENSE_LEN, 182);
    ASSERT_EQ_INT(TAT_SPARSE_MAX, 56);
    ASSERT_EQ_INT(TAT_SPARSE_LEN(56), 183);
    ASSERT_EQ_INT(TAT_MAX_OUTPUT_LEN, 183);
    ASSERT_EQ_INT(TAT_INPUT(TAT_CTL_RESTORE, 0), 0x60);
    ASSERT_EQ_INT(TAT_INPUT_CTL(0x9f), TAT_CTL_TERMINATE);
    ASSERT_EQ_INT(TAT_INPUT_ACTION(0x9f), 31);
}

TEST(first_output) {
    uint8_t out[TAT_FIRST_OUTPUT_LEN];
    ASSERT_EQ_INT(tat_encode_first_output(out), 23);
    ASSERT_MEM_EQ(out, "\x0d\x0a\x05" "\x43\xfa\x00\x00" "\x42\xc8\x00\x00" "\x43\xfa\x00\x00"
                       "\x42\xc8\x00\x00" "\x43\xfa\x00\x00", 23);
}

/* === Field bytes =========================================================== */

TEST(field_byte_health_sixteenths) {
    ASSERT_EQ_INT(tat_encode_field(TAT_MAIN, 500, 0), 0x8f);
    ASSERT_EQ_INT(tat_encode_field(TAT_WALL, 468.75, 0), 0xce);  /* exactly 15/16 */
    ASSERT_EQ_INT(tat_encode_field(TAT_WALL, 468.76, 0), 0xcf);
    ASSERT_EQ_INT(tat_encode_field(TAT_HOUSE, 6.25, 0), 0x90);   /* exactly 1/16 */
    ASSERT_EQ_INT(tat_encode_field(TAT_HOUSE, 6.26, 0), 0x91);
    ASSERT_EQ_INT(tat_encode_field(TAT_TURRET, 250, 0), 0xa7);
    ASSERT_EQ_INT(tat_encode_field(TAT_TESLA, 100, 0), 0xbf);
    /* Clamped: a zero-health building is never sent, but must not wrap. */
    ASSERT_EQ_INT(tat_encode_field(TAT_TESLA, 0, 0), 0xb0);
    ASSERT_EQ_INT(tat_encode_field(TAT_TESLA, -5, 0), 0xb0);
    ASSERT_EQ_INT(tat_encode_field(TAT_TESLA, 1e9, 0), 0xbf);
    ASSERT_EQ_INT(tat_encode_field(TAT_TESLA, NAN, 0), 0xb0);
}

TEST(field_byte_every_health_step) {
    for (int t = 0; t < TAT_BUILDING_TYPES; t++)
        for (int h = 0; h < 16; h++) {
            double max = TAT_BUILDING_MAX_HEALTH[t];
            double top = max * (h + 1) / 16.0; /* top of the (h/16, (h+1)/16] bucket */
            uint8_t want = (uint8_t)(0x80 | t << 4 | h);
            ASSERT_EQ_INT(tat_encode_field((tat_building_type)t, top, 0), want);
            ASSERT_EQ_INT(tat_encode_field((tat_building_type)t, top - max / 64, 0), want);
        }
}

TEST(field_byte_infected_and_buildings_hide_them) {
    ASSERT_EQ_INT(tat_encode_field(TAT_NO_BUILDING, 0, 0), 0x00);
    ASSERT_EQ_INT(tat_encode_field(TAT_NO_BUILDING, 0, 1), 0x01);
    ASSERT_EQ_INT(tat_encode_field(TAT_NO_BUILDING, 0, 127), 0x7f);
    ASSERT_EQ_INT(tat_encode_field(TAT_NO_BUILDING, 0, 128), 0x7f);
    ASSERT_EQ_INT(tat_encode_field(TAT_NO_BUILDING, 0, UINT32_MAX), 0x7f);
    ASSERT_EQ_INT(tat_encode_field(TAT_WALL, 500, 40), 0xcf);
}

/* === Valid mask ============================================================ */

TEST(valid_mask_bit_order) {
    for (unsigned a = 0; a < TAT_ACTIONS; a++)
        ASSERT_EQ_INT(tat_encode_valid((uint16_t)(1u << a)), 1u << (9 - a));
    ASSERT_EQ_INT(tat_encode_valid(0x3ff), 0x3ff);
    ASSERT_EQ_INT(tat_encode_valid(0xfc00), 0); /* no such actions */
    /* Idle, moves, house, wall: the initial state's 0x03f2. */
    ASSERT_EQ_INT(tat_encode_valid(0x1 | 0x1e | 0x20 | 0x100), 0x03f2);
}

/* === Whole states ========================================================== */

static tat_params params_1s(void) {
    tat_params p;
    tat_params_init(&p, 1.0, 1000.0);
    return p;
}

TEST(initial_state_bytes) {
    tat_params p = params_1s();
    tat_world *w = tat_world_new(&p);
    ASSERT(w);
    uint8_t out[TAT_MAX_OUTPUT_LEN];
    size_t n = tat_encode_state(w, 0.0f, 0, out);
    tat_world_free(w);
    ASSERT_EQ_INT(n, 18);
    ASSERT_MEM_EQ(out, "\0\0\0\0" "\x41\xf0\0\0" "\x06\x06" "\x03\xf2" "\x02" "\x00\x01" "\x8f\x06\x0b", 18);
    ASSERT(check_output(out, n) == NULL);
}

/* A world with the first `walls` fields (spawner and main skipped) walled. */
static tat_world *walled_world(const tat_params *p, int walls) {
    tat_world *w = tat_world_new(p);
    tat_rng rng;
    tat_rng_seed(&rng, 1);
    for (int f = 0; w && walls > 0 && f < TAT_FIELDS; f++)
        if (f != TAT_SPAWNER_FIELD && f != TAT_MAIN_FIELD && tat_world_put_building(w, &rng, f, TAT_WALL, 0))
            walls--;
    return w;
}

TEST(sparse_iff_at_most_56_nonempty) {
    tat_params p = params_1s();
    uint8_t out[TAT_MAX_OUTPUT_LEN];
    for (int walls = 0; walls <= 120; walls++) {
        tat_world *w = walled_world(&p, walls);
        ASSERT(w);
        size_t n = tat_encode_state(w, 1.0f, 0, out);
        tat_world_free(w);
        ASSERT(check_output(out, n) == NULL);
        int fields = walls + 1; /* and the main building */
        if (fields <= 56) {
            ASSERT(out[TAT_OFF_FLAGS] & TAT_FLAG_SPARSE);
            ASSERT_EQ_INT(n, 15 + 3 * fields);
            ASSERT_EQ_INT(tat_get_u16(out + TAT_OFF_SPARSE_COUNT), fields);
        } else {
            ASSERT(!(out[TAT_OFF_FLAGS] & TAT_FLAG_SPARSE));
            ASSERT_EQ_INT(n, 182);
        }
    }
}

TEST(extra_flags_rejected_and_rollout_kept_sparse_dropped) {
    tat_params p = params_1s();
    tat_world *w = walled_world(&p, 60);
    ASSERT(w);
    uint8_t out[TAT_MAX_OUTPUT_LEN];
    tat_encode_state(w, 0.0f, 0xff, out);
    tat_world_free(w);
    /* Unknown bits and the sparse bit are the encoder's to decide; terminal,
     * truncated, rejected and rollout from the caller are kept. 61 fields: dense. */
    ASSERT_EQ_INT(out[TAT_OFF_FLAGS],
                  TAT_FLAG_TERMINAL | TAT_FLAG_TRUNCATED | TAT_FLAG_REJECTED | TAT_FLAG_ROLLOUT);
}

/* === Board fixture ========================================================= */

TEST(board_round_trip) {
    static const char *const rows[TAT_MAP_SIZE] = {
        "1.....5.....9", ".............", "..WHTE.......", ".............",
        ".............", ".............", ".............", ".............",
        ".............", ".............", ".............", "......M......",
        "2...........7",
    };
    tat_params p = params_1s();
    tat_rng rng;
    tat_rng_seed(&rng, 7);
    tat_world *w = tat_world_new(&p);
    ASSERT(w);
    const char *err = board_apply(w, &rng, rows, NULL);
    bool extra = board_spawn(w, &rng, 9, 9, 12);
    char got[TAT_MAP_SIZE][TAT_MAP_SIZE + 1];
    board_render(w, got);
    tat_world_free(w);
    ASSERT(err == NULL);
    ASSERT(extra);
    ASSERT(strcmp(got[9], ".........+...") == 0);
    strcpy(got[9], rows[9]);
    for (int y = 0; y < TAT_MAP_SIZE; y++) ASSERT(strcmp(got[y], rows[y]) == 0);
}

TEST(board_rejects_bad_boards) {
    static const char *const no_main[TAT_MAP_SIZE] = {
        ".............", ".............", ".............", ".............", ".............",
        ".............", ".............", ".............", ".............", ".............",
        ".............", ".............", ".............",
    };
    static const char *const bad_char[TAT_MAP_SIZE] = {
        "......x......", ".............", ".............", ".............", ".............",
        ".............", ".............", ".............", ".............", ".............",
        ".............", "......M......", ".............",
    };
    ASSERT(board_check(no_main) != NULL);
    ASSERT(board_check(bad_char) != NULL);
}

int main(void) { return RUN_TESTS(); }
