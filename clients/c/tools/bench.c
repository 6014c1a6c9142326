/* rlb-bench: the latency of a step round trip, next to its physical floor.
 *
 *   rlb-bench [--steps N] SERVER COMMAND ...
 *   e.g. rlb-bench .venv/bin/python -m rlbench_server serve mountain-car-v1 --budget 1000000000
 *
 * (a) a 4-byte ping-pong between two processes over pipes; (b) `step` round trips of a reset
 * session with the spawned server (its problem needs a discrete action 1). Prints one
 * JSON object with the medians (and the step p99) in microseconds. */
#define _GNU_SOURCE
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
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
    int steps = 5000, first = 1;
    if (argc > 2 && strcmp(argv[1], "--steps") == 0) {
        steps = atoi(argv[2]);
        first = 3;
    }
    if (steps < 1 || steps > 10000000 || first >= argc) {
        fprintf(stderr, "usage: rlb-bench [--steps N (1 .. 10000000)] SERVER COMMAND ...\n");
        return 2;
    }
    char **server = argv + first;
    double pingpong = pipe_pingpong_median();
    double *samples = malloc(sizeof *samples * (size_t)steps);
    if (samples == NULL || pingpong < 0 || !time_steps(server, steps, samples)) {
        free(samples);
        return 1;
    }
    double median = quantile(samples, (size_t)steps, 0.5);
    double p99 = quantile(samples, (size_t)steps, 0.99);
    printf("{\"pipe_pingpong_us_median\": %.3f, \"c_client_step_us_median\": %.3f, "
           "\"c_client_step_us_p99\": %.3f, \"ratio\": %.2f, \"steps\": %d}\n",
           pingpong, median, p99, median / pingpong, steps);
    free(samples);
    return 0;
}
