/* board.h — ASCII boards for tests (header-only): parse a board into a world and
 * render a world back, in the format of tests/vectors/README.md.
 *
 *   static const char *const rows[13] = {"1.....5......", ..., "......M......", ...};
 *   const char *err = board_apply(world, &rng, rows, NULL);   // NULL: success
 *
 * Characters: '.' empty, 'M' main (only at [6, 11]), 'H' house, 'T' turret,
 * 'E' tesla, 'W' wall, '1'-'9' infected; board_render writes '+' for 10 or more.
 * Buildings are placed first, then the infected spawn at their fields' centres
 * (uniform bias), so they react to every building of the board. */
#ifndef TAT_TEST_BOARD_H
#define TAT_TEST_BOARD_H

#include <string.h>

#include "fixtures.h"
#include "world.h"

#define BOARD_LETTERS "MHTEW" /* indexed by tat_building_type */

/* The building type of a board character, or TAT_NO_BUILDING. */
static inline tat_building_type board_type(char c) {
    const char *p = c ? strchr(BOARD_LETTERS, c) : NULL;
    return p ? (tat_building_type)(p - BOARD_LETTERS) : TAT_NO_BUILDING;
}

/* Spawn `count` infected at the centre of field [x, y]; false on failure. */
static inline bool board_spawn(tat_world *w, tat_rng *rng, int x, int y, unsigned count) {
    for (unsigned i = 0; i < count; i++)
        if (!tat_world_spawn_infected(w, rng, x + 0.5, y + 0.5, false)) return false;
    return true;
}

/* Check the board's shape and characters; NULL when it is well-formed. */
static inline const char *board_check(const char *const rows[TAT_MAP_SIZE]) {
    bool main_seen = false;
    for (int y = 0; y < TAT_MAP_SIZE; y++) {
        if (!rows[y] || strlen(rows[y]) != TAT_MAP_SIZE) return "a row is not 13 characters";
        for (int x = 0; x < TAT_MAP_SIZE; x++) {
            char c = rows[y][x];
            if (c == 'M') {
                if (TAT_FIELD(x, y) != TAT_MAIN_FIELD) return "M must be at [6, 11]";
                main_seen = true;
            } else if (c != '.' && !(c >= '1' && c <= '9') && board_type(c) == TAT_NO_BUILDING) {
                return "unknown board character";
            }
        }
    }
    return main_seen ? NULL : "the board has no main building";
}

/* Build the board into w (a world at s0): buildings with health[field] (0 or
 * health == NULL: full), then the infected. NULL on success, else why not. */
static inline const char *board_apply(tat_world *w, tat_rng *rng, const char *const rows[TAT_MAP_SIZE],
                                      const double *health) {
    const char *err = board_check(rows);
    if (err) return err;
    for (int f = 0; f < TAT_FIELDS; f++) {
        tat_building_type t = board_type(rows[TAT_FIELD_Y(f)][TAT_FIELD_X(f)]);
        double hp = health ? health[f] : 0.0;
        if (t == TAT_MAIN) {
            if (hp > 0 && !tat_world_set_health(w, f, hp)) return "cannot set the main building's health";
        } else if (t != TAT_NO_BUILDING && !tat_world_put_building(w, rng, f, t, hp)) {
            return "cannot put a building there";
        }
    }
    for (int f = 0; f < TAT_FIELDS; f++) {
        char c = rows[TAT_FIELD_Y(f)][TAT_FIELD_X(f)];
        if (c >= '1' && c <= '9' && !board_spawn(w, rng, TAT_FIELD_X(f), TAT_FIELD_Y(f), (unsigned)(c - '0')))
            return "cannot spawn infected";
    }
    return NULL;
}

/* Render w into rows[y] (13 characters and a NUL each). */
static inline void board_render(const tat_world *w, char rows[TAT_MAP_SIZE][TAT_MAP_SIZE + 1]) {
    for (int y = 0; y < TAT_MAP_SIZE; y++) {
        for (int x = 0; x < TAT_MAP_SIZE; x++) {
            int f = TAT_FIELD(x, y);
            tat_building_type t = tat_world_building(w, f, NULL);
            uint32_t n = tat_world_infected_on(w, f);
            char c = n == 0 ? '.' : n < 10 ? (char)('0' + n) : '+';
            rows[y][x] = (unsigned)t < TAT_BUILDING_TYPES ? BOARD_LETTERS[t] : c;
        }
        rows[y][TAT_MAP_SIZE] = '\0';
    }
}

#endif
