# The native programs of `make bench` (issue 22): the bare server driven from C, and a prototype
# native server core. Built under build/ with Debian's libmsgpack-c.
CC ?= cc
CFLAGS := -std=gnu11 -Wall -Wextra -Werror -O2 $(shell pkg-config --cflags msgpack)
LIBS := $(shell pkg-config --libs msgpack) -lm
BUILD := build

all: $(BUILD)/rlb-bare-client $(BUILD)/rlb-step-core

$(BUILD)/rlb-bare-client: bare_client.c frames.h
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -o $@ $< $(LIBS)

$(BUILD)/rlb-step-core: step_core.c frames.h
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -o $@ $< $(LIBS)

clean:
	rm -rf $(BUILD)

.PHONY: all clean
