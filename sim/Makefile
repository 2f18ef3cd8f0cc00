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

.PHONY: all test bench clean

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

test: all $(TESTS)
	@set -e; for t in $(TESTS); do echo "== $$t"; \
	  ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1 $$t; done

bench: all
	@echo "C benchmark binaries: $(BENCHES)"

clean:
	rm -rf $(BUILD)
