/* json.h — a tiny JSON reader for the test vectors (header-only, tests only).
 *
 *   char err[128];
 *   json *doc = json_parse_file("../tests/vectors/session.json", err, sizeof err);
 *   const json *cases = json_get(doc, "cases");
 *   for (size_t i = 0; i < json_len(cases); i++) ... json_at(cases, i) ...
 *   json_free(doc);
 *
 * Full JSON syntax; strings keep \uXXXX escapes below 0x80 only (the vectors are
 * ASCII). Errors are values: NULL plus a message with the byte offset. */
#ifndef TAT_TEST_JSON_H
#define TAT_TEST_JSON_H

#include <ctype.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef enum { JSON_NULL, JSON_BOOL, JSON_NUMBER, JSON_STRING, JSON_ARRAY, JSON_OBJECT } json_type;

typedef struct json json;
struct json {
    json_type type;
    bool boolean;
    double number;
    char *string;  /* JSON_STRING */
    json **items;  /* JSON_ARRAY and JSON_OBJECT values */
    char **keys;   /* JSON_OBJECT keys, parallel to items */
    size_t count;
};

typedef struct {
    const char *text, *p;
    char *err;
    size_t errlen;
} json_parser;

/* === Tree ================================================================== */

/* Free a value and everything below it. */
static inline void json_free(json *v) {
    if (!v) return;
    for (size_t i = 0; i < v->count; i++) {
        json_free(v->items[i]);
        if (v->keys) free(v->keys[i]);
    }
    free(v->items);
    free(v->keys);
    free(v->string);
    free(v);
}

/* The value under `key` of an object, or NULL. */
static inline const json *json_get(const json *obj, const char *key) {
    if (!obj || obj->type != JSON_OBJECT) return NULL;
    for (size_t i = 0; i < obj->count; i++)
        if (strcmp(obj->keys[i], key) == 0) return obj->items[i];
    return NULL;
}

/* Element i of an array, or NULL. */
static inline const json *json_at(const json *arr, size_t i) {
    return arr && arr->type == JSON_ARRAY && i < arr->count ? arr->items[i] : NULL;
}

/* Elements of an array (0 for anything else). */
static inline size_t json_len(const json *arr) {
    return arr && arr->type == JSON_ARRAY ? arr->count : 0;
}

/* A number, or `fallback` when v is absent or not a number. */
static inline double json_num(const json *v, double fallback) {
    return v && v->type == JSON_NUMBER ? v->number : fallback;
}

/* A string, or NULL. */
static inline const char *json_str(const json *v) {
    return v && v->type == JSON_STRING ? v->string : NULL;
}

/* === Parser ================================================================ */

static inline json *json_value_(json_parser *ps, int depth);

/* Record the first error with its offset; returns NULL for chaining. */
static inline json *json_fail_(json_parser *ps, const char *what) {
    if (ps->err[0] == '\0')
        snprintf(ps->err, ps->errlen, "%s at byte %zu", what, (size_t)(ps->p - ps->text));
    return NULL;
}

static inline void json_ws_(json_parser *ps) {
    while (*ps->p == ' ' || *ps->p == '\t' || *ps->p == '\n' || *ps->p == '\r') ps->p++;
}

/* Append value (and key) to an array or object; false when out of memory. */
static inline bool json_push_(json *v, json *item, char *key) {
    json **items = realloc(v->items, (v->count + 1) * sizeof *items);
    if (!items) return false;
    v->items = items;
    if (v->type == JSON_OBJECT) {
        char **keys = realloc(v->keys, (v->count + 1) * sizeof *keys);
        if (!keys) return false;
        v->keys = keys;
        v->keys[v->count] = key;
    }
    v->items[v->count++] = item;
    return true;
}

