/* test.h — the C tests' whole harness: TEST(name) cases, ASSERT macros, a runner.
 *
 *   TEST(spawn_wave_at_five) { ...; ASSERT_EQ_INT(count, 5); }
 *   int main(void) { return RUN_TESTS(); }
 *
 * Each case is registered by a constructor; a failed assertion prints where and
 * why, marks the case failed and returns from it. The runner prints a closing
 * "N passed, N failed" line and exits non-zero on any failure. */
#ifndef TAT_TEST_H
#define TAT_TEST_H

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    const char *name;
    void (*fn)(int *failed);
} test_case;

enum { TEST_MAX_CASES = 256 };

static test_case test_cases[TEST_MAX_CASES];
static int test_case_count;

#define TEST(name)                                                            \
    static void test_##name(int *test_failed_);                               \
    __attribute__((constructor)) static void test_register_##name(void) {     \
        if (test_case_count < TEST_MAX_CASES)                                 \
            test_cases[test_case_count++] = (test_case){#name, test_##name};  \
    }                                                                         \
    static void test_##name(int *test_failed_)

#define FAIL_(...)                                                            \
    do {                                                                      \
        fprintf(stderr, "  %s:%d: ", __FILE__, __LINE__);                     \
        fprintf(stderr, __VA_ARGS__);                                         \
        fprintf(stderr, "\n");                                                \
        *test_failed_ = 1;                                                    \
        return;                                                               \
    } while (0)

#define ASSERT(cond)                                                          \
    do { if (!(cond)) FAIL_("assertion failed: %s", #cond); } while (0)

#define ASSERT_EQ_INT(a, b)                                                   \
    do {                                                                      \
        long long a_ = (long long)(a), b_ = (long long)(b);                   \
        if (a_ != b_) FAIL_("%s == %lld, expected %s == %lld", #a, a_, #b, b_); \
    } while (0)

#define ASSERT_NEAR(a, b, tol)                                                \
    do {                                                                      \
        double a_ = (double)(a), b_ = (double)(b);                            \
        if (!(fabs(a_ - b_) <= (tol)))                                        \
            FAIL_("%s == %.9g, expected %.9g (tolerance %g)", #a, a_, b_, (double)(tol)); \
    } while (0)

#define ASSERT_MEM_EQ(a, b, n)                                                \
    do {                                                                      \
        const unsigned char *a_ = (const void *)(a), *b_ = (const void *)(b); \
        for (size_t i_ = 0; i_ < (size_t)(n); i_++)                           \
            if (a_[i_] != b_[i_])                                             \
                FAIL_("%s and %s differ at byte %zu: %02x != %02x", #a, #b, i_, a_[i_], b_[i_]); \
    } while (0)

static inline int RUN_TESTS(void) {
    int passed = 0, failed = 0;
    for (int i = 0; i < test_case_count; i++) {
        int case_failed = 0;
        test_cases[i].fn(&case_failed);
        printf("%s %s\n", case_failed ? "FAIL" : "ok  ", test_cases[i].name);
        if (case_failed) failed++;
        else passed++;
    }
    printf("%d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}

#endif
