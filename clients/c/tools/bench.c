/* rlb-bench: the latency of a step round trip, next to its physical floor.
 *
 *   rlb-bench [--steps N] SERVER COMMAND ...
 *   e.g. rlb-bench .venv/bin/python -m rlbench_server serve mountain-car-v1 --budget 1000000000
 *   rlb-bench [--steps N] --bare .venv/bin/python benchmarks/bare_server.py
 *
 * (a) a 4-byte ping-pong between two processes over pipes; (b) `step` round trips of a reset
 * session with the spawned server (its problem needs a discrete action 1), or with --bare, round
 * trips with a bare msgpack server that is no rlbench server (benchmarks/bare_server.py): pack
 * {"action": 1}, write it as a frame, read the reply frame and unpack it, the least a C client can
 * do per step. Prints one JSON object with the medians (and the p99) in microseconds. */
#define _GNU_SOURCE
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <msgpack.h>
#include <time.h>
#include <unistd.h>

#include "rlbench.h"

#define PINGPONG_ROUNDS 20000
#define WARMUP 200

static double now_us(void)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return now.tv_sec * 1e6 + now.tv_nsec / 1e3;
}

static int by_value(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* The q-quantile of samples (sorted in place). */
static double quantile(double *samples, size_t count, double q)
{
    qsort(samples, count, sizeof *samples, by_value);
    return samples[(size_t)(q * (double)(count - 1))];
}

static int exchange(int fd_out, int fd_in, char *word)
{
    return write(fd_out, word, 4) == 4 && read(fd_in, word, 4) == 4;
}

static int read_exact(int fd, char *buffer, size_t size)
{
    while (size > 0) {
        ssize_t got = read(fd, buffer, size);
        if (got <= 0)
            return 0;
        buffer += got;
        size -= (size_t)got;
    }
    return 1;
}

/* Start `command` with pipes to its stdin and from its stdout. */
static pid_t spawn(char **command, int *to_child, int *from_child)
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
    *to_child = there[1];
    *from_child = back[0];
    return child;
}

/* Round trips with the bare server: {"action": 1} out, its reply unpacked. */
static int time_bare_steps(char **server, int steps, double *samples)
{
    int to_server = -1, from_server = -1;
    pid_t child = spawn(server, &to_server, &from_server);
    static char reply[1 << 16];
    msgpack_sbuffer request;
    msgpack_packer packer;
    msgpack_unpacked decoded;
    msgpack_sbuffer_init(&request);
    msgpack_packer_init(&packer, &request, msgpack_sbuffer_write);
    msgpack_unpacked_init(&decoded);
    int ok = child > 0;
    for (int i = 0; ok && i < WARMUP + steps; i++) {
        double start = now_us();
        request.size = 0;
        msgpack_sbuffer_write(&request, "\0\0\0\0", 4); /* the length prefix, filled in below */
        msgpack_pack_map(&packer, 1);
        msgpack_pack_str_with_body(&packer, "action", 6);
        msgpack_pack_int64(&packer, 1);
        uint32_t body = (uint32_t)request.size - 4;
        unsigned char header[4] = {0};
        for (int k = 0; k < 4; k++)
            request.data[k] = (char)(body >> (24 - 8 * k));
        size_t offset = 0;
        ok = write(to_server, request.data, request.size) == (ssize_t)request.size
             && read_exact(from_server, (char *)header, 4);
        uint32_t length = (uint32_t)header[0] << 24 | (uint32_t)header[1] << 16
                          | (uint32_t)header[2] << 8 | header[3];
        ok = ok && length <= sizeof reply && read_exact(from_server, reply, length)
             && msgpack_unpack_next(&decoded, reply, length, &offset) == MSGPACK_UNPACK_SUCCESS
             && decoded.data.type == MSGPACK_OBJECT_MAP;
        if (i >= WARMUP)
            samples[i - WARMUP] = now_us() - start;
    }
    close(to_server); /* the server sees the end of its stream and exits */
    close(from_server);
    if (child > 0)
        waitpid(child, NULL, 0);
    msgpack_unpacked_destroy(&decoded);
    msgpack_sbuffer_destroy(&request);
    if (!ok)
        fprintf(stderr, "rlb-bench: the bare server stopped answering\n");
    return ok;
}

