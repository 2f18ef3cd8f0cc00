/* fuzz_replay.c — runs fuzz_session.c's target once on each file named on the command
 * line (the checked-in corpus and crash regressions), so `make test` replays them
 * under gcc's ASan + UBSan where clang and libFuzzer are missing. A broken invariant
 * aborts; otherwise it prints one line per run. */
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

enum { MAX_INPUT = 1 << 20 };

/* Run the target on the contents of path; false when it cannot be read. */
static bool replay(const char *path, uint8_t *buf) {
    FILE *f = fopen(path, "rb");
    if (!f) return false;
    size_t n = fread(buf, 1, MAX_INPUT, f);
    bool ok = !ferror(f);
    fclose(f);
    if (ok) LLVMFuzzerTestOneInput(buf, n);
    return ok;
}

int main(int argc, char **argv) {
    uint8_t *buf = malloc(MAX_INPUT);
    int passed = 0, failed = buf ? 0 : 1;
    for (int i = 1; buf && i < argc; i++) {
        if (replay(argv[i], buf)) passed++;
        else {
            fprintf(stderr, "fuzz_replay: cannot read %s\n", argv[i]);
            failed++;
        }
    }
    free(buf);
    printf("fuzz_replay: %d passed, %d failed\n", passed, failed);
    return failed == 0 && passed > 0 ? 0 : 1;
}
