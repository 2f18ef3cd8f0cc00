/* test_vectors.c — the shared vectors (every .json in tests/vectors/), byte for byte:
 * field bytes, board states through the encoder, and input sequences through a
 * session. The format is described in tests/vectors/README.md. The directory is
 * ../tests/vectors (make runs the tests from sim/) or $TAT_VECTORS_DIR. */
#include "test.h"

#include <dirent.h>

#include "board.h"
#include "encode.h"
#include "json.h"
#include "session.h"

enum { HEX_MAX = 512, MAX_FILES = 32 };

/* === Helpers =============================================================== */

/* Decode a hex string with insignificant spaces; returns the byte count or -1. */
static int hex_decode(const char *hex, uint8_t *out, int cap) {
    int n = 0, half = -1;
    for (const char *p = hex; p && *p; p++) {
        if (*p == ' ') continue;
        int v = isdigit((unsigned char)*p) ? *p - '0' : (*p >= 'a' && *p <= 'f') ? *p - 'a' + 10 : -1;
        if (v < 0) return -1;
        if (half < 0) {
            half = v;
        } else {
            if (n >= cap) return -1;
            out[n++] = (uint8_t)(half << 4 | v);
            half = -1;
        }
    }
    return half < 0 && hex ? n : -1;
}

/* Print expected and actual bytes of a failing case. */
static void report(const char *name, const uint8_t *want, int nwant, const uint8_t *got, int ngot) {
    fprintf(stderr, "  vector %s:\n    want (%d):", name, nwant);
    for (int i = 0; i < nwant; i++) fprintf(stderr, "%s%02x", i % 4 ? "" : " ", want[i]);
    fprintf(stderr, "\n    got  (%d):", ngot);
    for (int i = 0; i < ngot; i++) fprintf(stderr, "%s%02x", i % 4 ? "" : " ", got[i]);
    fprintf(stderr, "\n");
}

/* Compare, reporting on mismatch; true when equal. */
static bool same(const char *name, const uint8_t *want, int nwant, const uint8_t *got, int ngot) {
    if (nwant == ngot && memcmp(want, got, (size_t)ngot) == 0) return true;
    report(name, want, nwant, got, ngot);
    return false;
}

/* The vectors directory. */
static const char *vectors_dir(void) {
    const char *d = getenv("TAT_VECTORS_DIR");
    return d && *d ? d : "../tests/vectors";
}

/* Parse every *.json of the directory whose "kind" is `kind`; returns how many were
 * loaded into docs[] (the caller frees them), -1 on a parse error. */
static int load_kind(const char *kind, json *docs[MAX_FILES]) {
    DIR *dir = opendir(vectors_dir());
    if (!dir) {
        fprintf(stderr, "  cannot open %s\n", vectors_dir());
        return -1;
    }
    int n = 0, bad = 0;
    struct dirent *e;
    while ((e = readdir(dir)) && n < MAX_FILES) {
        size_t len = strlen(e->d_name);
        if (len < 5 || strcmp(e->d_name + len - 5, ".json") != 0) continue;
        char path[1024], err[160];
        snprintf(path, sizeof path, "%s/%s", vectors_dir(), e->d_name);
        json *doc = json_parse_file(path, err, sizeof err);
        if (!doc) {
            fprintf(stderr, "  %s: %s\n", path, err);
            bad = 1;
        } else if (json_str(json_get(doc, "kind")) && strcmp(json_str(json_get(doc, "kind")), kind) == 0) {
            docs[n++] = doc;
        } else {
            json_free(doc);
        }
    }
    closedir(dir);
    if (bad) {
        while (n > 0) json_free(docs[--n]);
        return -1;
    }
    return n;
}

/* === Field vectors ========================================================= */

/* One field case; true when it passes. */
static bool field_case(const json *c) {
    const char *name = json_str(json_get(c, "name"));
    const char *letter = json_str(json_get(c, "building"));
    tat_building_type t = letter ? board_type(letter[0]) : TAT_NO_BUILDING;
    uint8_t want[1], got[1];
    if (!name || (letter && t == TAT_NO_BUILDING) || hex_decode(json_str(json_get(c, "byte")), want, 1) != 1) {
        fprintf(stderr, "  malformed field case %s\n", name ? name : "?");
        return false;
    }
    got[0] = tat_encode_field(t, json_num(json_get(c, "health"), 0),
                              (uint32_t)json_num(json_get(c, "infected"), 0));
    return same(name, want, 1, got, 1);
}

