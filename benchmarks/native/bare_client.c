/* rlb-bare-client: the bare Python server (benchmarks/bare_server.py) driven from C (issue 22).
 *
 *   rlb-bare-client [--steps N] SERVER COMMAND ...
 *
 * Each round trip packs {"action": 1}, writes it as a frame, reads the reply frame and unpacks
 * it with msgpack-c: the least a C client can do per step. Prints one JSON object with the
 * median round trip in microseconds. */
#define _GNU_SOURCE
#include <msgpack.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>

#include "frames.h"

#define WARMUP 200

static int by_value(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Start `command` with pipes to its stdin and from its stdout. */
static pid_t spawn(char **command, int *to_server, int *from_server)
{
    int there[2], back[2];
    if (pipe(there) != 0 || pipe(back) != 0)
        return -1;
    pid_t child = fork();
    if (child == 0) {
        dup2(there[0], 0);
        dup2(back[1], 1);
        close(there[1]);
        close(back[0]);
        execvp(command[0], command);
        _exit(127);
    }
    close(there[0]);
    close(back[1]);
    *to_server = there[1];
    *from_server = back[0];
    return child;
}

int main(int argc, char **argv)
{
    int steps = 5000, first = 1;
    if (argc > 2 && strcmp(argv[1], "--steps") == 0) {
        steps = atoi(argv[2]);
        first = 3;
    }
    if (steps < 1 || steps > 10000000 || first >= argc) {
        fprintf(stderr, "usage: rlb-bare-client [--steps N (1 .. 10000000)] SERVER COMMAND ...\n");
        return 2;
    }
    int to_server, from_server;
    pid_t server = spawn(argv + first, &to_server, &from_server);
    double *samples = malloc(sizeof *samples * (size_t)steps);
    char *reply = malloc(1 << 16);
    if (server < 0 || samples == NULL || reply == NULL)
        return 1;
    msgpack_sbuffer request;
    msgpack_packer packer;
    msgpack_unpacked decoded;
    msgpack_sbuffer_init(&request);
    msgpack_packer_init(&packer, &request, msgpack_sbuffer_write);
    msgpack_unpacked_init(&decoded);
    int ok = 1;
    for (int i = 0; ok && i < WARMUP + steps; i++) {
        double start = now_us();
        request.size = 0;
        msgpack_sbuffer_write(&request, "\0\0\0\0", 4);
        msgpack_pack_map(&packer, 1);
        msgpack_pack_str_with_body(&packer, "action", 6);
        msgpack_pack_int64(&packer, 1);
        put_length(request.data, request.size - 4);
        uint32_t length;
        size_t offset = 0;
        ok = write_all(to_server, request.data, request.size) && read_length(from_server, &length)
             && length <= 1 << 16 && read_exact(from_server, reply, length)
             && msgpack_unpack_next(&decoded, reply, length, &offset) == MSGPACK_UNPACK_SUCCESS
             && decoded.data.type == MSGPACK_OBJECT_MAP;
        if (i >= WARMUP)
            samples[i - WARMUP] = now_us() - start;
    }
    close(to_server); /* the server sees the end of its stream and exits */
    close(from_server);
    waitpid(server, NULL, 0);
    msgpack_unpacked_destroy(&decoded);
    msgpack_sbuffer_destroy(&request);
    free(reply);
    if (!ok) {
        fprintf(stderr, "rlb-bare-client: the bare server stopped answering\n");
        free(samples);
        return 1;
    }
    qsort(samples, (size_t)steps, sizeof *samples, by_value);
    printf("{\"bare_server_from_c_us_median\": %.3f, \"steps\": %d}\n", samples[steps / 2], steps);
    free(samples);
    return 0;
}
