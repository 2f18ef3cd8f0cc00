/* heap.h — the priority heap of linearity-breaking events (thesis §6.8, Table 6.3).
 *
 * Every event has a small integer *tag* naming what it belongs to (the spawner, a
 * building's field, an infected's slot). A tag is in the heap at most once, and its
 * time can be changed in O(log n): that is what lets a building's destruction move
 * from 30 s to 21 s to 24 s as attackers come and go. Ties are broken by the tag,
 * so the order never depends on the heap's internal layout.
 *
 * Storage is two flat arrays, so a heap copies with memcpy (world save/restore). */
#ifndef TAT_HEAP_H
#define TAT_HEAP_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef struct {
    double time;
    uint32_t tag;
} heap_entry;

typedef struct {
    heap_entry *entries; /* binary min-heap by (time, tag) */
    int32_t *pos;        /* pos[tag]: index in entries, or -1 when absent */
    uint32_t size;       /* entries in use */
    uint32_t tag_cap;    /* tags 0 .. tag_cap-1 may be used */
} heap;

/* Returns false when memory runs out; the heap is then still valid and empty. */
bool heap_init(heap *h, uint32_t tag_cap);
void heap_free(heap *h);
/* Allow tags up to tag_cap-1 (grows, never shrinks). False when out of memory. */
bool heap_reserve(heap *h, uint32_t tag_cap);
void heap_clear(heap *h);
/* Deep copy; dst must be initialised. False when out of memory (dst unchanged). */
bool heap_copy(heap *dst, const heap *src);

/* Insert the tag at `time`, or move it there when it is already queued. */
void heap_set(heap *h, uint32_t tag, double time);
void heap_remove(heap *h, uint32_t tag);
bool heap_contains(const heap *h, uint32_t tag);
double heap_time_of(const heap *h, uint32_t tag); /* tag must be queued */

bool heap_empty(const heap *h);
heap_entry heap_peek(const heap *h); /* heap must not be empty */
heap_entry heap_pop(heap *h);

#endif