TEST(field_vectors) {
    json *docs[MAX_FILES];
    int ndocs = load_kind("field", docs), failed = 0, ran = 0;
    ASSERT(ndocs >= 1);
    for (int d = 0; d < ndocs; d++) {
        const json *cases = json_get(docs[d], "cases");
        for (size_t i = 0; i < json_len(cases); i++, ran++) failed += !field_case(json_at(cases, i));
        json_free(docs[d]);
    }
    ASSERT(ran >= 30);
    ASSERT_EQ_INT(failed, 0);
}

/* === Encode vectors ======================================================== */

/* Build a case's state into w; NULL on success, else why not. */
static const char *encode_setup(const json *c, tat_world *w, tat_rng *rng) {
    const json *board = json_get(c, "board"), *target = json_get(c, "target");
    const char *rows[TAT_MAP_SIZE];
    double health[TAT_FIELDS] = {0};
    if (json_len(board) != TAT_MAP_SIZE || json_len(target) != 2) return "needs board and target";
    for (int y = 0; y < TAT_MAP_SIZE; y++) rows[y] = json_str(json_at(board, (size_t)y));
    const json *hs = json_get(c, "health"), *inf = json_get(c, "infected");
    for (size_t i = 0; i < json_len(hs); i++) {
        const json *h = json_at(hs, i);
        int x = (int)json_num(json_get(h, "x"), -1), y = (int)json_num(json_get(h, "y"), -1);
        if (x < 0 || x >= TAT_MAP_SIZE || y < 0 || y >= TAT_MAP_SIZE) return "health off the map";
        health[TAT_FIELD(x, y)] = json_num(json_get(h, "health"), 0);
    }
    const char *err = board_apply(w, rng, rows, health);
    if (err) return err;
    for (size_t i = 0; i < json_len(inf); i++) {
        const json *h = json_at(inf, i);
        int x = (int)json_num(json_get(h, "x"), -1), y = (int)json_num(json_get(h, "y"), -1);
        if (x < 0 || x >= TAT_MAP_SIZE || y < 0 || y >= TAT_MAP_SIZE) return "infected off the map";
        if (!board_spawn(w, rng, x, y, (unsigned)json_num(json_get(h, "count"), 0))) return "spawn failed";
    }
    tat_world_set_gold(w, json_num(json_get(c, "gold"), -1));
    if (!tat_world_set_target(w, (int)json_num(json_at(target, 0), -1), (int)json_num(json_at(target, 1), -1)))
        return "bad target";
    return NULL;
}

/* One encode case; true when it passes. */
static bool encode_case(const json *c, const tat_params *p) {
    const char *name = json_str(json_get(c, "name"));
    uint8_t want[HEX_MAX], got[TAT_MAX_OUTPUT_LEN];
    int nwant = hex_decode(json_str(json_get(c, "expect")), want, HEX_MAX);
    tat_world *w = tat_world_new(p);
    tat_rng rng;
    tat_rng_seed(&rng, 12345);
    const char *err = !name ? "no name" : nwant < 0 ? "bad expect" : !w ? "out of memory" : encode_setup(c, w, &rng);
    if (err) {
        fprintf(stderr, "  encode case %s: %s\n", name ? name : "?", err);
        tat_world_free(w);
        return false;
    }
    uint8_t extra = (uint8_t)json_num(json_get(c, "flags"), 0) & TAT_FLAG_REJECTED;
    int ngot = (int)tat_encode_state(w, (float)json_num(json_get(c, "reward"), 0), extra, got);
    tat_world_free(w);
    bool ok = same(name, want, nwant, got, ngot);
    if (ok && got[TAT_OFF_FLAGS] != (uint8_t)json_num(json_get(c, "flags"), -1)) {
        fprintf(stderr, "  encode case %s: \"flags\" disagrees with \"expect\"\n", name);
        ok = false;
    }
    return ok;
}

