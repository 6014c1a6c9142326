# The rlbench C client: librlbench.a/.so, its tests and tools, all built under build/.
CC ?= cc
PKGS := msgpack libzmq
CFLAGS := -std=gnu11 -Wall -Wextra -Werror -O2 -g -fPIC -fvisibility=hidden -Iinclude -Isrc $(shell pkg-config --cflags $(PKGS))
LIBS := $(shell pkg-config --libs $(PKGS)) -lm
BUILD := build
VECTORS := $(CURDIR)/../../protocol/vectors
VALGRIND := valgrind --quiet --leak-check=full --error-exitcode=1

SOURCES := $(wildcard src/*.c)
OBJECTS := $(SOURCES:src/%.c=$(BUILD)/obj/%.o)
HEADERS := include/rlbench.h src/internal.h
TEST_SUPPORT := tests/json.c tests/json.h tests/check.c tests/check.h
TESTS := $(BUILD)/test_codec $(BUILD)/test_fake_server $(BUILD)/test_zmq
TOOLS := $(BUILD)/rlb-conformance $(BUILD)/rlb-bench

PYTHON := $(CURDIR)/../../.venv/bin/python
RUNNER := $(CURDIR)/../../tests/conformance/runner.py

.PHONY: all test valgrind conformance clean

all: $(BUILD)/librlbench.a $(BUILD)/librlbench.so $(TESTS) $(TOOLS)

$(BUILD)/obj/%.o: src/%.c $(HEADERS)
	@mkdir -p $(@D)
	$(CC) $(CFLAGS) -c $< -o $@

$(BUILD)/librlbench.a: $(OBJECTS)
	rm -f $@
	ar rcs $@ $^

$(BUILD)/librlbench.so: $(OBJECTS)
	$(CC) -shared -o $@ $^ $(LIBS)

$(BUILD)/test_codec: tests/test_codec.c tests/json.c tests/json.h $(BUILD)/librlbench.a
	$(CC) $(CFLAGS) -o $@ tests/test_codec.c tests/json.c $(BUILD)/librlbench.a $(LIBS)

$(BUILD)/test_fake_server: tests/test_fake_server.c $(TEST_SUPPORT) $(BUILD)/librlbench.a
	$(CC) $(CFLAGS) -DVECTORS='"$(VECTORS)"' -o $@ tests/test_fake_server.c tests/json.c tests/check.c $(BUILD)/librlbench.a $(LIBS)

$(BUILD)/test_zmq: tests/test_zmq.c $(TEST_SUPPORT) $(BUILD)/librlbench.a
	$(CC) $(CFLAGS) -pthread -DVECTORS='"$(VECTORS)"' -o $@ tests/test_zmq.c tests/json.c tests/check.c $(BUILD)/librlbench.a $(LIBS)

$(BUILD)/rlb-%: tools/%.c $(BUILD)/librlbench.a
	$(CC) $(CFLAGS) -o $@ $< $(BUILD)/librlbench.a $(LIBS)

test: all
	$(BUILD)/test_codec $(VECTORS)
	$(BUILD)/test_fake_server
	$(BUILD)/test_zmq

valgrind: all
	$(VALGRIND) $(BUILD)/test_codec $(VECTORS)
	$(VALGRIND) $(BUILD)/test_fake_server
	$(VALGRIND) $(BUILD)/test_zmq

conformance: $(BUILD)/rlb-conformance
	cd ../.. && for transport in pipe ipc tcp; do \
	  $(PYTHON) $(RUNNER) --testee clients/c/$(BUILD)/rlb-conformance --transport $$transport || exit 1; \
	done

clean:
	rm -rf $(BUILD)
