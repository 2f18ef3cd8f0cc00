/* heap.c — binary min-heap keyed by (time, tag) with a tag -> position index. */
#include "heap.h"

#include <stdlib.h>
#include <string.h>

static bool before(heap_entry a, heap_entry b) {
    return a.time < b.time || (a.time == b.time && a.tag < b.tag);
}

static void place(heap *h, uint32_t i, heap_entry e) {
    h->entries[i] = e;
    h->pos[e.tag] = (int32_t)i;
}

static void sift_up(heap *h, uint32_t i) {
    heap_entry e = h->entries[i];
    while (i > 0) {
        uint32_t parent = (i - 1) / 2;
        if (!before(e, h->entries[parent])) break;
        place(h, i, h->entries[parent]);
        i = parent;
    }
    place(h, i, e);
}

static void sift_down(heap *h, uint32_t i) {
    heap_entry e = h->entries[i];
    for (;;) {
        uint32_t child = 2 * i + 1;
        if (child >= h->size) break;
        if (child + 1 < h->size && before(h->entries[child + 1], h->entries[child])) child++;
        if (!before(h->entries[child], e)) break;
        place(h, i, h->entries[child]);
        i = child;
    }
    place(h, i, e);
}

bool heap_init(heap *h, uint32_t tag_cap) {
    memset(h, 0, sizeof *h);
    return heap_reserve(h, tag_cap);
}

void heap_free(heap *h) {
    free(h->entries);
    free(h->pos);
    memset(h, 0, sizeof *h);
}

bool heap_reserve(heap *h, uint32_t tag_cap) {
    if (tag_cap <= h->tag_cap) return true;
    heap_entry *entries = realloc(h->entries, (size_t)tag_cap * sizeof *entries);
    if (!entries) return false;
    h->entries = entries;
    int32_t *pos = realloc(h->pos, (size_t)tag_cap * sizeof *pos);
    if (!pos) return false;
    for (uint32_t t = h->tag_cap; t < tag_cap; t++) pos[t] = -1;
    h->pos = pos;
    h->tag_cap = tag_cap;
    return true;
}

void heap_clear(heap *h) {
    for (uint32_t i = 0; i < h->size; i++) h->pos[h->entries[i].tag] = -1;
    h->size = 0;
}

bool heap_copy(heap *dst, const heap *src) {
    if (!heap_reserve(dst, src->tag_cap)) return false;
    if (src->size) memcpy(dst->entries, src->entries, (size_t)src->size * sizeof *src->entries);
    if (src->tag_cap) memcpy(dst->pos, src->pos, (size_t)src->tag_cap * sizeof *src->pos);
    for (uint32_t t = src->tag_cap; t < dst->tag_cap; t++) dst->pos[t] = -1;
    dst->size = src->size;
    return true;
}

void heap_set(heap *h, uint32_t tag, double time) {
    int32_t at = h->pos[tag];
    heap_entry e = {time, tag};
    if (at < 0) {
        place(h, h->size, e);
        sift_up(h, h->size++);
        return;
    }
    heap_entry old = h->entries[at];
    h->entries[at] = e;
    if (before(e, old)) sift_up(h, (uint32_t)at);
    else sift_down(h, (uint32_t)at);
}

void heap_remove(heap *h, uint32_t tag) {
    int32_t at = h->pos[tag];
    if (at < 0) return;
    h->pos[tag] = -1;
    h->size--;
    if ((uint32_t)at == h->size) return;
    heap_entry last = h->entries[h->size];
    heap_entry gone = h->entries[at];
    place(h, (uint32_t)at, last);
    if (before(last, gone)) sift_up(h, (uint32_t)at);
    else sift_down(h, (uint32_t)at);
}

bool heap_contains(const heap *h, uint32_t tag) { return tag < h->tag_cap && h->pos[tag] >= 0; }

double heap_time_of(const heap *h, uint32_t tag) { return h->entries[h->pos[tag]].time; }

bool heap_empty(const heap *h) { return h->size == 0; }

heap_entry heap_peek(const heap *h) { return h->entries[0]; }

heap_entry heap_pop(heap *h) {
    heap_entry top = h->entries[0];
    heap_remove(h, top.tag);
    return top;
}
