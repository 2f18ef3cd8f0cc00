/* test_rng.c — the generator's bounded draw: in range, uniform, and one draw per
 * value unless rejected. */
#include "test.h"
#include "rng.h"

TEST(below_stays_in_range) {
    tat_rng rng;
    tat_rng_seed(&rng, 1);
    const uint32_t bounds[] = {1, 2, 3, 7, 37, 1000, 0x80000001u, 0xffffffffu};
    for (size_t b = 0; b < sizeof bounds / sizeof bounds[0]; b++)
        for (int i = 0; i < 10000; i++) ASSERT(tat_rng_below(&rng, bounds[b]) < bounds[b]);
    ASSERT_EQ_INT(tat_rng_below(&rng, 0), 0);
}

TEST(below_is_uniform) {
    enum { N = 7, DRAWS = 70000 };
    tat_rng rng;
    tat_rng_seed(&rng, 2);
    int count[N] = {0};
    for (int i = 0; i < DRAWS; i++) count[tat_rng_below(&rng, N)]++;
    double p = 1.0 / N, sigma = sqrt(DRAWS * p * (1 - p));
    for (int k = 0; k < N; k++) ASSERT_NEAR(count[k], DRAWS * p, 5 * sigma);
}

/* For n = 2^31 + 1 almost half of the low words are rejected, so the draw must loop:
 * the top half of the range still gets its share. */
TEST(below_rejects_to_stay_unbiased) {
    enum { DRAWS = 40000 };
    tat_rng rng;
    tat_rng_seed(&rng, 3);
    const uint32_t n = 0x80000001u;
    int upper = 0;
    for (int i = 0; i < DRAWS; i++) upper += tat_rng_below(&rng, n) >= n / 2;
    double sigma = sqrt(DRAWS * 0.25);
    ASSERT_NEAR(upper, DRAWS * 0.5, 5 * sigma);
}

TEST(below_is_one_draw_when_nothing_is_rejected) {
    tat_rng a, b;
    tat_rng_seed(&a, 4);
    b = a;
    uint32_t v = tat_rng_below(&a, 6);
    ASSERT_EQ_INT(v, (uint32_t)(((tat_rng_next(&b) >> 32) * 6) >> 32));
    ASSERT(a.s[0] == b.s[0] && a.s[1] == b.s[1]);
}

int main(void) { return RUN_TESTS(); }