static double pipe_pingpong_median(void)
{
    int there[2], back[2];
    char word[4] = "ping";
    if (pipe(there) != 0 || pipe(back) != 0)
        return -1;
    pid_t child = fork();
    if (child == 0) { /* echo every word until the stream ends */
        close(there[1]);
        close(back[0]);
        while (read(there[0], word, 4) == 4 && write(back[1], word, 4) == 4)
            continue;
        _exit(0);
    }
    close(there[0]);
    close(back[1]);
    static double samples[PINGPONG_ROUNDS];
    int ok = child > 0;
    for (int round = 0; ok && round < WARMUP + PINGPONG_ROUNDS; round++) {
        double start = now_us();
        ok = exchange(there[1], back[0], word);
        if (round >= WARMUP)
            samples[round - WARMUP] = now_us() - start;
    }
    close(there[1]); /* the child sees the end and exits */
    close(back[0]);
    if (child > 0)
        waitpid(child, NULL, 0);
    return ok ? quantile(samples, PINGPONG_ROUNDS, 0.5) : -1;
}

/* Step round trips; episodes that end are reset outside the timing. */
static int time_steps(char **server, int steps, double *samples)
{
    rlb_session *session;
    rlb_array instances, observations;
    rlb_steps out;
    int64_t action = 1;
    rlb_array actions = {.dtype = RLB_INT64, .ndim = 1, .shape = {1}, .data = &action};
    if (rlb_spawn(&session, server, "reset", NULL) != RLB_OK
        || rlb_reset(session, NULL, 0, &instances, &observations) != RLB_OK) {
        fprintf(stderr, "rlb-bench: %s\n",
                session ? rlb_last_error_message(session) : "out of memory");
        rlb_close(session);
        return 0;
    }
    for (int i = 0; i < WARMUP + steps; i++) {
        double start = now_us();
        if (rlb_step(session, &actions, &out) != RLB_OK)
            break;
        if (i >= WARMUP)
            samples[i - WARMUP] = now_us() - start;
        if ((rlb_array_i64(&out.terminated, 0) || rlb_array_i64(&out.truncated, 0))
            && rlb_reset(session, NULL, 0, &instances, &observations) != RLB_OK)
            break;
        if (i + 1 == WARMUP + steps) {
            rlb_close(session);
            return 1;
        }
    }
    fprintf(stderr, "rlb-bench: %s\n", rlb_last_error_message(session));
    rlb_close(session);
    return 0;
}

int main(int argc, char **argv)
{
    int steps = 5000, first = 1, bare = 0;
    if (argc > first + 1 && strcmp(argv[first], "--steps") == 0) {
        steps = atoi(argv[first + 1]);
        first += 2;
    }
    if (argc > first && strcmp(argv[first], "--bare") == 0) {
        bare = 1;
        first++;
    }
    if (steps < 1 || steps > 10000000 || first >= argc) {
        fprintf(stderr,
                "usage: rlb-bench [--steps N (1 .. 10000000)] [--bare] SERVER COMMAND ...\n");
        return 2;
    }
    char **server = argv + first;
    double pingpong = pipe_pingpong_median();
    double *samples = malloc(sizeof *samples * (size_t)steps);
    if (samples == NULL || pingpong < 0
        || !(bare ? time_bare_steps : time_steps)(server, steps, samples)) {
        free(samples);
        return 1;
    }
    double median = quantile(samples, (size_t)steps, 0.5);
    double p99 = quantile(samples, (size_t)steps, 0.99);
    printf("{\"pipe_pingpong_us_median\": %.3f, \"%s_us_median\": %.3f, "
           "\"%s_us_p99\": %.3f, \"ratio\": %.2f, \"steps\": %d}\n",
           pingpong, bare ? "bare_server_step" : "c_client_step", median,
           bare ? "bare_server_step" : "c_client_step", p99, median / pingpong, steps);
    free(samples);
    return 0;
}
