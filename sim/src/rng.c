/* rng.c — xoroshiro128+ (Blackman & Vigna), splitmix64 seeding. */
#include "rng.h"

static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static uint64_t splitmix64(uint64_t *state) {
    uint64_t z = (*state += 0x9e3779b97f4a7c15ULL);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    return z ^ (z >> 31);
}

void tat_rng_seed(tat_rng *rng, uint64_t seed) {
    uint64_t state = seed;
    rng->s[0] = splitmix64(&state);
    rng->s[1] = splitmix64(&state);
    if (rng->s[0] == 0 && rng->s[1] == 0) rng->s[1] = 1; /* the all-zero state is a fixed point */
}

uint64_t tat_rng_next(tat_rng *rng) {
    uint64_t s0 = rng->s[0], s1 = rng->s[1];
    uint64_t result = s0 + s1;
    s1 ^= s0;
    rng->s[0] = rotl(s0, 24) ^ s1 ^ (s1 << 16);
    rng->s[1] = rotl(s1, 37);
    return result;
}

void tat_rng_jump(tat_rng *rng) {
    static const uint64_t JUMP[] = {0xdf900294d8f554a5ULL, 0x170865df4b3201fcULL};
    uint64_t s0 = 0, s1 = 0;
    for (int i = 0; i < 2; i++)
        for (int b = 0; b < 64; b++) {
            if (JUMP[i] & (UINT64_C(1) << b)) {
                s0 ^= rng->s[0];
                s1 ^= rng->s[1];
            }
            tat_rng_next(rng);
        }
    rng->s[0] = s0;
    rng->s[1] = s1;
}

double tat_rng_uniform(tat_rng *rng) {
    return (double)(tat_rng_next(rng) >> 11) * 0x1.0p-53;
}

double tat_rng_uniform_open0(tat_rng *rng) {
    return (double)((tat_rng_next(rng) >> 11) + 1) * 0x1.0p-53;
}

/* Lemire, "Fast random integer generation in an interval" (2019): the high word of
 * x · n for a 32-bit x is uniform once the low words below 2^32 mod n are rejected. */
uint32_t tat_rng_below(tat_rng *rng, uint32_t n) {
    if (n == 0) return 0;
    uint64_t m = (tat_rng_next(rng) >> 32) * (uint64_t)n;
    if ((uint32_t)m < n) {
        uint32_t threshold = (uint32_t)(0u - n) % n; /* 2^32 mod n */
        while ((uint32_t)m < threshold) m = (tat_rng_next(rng) >> 32) * (uint64_t)n;
    }
    return (uint32_t)(m >> 32);
}
