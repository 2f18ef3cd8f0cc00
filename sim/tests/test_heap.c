/* test_heap.c — the event heap: order, ties, updates in both directions, removal,
 * copying, and the §6.8 example of a destruction event moving 30 s → 21 s → 24 s. */
#include "heap.h"
#include "rng.h"
#include "test.h"

TEST(pops_in_time_order_with_ties_by_tag) {
    heap h;
    ASSERT(heap_init(&h, 16));
    double times[] = {5, 1, 3, 3, 9, 0.5};
    for (uint32_t t = 0; t < 6; t++) heap_set(&h, t, times[t]);
    uint32_t order[] = {5, 1, 2, 3, 0, 4};
    for (int i = 0; i < 6; i++) ASSERT_EQ_INT(heap_pop(&h).tag, order[i]);
    ASSERT(heap_empty(&h));
    heap_free(&h);
}

/* Thesis §6.8: A starts attacking Z (400 hp) at t = 10 → 10 + 400/20 = 30; B joins at
 * t = 12 with Z at 360 → 12 + 360/40 = 21; B dies at t = 18 with Z at 120 → 24. */
TEST(section_6_8_destruction_event_moves) {
    heap h;
    ASSERT(heap_init(&h, 8));
    const uint32_t Z = 3, OTHER = 5;
    heap_set(&h, OTHER, 22.5);
    double hp = 400, t = 10;
    heap_set(&h, Z, t + hp / 20);
    ASSERT_NEAR(heap_time_of(&h, Z), 30, 1e-12);
    ASSERT_EQ_INT(heap_peek(&h).tag, OTHER);
    hp -= (12 - t) * 20, t = 12;
    heap_set(&h, Z, t + hp / 40);
    ASSERT_NEAR(heap_time_of(&h, Z), 21, 1e-12);
    ASSERT_EQ_INT(heap_peek(&h).tag, Z);
    hp -= (18 - t) * 40, t = 18;
    ASSERT_NEAR(hp, 120, 1e-12);
    heap_set(&h, Z, t + hp / 20);
    ASSERT_NEAR(heap_time_of(&h, Z), 24, 1e-12);
    ASSERT_EQ_INT(heap_pop(&h).tag, OTHER);
    ASSERT_EQ_INT(heap_pop(&h).tag, Z);
    heap_free(&h);
}

TEST(random_operations_match_a_naive_model) {
    enum { TAGS = 300 };
    heap h;
    ASSERT(heap_init(&h, TAGS));
    double model[TAGS];
    for (int i = 0; i < TAGS; i++) model[i] = -1;
    tat_rng rng;
    tat_rng_seed(&rng, 7);
    for (int op = 0; op < 200000; op++) {
        uint32_t tag = (uint32_t)(tat_rng_next(&rng) % TAGS);
        uint64_t kind = tat_rng_next(&rng) % 4;
        if (kind < 2) {
            double t = (double)(tat_rng_next(&rng) % 50);
            heap_set(&h, tag, t);
            model[tag] = t;
        } else if (kind == 2) {
            heap_remove(&h, tag);
            model[tag] = -1;
        } else if (!heap_empty(&h)) {
            int best = -1;
            for (int i = 0; i < TAGS; i++)
                if (model[i] >= 0 && (best < 0 || model[i] < model[best])) best = i;
            heap_entry e = heap_pop(&h);
            ASSERT_EQ_INT(e.tag, best);
            model[best] = -1;
        }
        ASSERT_EQ_INT(heap_contains(&h, tag), model[tag] >= 0);
    }
    heap_free(&h);
}

TEST(copy_is_deep) {
    heap a, b;
    ASSERT(heap_init(&a, 4));
    ASSERT(heap_init(&b, 2));
    heap_set(&a, 0, 2);
    heap_set(&a, 3, 1);
    ASSERT(heap_copy(&b, &a));
    heap_set(&a, 0, 0.5);
    ASSERT_EQ_INT(heap_peek(&b).tag, 3);
    ASSERT_EQ_INT(heap_peek(&a).tag, 0);
    ASSERT_EQ_INT(b.size, 2);
    heap_free(&a);
    heap_free(&b);
}

int main(void) { return RUN_TESTS(); }
