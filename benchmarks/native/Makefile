# A prototype native server core for `make bench` (issue 22), built under build/ with Debian's
# libmsgpack-c. The bare server driven from C is `rlb-bench --bare` (clients/c/tools/bench.c).
CC ?= cc
CFLAGS := -std=gnu11 -Wall -Wextra -Werror -O2 $(shell pkg-config --cflags msgpack)
LIBS := $(shell pkg-config --libs msgpack) -lm
BUILD := build

all: $(BUILD)/rlb-step-core

$(BUILD)/rlb-step-core: step_core.c
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -o $@ $< $(LIBS)

clean:
	rm -rf $(BUILD)

.PHONY: all clean
