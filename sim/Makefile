# libtat (the simulator, no I/O), tat-server on top of it, and the C tests.
CC      ?= gcc
CSTD    := -std=c11 -D_POSIX_C_SOURCE=200809L
WARN    := -Wall -Wextra -Werror -Wshadow -Wstrict-prototypes -Wmissing-prototypes
OPT     := -O2 -g
SAN     := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
CFLAGS  := $(CSTD) $(WARN) $(OPT) -Isrc
LDLIBS  := -lm

BUILD   := build
# fixtures.c (building states directly) is linked into the tests and benchmarks only.
LIB_SRC := $(filter-out src/server.c src/fixtures.c,$(wildcard src/*.c))
LIB_OBJ := $(LIB_SRC:src/%.c=$(BUILD)/obj/%.o)
SAN_OBJ := $(LIB_SRC:src/%.c=$(BUILD)/san/obj/%.o) $(BUILD)/san/obj/fixtures.o
TESTS   := $(patsubst tests/%.c,$(BUILD)/san/%,$(wildcard tests/test_*.c))
BENCHES := $(patsubst bench/%.c,$(BUILD)/%,$(wildcard bench/*.c))
HEADERS := $(wildcard src/*.h) $(wildcard tests/*.h)

# libFuzzer on tests/fuzz_session.c (a session and the server's read loop, conn.c): `make fuzz`
# runs FUZZ_TIME seconds (60) from the checked-in corpus and fails on a crash, `make fuzz-long`
# an hour; both print libFuzzer's closing figures. Without clang and its runtime they install
# them with apt when root, else skip with a note. `make test` replays the corpus under gcc.
FUZZ_CC    ?= clang
FUZZ_TIME  ?= 60
FUZZ_DIR   := $(BUILD)/fuzz
FUZZ_BIN   := $(FUZZ_DIR)/fuzz_session
FUZZ_SEEDS := tests/corpus/session
FUZZ_PKGS  := clang libclang-rt-dev
FUZZ_SAN   := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
# The world's physics gets edge coverage without comparison tracing (which doubled its cost).
FUZZ_PLAIN := src/buildings.c src/heap.c src/infected.c src/integrate.c src/tables.c
FUZZ_OBJ   := $(LIB_SRC:src/%.c=$(FUZZ_DIR)/obj/%.o)
FUZZ_OPTS  := -max_len=2048 -timeout=20 -rss_limit_mb=2048 -print_final_stats=1
FUZZ_READY  = printf 'int LLVMFuzzerTestOneInput(const char *d, long n) { (void)d; (void)n; return 0; }\n' \
              | $(FUZZ_CC) -x c - -fsanitize=fuzzer -o $(FUZZ_DIR)/probe >/dev/null 2>&1
REPLAY     := $(BUILD)/san/fuzz_replay

.PHONY: all test bench clean fuzz fuzz-long

all: $(BUILD)/libtat.a $(BUILD)/tat-server $(BENCHES)

$(BUILD)/obj/%.o: src/%.c $(HEADERS)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -c $< -o $@

$(BUILD)/libtat.a: $(LIB_OBJ)
	$(AR) rcs $@ $^

$(BUILD)/tat-server: src/server.c $(BUILD)/libtat.a
	$(CC) $(CFLAGS) $< $(BUILD)/libtat.a $(LDLIBS) -o $@

$(BUILD)/%: bench/%.c $(BUILD)/libtat.a $(BUILD)/obj/fixtures.o $(HEADERS)
	$(CC) $(CFLAGS) -Ibench $< $(BUILD)/obj/fixtures.o $(BUILD)/libtat.a $(LDLIBS) -o $@

# Tests run under AddressSanitizer + UndefinedBehaviorSanitizer.
$(BUILD)/san/obj/%.o: src/%.c $(HEADERS)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(SAN) -c $< -o $@

$(BUILD)/san/%: tests/%.c $(SAN_OBJ) $(HEADERS)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(SAN) -Itests $< $(SAN_OBJ) $(LDLIBS) -o $@

$(REPLAY): tests/fuzz_replay.c tests/fuzz_session.c $(SAN_OBJ) $(HEADERS)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(SAN) -Itests tests/fuzz_replay.c tests/fuzz_session.c $(SAN_OBJ) $(LDLIBS) -o $@

test: all $(TESTS) $(REPLAY)
	@set -e; for t in $(TESTS) "$(REPLAY) $(FUZZ_SEEDS)/*"; do echo "== $$t"; \
	  ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1 $$t; done

$(FUZZ_DIR)/obj/%.o: src/%.c $(HEADERS)
	@mkdir -p $(dir $@)
	$(FUZZ_CC) $(CSTD) $(WARN) -O2 -g -Isrc $(FUZZ_SAN) -fsanitize=fuzzer-no-link \
	  $(if $(filter $<,$(FUZZ_PLAIN)),-fno-sanitize-coverage=trace-cmp) -c $< -o $@

$(FUZZ_BIN): tests/fuzz_session.c $(FUZZ_OBJ) $(HEADERS)
	$(FUZZ_CC) $(CSTD) $(WARN) -O2 -g -Isrc -Itests $(FUZZ_SAN) -fsanitize=fuzzer tests/fuzz_session.c \
	  $(FUZZ_OBJ) $(LDLIBS) -o $@

fuzz-long: FUZZ_TIME = 3600
fuzz fuzz-long:
	@mkdir -p $(FUZZ_DIR)/corpus; \
	if ! $(FUZZ_READY) && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing $(FUZZ_PKGS) for libFuzzer"; \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
	    $(FUZZ_PKGS) >/dev/null; } || true; fi; \
	if ! $(FUZZ_READY); then echo "note: no $(FUZZ_CC) with libFuzzer (as root: apt-get install" \
	  "$(FUZZ_PKGS)); skipping make $@"; exit 0; fi; \
	$(MAKE) -s --no-print-directory $(FUZZ_BIN) || exit 1; \
	echo "fuzzing $(FUZZ_BIN) for $(FUZZ_TIME) s (log: $(FUZZ_DIR)/last.log)"; \
	nice $(FUZZ_BIN) $(FUZZ_OPTS) -max_total_time=$(FUZZ_TIME) -artifact_prefix=$(FUZZ_DIR)/ \
	  $(FUZZ_DIR)/corpus $(FUZZ_SEEDS) >$(FUZZ_DIR)/last.log 2>&1; rc=$$?; \
	grep -E '^#[0-9]+.*(INITED|DONE)|^stat::|^Done ' $(FUZZ_DIR)/last.log; \
	if [ $$rc != 0 ]; then tail -40 $(FUZZ_DIR)/last.log; echo "fuzz: FAILED (exit $$rc): the input is" \
	  "$(FUZZ_DIR)/crash-*; fix it and add it to $(FUZZ_SEEDS)"; fi; exit $$rc

bench: all
	@echo "C benchmark binaries: $(BENCHES)"

clean:
	rm -rf $(BUILD)
