/* Frames over pipes for the native benchmark programs: a 4-byte big-endian length, then the body.
 */
#ifndef RLBENCH_BENCH_FRAMES_H
#define RLBENCH_BENCH_FRAMES_H

#include <errno.h>
#include <stdint.h>
#include <time.h>
#include <unistd.h>

/* Read exactly `size` bytes; 0 at the end of the stream or on an error. */
static inline int read_exact(int fd, void *buffer, size_t size)
{
    char *at = buffer;
    while (size > 0) {
        ssize_t got = read(fd, at, size);
        if (got < 0 && errno == EINTR)
            continue;
        if (got <= 0)
            return 0;
        at += got;
        size -= (size_t)got;
    }
    return 1;
}

static inline int write_all(int fd, const void *buffer, size_t size)
{
    const char *at = buffer;
    while (size > 0) {
        ssize_t put = write(fd, at, size);
        if (put < 0 && errno == EINTR)
            continue;
        if (put <= 0)
            return 0;
        at += put;
        size -= (size_t)put;
    }
    return 1;
}

/* Read one frame's length prefix; 0 at the end of the stream. */
static inline int read_length(int fd, uint32_t *length)
{
    unsigned char header[4];
    if (!read_exact(fd, header, sizeof header))
        return 0;
    *length = (uint32_t)header[0] << 24 | (uint32_t)header[1] << 16 | (uint32_t)header[2] << 8
              | header[3];
    return 1;
}

/* Write the big-endian length of a body that follows the 4 bytes at `frame`. */
static inline void put_length(char *frame, size_t body)
{
    frame[0] = (char)(body >> 24);
    frame[1] = (char)(body >> 16);
    frame[2] = (char)(body >> 8);
    frame[3] = (char)body;
}

static inline double now_us(void)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (double)now.tv_sec * 1e6 + (double)now.tv_nsec / 1e3;
}

#endif