TEST(encode_vectors) {
    tat_params p;
    ASSERT(tat_params_init(&p, 1.0, 1000.0));
    json *docs[MAX_FILES];
    int ndocs = load_kind("encode", docs), failed = 0, ran = 0;
    ASSERT(ndocs >= 1);
    for (int d = 0; d < ndocs; d++) {
        const json *cases = json_get(docs[d], "cases");
        for (size_t i = 0; i < json_len(cases); i++, ran++) failed += !encode_case(json_at(cases, i), &p);
        json_free(docs[d]);
    }
    ASSERT(ran >= 6);
    ASSERT_EQ_INT(failed, 0);
}

/* === Session vectors ======================================================= */

/* Run one session case under `seed`; true when every reply matches. */
static bool session_case(const json *c, const uint8_t *first, int nfirst, uint64_t seed) {
    const char *name = json_str(json_get(c, "name"));
    const json *steps = json_get(c, "steps");
    tat_params p;
    if (!name || !tat_params_init(&p, json_num(json_get(c, "dt"), 1.0), json_num(json_get(c, "max_time"), 1000.0))) {
        fprintf(stderr, "  malformed session case %s\n", name ? name : "?");
        return false;
    }
    tat_rng rng;
    tat_rng_seed(&rng, seed);
    uint8_t want[HEX_MAX], got[TAT_MAX_OUTPUT_LEN], in[TAT_SEED_INPUT_LEN];
    int ngot = (int)tat_encode_first_output(got);
    bool ok = same("first_output", first, nfirst, got, ngot);
    tat_session *s = tat_session_new(&p, &rng);
    bool closed = false;
    for (size_t i = 0; ok && s && i < json_len(steps); i++) {
        const json *st = json_at(steps, i);
        int nwant = hex_decode(json_str(json_get(st, "out")), want, HEX_MAX);
        const json *close_j = json_get(st, "close");
        bool want_close = close_j && close_j->type == JSON_BOOL && close_j->boolean, close_now = false;
        int nin = hex_decode(json_str(json_get(st, "in")), in, sizeof in);
        if (closed || nwant < 0 || nin < 1) {
            fprintf(stderr, "  session case %s: malformed step %zu\n", name, i);
            ok = false;
            break;
        }
        /* one input: its bytes before the last (a seed's) answer nothing */
        int early = 0;
        for (int b = 0; b + 1 < nin; b++) early += tat_session_input(s, in[b], got, &close_now) != 0 || close_now;
        ngot = early ? -1 : (int)tat_session_input(s, in[nin - 1], got, &close_now);
        char label[160];
        snprintf(label, sizeof label, "%s step %zu (in %02x, seed %llu)", name, i, in[0], (unsigned long long)seed);
        ok = same(label, want, nwant, got, ngot);
        if (ok && close_now != want_close) {
            fprintf(stderr, "  %s: close is %d, expected %d\n", label, close_now, want_close);
            ok = false;
        }
        closed = close_now;
    }
    if (!s) fprintf(stderr, "  session case %s: out of memory\n", name);
    tat_session_free(s);
    return ok && s;
}

TEST(session_vectors) {
    json *docs[MAX_FILES];
    int ndocs = load_kind("session", docs), failed = 0, ran = 0;
    ASSERT(ndocs >= 1);
    static const uint64_t seeds[] = {0, 1, 42, 0xdeadbeefcafef00dULL};
    for (int d = 0; d < ndocs; d++) {
        uint8_t first[64];
        int nfirst = hex_decode(json_str(json_get(docs[d], "first_output")), first, 64);
        const json *cases = json_get(docs[d], "cases");
        for (size_t i = 0; i < json_len(cases); i++, ran++)
            for (size_t k = 0; k < sizeof seeds / sizeof *seeds; k++)
                failed += !session_case(json_at(cases, i), first, nfirst, seeds[k]);
        json_free(docs[d]);
    }
    ASSERT(ran >= 9);
    ASSERT_EQ_INT(failed, 0);
}

int main(void) { return RUN_TESTS(); }