/* A string literal starting at '"'; returns a malloc'd copy or NULL. */
static inline char *json_string_(json_parser *ps) {
    size_t cap = 16, n = 0;
    char *s = malloc(cap);
    if (!s) return (char *)json_fail_(ps, "out of memory");
    for (ps->p++; *ps->p != '"'; ps->p++) {
        char c = *ps->p;
        if (c == '\0' || (unsigned char)c < 0x20) goto bad;
        if (c == '\\') {
            switch (*++ps->p) {
            case '"': c = '"'; break;
            case '\\': c = '\\'; break;
            case '/': c = '/'; break;
            case 'b': c = '\b'; break;
            case 'f': c = '\f'; break;
            case 'n': c = '\n'; break;
            case 'r': c = '\r'; break;
            case 't': c = '\t'; break;
            case 'u': {
                unsigned code = 0;
                for (int i = 0; i < 4; i++) {
                    int h = tolower((unsigned char)*++ps->p);
                    if (!isxdigit(h)) goto bad;
                    code = code * 16 + (unsigned)(isdigit(h) ? h - '0' : h - 'a' + 10);
                }
                if (code >= 0x80) goto bad;
                c = (char)code;
                break;
            }
            default: goto bad;
            }
        }
        if (n + 2 > cap) {
            char *t = realloc(s, cap *= 2);
            if (!t) goto bad;
            s = t;
        }
        s[n++] = c;
    }
    ps->p++;
    s[n] = '\0';
    return s;
bad:
    free(s);
    return (char *)json_fail_(ps, "bad string");
}

/* Elements of an array or members of an object, after the opening bracket. */
static inline json *json_container_(json_parser *ps, json *v, char close, int depth) {
    ps->p++;
    json_ws_(ps);
    if (*ps->p == close) {
        ps->p++;
        return v;
    }
    for (;;) {
        char *key = NULL;
        json_ws_(ps);
        if (v->type == JSON_OBJECT) {
            if (*ps->p != '"' || !(key = json_string_(ps))) goto bad;
            json_ws_(ps);
            if (*ps->p++ != ':') {
                free(key);
                goto bad;
            }
        }
        json *item = json_value_(ps, depth + 1);
        if (!item || !json_push_(v, item, key)) {
            json_free(item);
            free(key);
            goto bad;
        }
        json_ws_(ps);
        if (*ps->p == close) {
            ps->p++;
            return v;
        }
        if (*ps->p++ != ',') goto bad;
    }
bad:
    json_fail_(ps, v->type == JSON_OBJECT ? "bad object" : "bad array");
    json_free(v);
    return NULL;
}

/* Any value. */
static inline json *json_value_(json_parser *ps, int depth) {
    json_ws_(ps);
    if (depth > 64) return json_fail_(ps, "nested too deeply");
    json *v = calloc(1, sizeof *v);
    if (!v) return json_fail_(ps, "out of memory");
    char c = *ps->p;
    if (c == '{' || c == '[') {
        v->type = c == '{' ? JSON_OBJECT : JSON_ARRAY;
        return json_container_(ps, v, c == '{' ? '}' : ']', depth);
    }
    if (c == '"') {
        v->type = JSON_STRING;
        if ((v->string = json_string_(ps))) return v;
    } else if (strncmp(ps->p, "true", 4) == 0 || strncmp(ps->p, "false", 5) == 0) {
        v->type = JSON_BOOL;
        v->boolean = c == 't';
        ps->p += v->boolean ? 4 : 5;
        return v;
    } else if (strncmp(ps->p, "null", 4) == 0) {
        ps->p += 4;
        return v;
    } else if (c == '-' || isdigit((unsigned char)c)) {
        char *end = NULL;
        v->type = JSON_NUMBER;
        v->number = strtod(ps->p, &end);
        if (end != ps->p) {
            ps->p = end;
            return v;
        }
    }
    free(v);
    return json_fail_(ps, "unexpected character");
}

/* Parse a whole document; NULL with a message in err on any error. */
static inline json *json_parse(const char *text, char *err, size_t errlen) {
    json_parser ps = {text, text, err, errlen};
    err[0] = '\0';
    json *v = json_value_(&ps, 0);
    json_ws_(&ps);
    if (v && *ps.p != '\0') {
        json_free(v);
        return json_fail_(&ps, "trailing characters");
    }
    return v;
}

/* Read and parse a file; NULL with a message in err. */
static inline json *json_parse_file(const char *path, char *err, size_t errlen) {
    FILE *f = fopen(path, "rb");
    if (!f) {
        snprintf(err, errlen, "cannot open %.100s", path);
        return NULL;
    }
    size_t cap = 4096, n = 0, got;
    char *text = malloc(cap);
    while (text && (got = fread(text + n, 1, cap - n - 1, f)) > 0) {
        n += got;
        if (cap - n - 1 == 0) {
            char *t = realloc(text, cap *= 2);
            if (!t) {
                free(text);
                text = NULL;
            } else {
                text = t;
            }
        }
    }
    fclose(f);
    if (!text) {
        snprintf(err, errlen, "out of memory reading %.100s", path);
        return NULL;
    }
    text[n] = '\0';
    json *v = json_parse(text, err, errlen);
    free(text);
    return v;
}

#endif
