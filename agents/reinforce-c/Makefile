# The REINFORCE agent in C. It links the rlbench C client only (clients/c), statically.
CC ?= cc
CLIENT := ../../clients/c
PKGS := msgpack libzmq
CFLAGS := -std=c11 -Wall -Wextra -Werror -O2 -g -I$(CLIENT)/include
LIBS := $(CLIENT)/build/librlbench.a $(shell pkg-config --libs $(PKGS)) -lm

.PHONY: all clean

all: build/reinforce

$(CLIENT)/build/librlbench.a: FORCE
	@$(MAKE) --no-print-directory -C $(CLIENT) build/librlbench.a

build/reinforce: reinforce.c $(CLIENT)/include/rlbench.h $(CLIENT)/build/librlbench.a
	@mkdir -p build
	$(CC) $(CFLAGS) -o $@ reinforce.c $(LIBS)

FORCE:

clean:
	rm -rf build
