/* transport_pipe.c: length-prefixed frames over two file descriptors (SPEC.md 2.1, 12). */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <sys/uio.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "internal.h"

typedef struct pipe_transport {
    rlb_transport base;
    int read_fd, write_fd;
    pid_t child;
    int timeout_ms;
} pipe_transport;

/* deadline_ms < 0: wait for ever. */
static rlb_error wait_readable(int fd, int64_t deadline_ms, rlb_failure *failure)
{
    if (deadline_ms < 0)
        return RLB_OK;
    struct pollfd poller = {.fd = fd, .events = POLLIN};
    for (;;) {
        int64_t left = deadline_ms - rlb_now_ms();
        int ready = poll(&poller, 1, left > 0 ? (int)left : 0);
        if (ready > 0)
            return RLB_OK;
        if (ready == 0)
            return rlb_fail(failure, RLB_ERR_TIMEOUT, 1, "no reply within the deadline");
        if (errno != EINTR)
            return rlb_fail(failure, RLB_ERR_SYSTEM, 1, "poll: %s", strerror(errno));
    }
}

/* Reads until size bytes or the end of the stream; *got says how many arrived. */
static rlb_error read_fully(int fd, char *buffer, size_t size, int64_t deadline_ms, size_t *got,
                            rlb_failure *failure)
{
    *got = 0;
    while (*got < size) {
        rlb_error status = wait_readable(fd, deadline_ms, failure);
        if (status != RLB_OK)
            return status;
        ssize_t count = read(fd, buffer + *got, size - *got);
        if (count > 0)
            *got += (size_t)count;
        else if (count == 0)
            return RLB_OK;
        else if (errno != EINTR)
            return rlb_fail(failure, RLB_ERR_SYSTEM, 1, "read: %s", strerror(errno));
    }
    return RLB_OK;
}

rlb_error rlb_frame_read(int fd, uint32_t max_frame, int timeout_ms, char **body, size_t *size,
                         rlb_failure *failure)
{
    int64_t deadline_ms = timeout_ms > 0 ? rlb_now_ms() + timeout_ms : -1;
    unsigned char header[4];
    size_t got;
    rlb_error status = read_fully(fd, (char *)header, sizeof header, deadline_ms, &got, failure);
    if (status != RLB_OK)
        return status;
    if (got == 0)
        return rlb_fail(failure, RLB_ERR_CLOSED, 1, "the server closed the connection");
    if (got < sizeof header)
        return rlb_fail(failure, RLB_ERR_TRUNCATED, 1, "the stream ended inside a frame header");
    uint32_t length = (uint32_t)header[0] << 24 | (uint32_t)header[1] << 16
                      | (uint32_t)header[2] << 8 | header[3];
    if (length > max_frame) /* refused before allocating or reading anything more */
        return rlb_fail(failure, RLB_ERR_FRAME_TOO_LARGE, 1,
                        "frame of %u bytes exceeds the %u-byte limit", length, max_frame);
    char *buffer = malloc((size_t)length + 1); /* +1: never malloc(0) */
    if (buffer == NULL)
        return rlb_fail(failure, RLB_ERR_NOMEM, 1, "out of memory for a %u-byte frame", length);
    status = read_fully(fd, buffer, length, deadline_ms, &got, failure);
    if (status == RLB_OK && got < length)
        status = rlb_fail(failure, RLB_ERR_TRUNCATED, 1,
                          "the stream ended %zu bytes before the end of a frame", length - got);
    if (status != RLB_OK) {
        free(buffer);
        return status;
    }
    *body = buffer;
    *size = length;
    return RLB_OK;
}

static rlb_error write_parts(int fd, struct iovec *parts, int count, rlb_failure *failure)
{
    int first = 0;
    while (first < count) {
        if (parts[first].iov_len == 0) {
            first++;
            continue;
        }
        ssize_t written = writev(fd, parts + first, count - first);
        if (written < 0) {
            if (errno == EINTR)
                continue;
            if (errno == EPIPE)
                return rlb_fail(failure, RLB_ERR_CLOSED, 1, "the server went away (EPIPE)");
            return rlb_fail(failure, RLB_ERR_SYSTEM, 1, "write: %s", strerror(errno));
        }
        for (size_t left = (size_t)written; left > 0;) {
            size_t taken = left < parts[first].iov_len ? left : parts[first].iov_len;
            parts[first].iov_base = (char *)parts[first].iov_base + taken;
            parts[first].iov_len -= taken;
            left -= taken;
            if (parts[first].iov_len == 0)
                first++;
        }
    }
    return RLB_OK;
}

rlb_error rlb_frame_write(int fd, const char *body, size_t size, rlb_failure *failure)
{
    if (size > RLB_MAX_FRAME)
        return rlb_fail(failure, RLB_ERR_FRAME_TOO_LARGE, 0,
                        "a request of %zu bytes exceeds the %u-byte frame limit", size,
                        RLB_MAX_FRAME);
    unsigned char header[4] = {(unsigned char)(size >> 24), (unsigned char)(size >> 16),
                               (unsigned char)(size >> 8), (unsigned char)size};
    struct iovec parts[2] = {{header, sizeof header}, {(void *)body, size}};
    /* Block SIGPIPE for this write, so a vanished server is EPIPE and not a dead process;
     * then swallow the signal this write raised (if it was not pending already). */
    sigset_t pipe_signal, previous, pending;
    sigemptyset(&pipe_signal);
    sigaddset(&pipe_signal, SIGPIPE);
    sigpending(&pending);
    int already_pending = sigismember(&pending, SIGPIPE);
    pthread_sigmask(SIG_BLOCK, &pipe_signal, &previous);
    rlb_error status = write_parts(fd, parts, 2, failure);
    if (status == RLB_ERR_CLOSED && !already_pending) {
        const struct timespec no_wait = {0, 0};
        sigtimedwait(&pipe_signal, NULL, &no_wait);
    }
    pthread_sigmask(SIG_SETMASK, &previous, NULL);
    return status;
}

static rlb_error pipe_send(rlb_transport *self, const char *body, size_t size, rlb_failure *failure)
{
    return rlb_frame_write(((pipe_transport *)self)->write_fd, body, size, failure);
}

static rlb_error pipe_recv(rlb_transport *self, char **body, size_t *size, rlb_failure *failure)
{
    pipe_transport *transport = (pipe_transport *)self;
    return rlb_frame_read(transport->read_fd, RLB_MAX_FRAME, transport->timeout_ms, body, size,
                          failure);
}

/* Closing our ends lets the server see the end of its stream and exit. */
static void pipe_destroy(rlb_transport *self)
{
    pipe_transport *transport = (pipe_transport *)self;
    close(transport->read_fd);
    if (transport->write_fd != transport->read_fd)
        close(transport->write_fd);
    if (transport->child > 0) {
        int waited = 0;
        for (int tries = 0; tries < 1000 && waited == 0; tries++) { /* 10 s */
            waited = waitpid(transport->child, NULL, WNOHANG);
            if (waited == 0)
                usleep(10000);
        }
        if (waited == 0) {
            kill(transport->child, SIGKILL);
            waitpid(transport->child, NULL, 0);
        }
    }
    free(transport);
}

rlb_error rlb_pipe_transport(int read_fd, int write_fd, pid_t child, int timeout_ms,
                             rlb_transport **out, rlb_failure *failure)
{
    pipe_transport *transport = calloc(1, sizeof *transport);
    if (transport == NULL) {
        close(read_fd);
        close(write_fd);
        return rlb_fail(failure, RLB_ERR_NOMEM, 1, "out of memory");
    }
    transport->base.send = pipe_send;
    transport->base.recv = pipe_recv;
    transport->base.destroy = pipe_destroy;
    transport->read_fd = read_fd;
    transport->write_fd = write_fd;
    transport->child = child;
    transport->timeout_ms = timeout_ms;
    *out = &transport->base;
    return RLB_OK;
}

/* A descriptor becomes `target` in the child, without close-on-exec. */
static void move_fd(int fd, int target)
{
    if (fd == target)
        fcntl(fd, F_SETFD, 0);
    else
        dup2(fd, target);
}

static void close_pair(int pair[2])
{
    close(pair[0]);
    close(pair[1]);
}

/* The exec error travels back on a close-on-exec pipe: end of stream means exec worked. */
rlb_error rlb_spawn_transport(char *const argv[], int timeout_ms, rlb_transport **out,
                              rlb_failure *failure)
{
    int to_server[2], from_server[2], exec_status[2];
    if (pipe2(to_server, O_CLOEXEC) != 0)
        return rlb_fail(failure, RLB_ERR_SYSTEM, 1, "pipe: %s", strerror(errno));
    if (pipe2(from_server, O_CLOEXEC) != 0) {
        int saved = errno;
        close_pair(to_server);
        return rlb_fail(failure, RLB_ERR_SYSTEM, 1, "pipe: %s", strerror(saved));
    }
    if (pipe2(exec_status, O_CLOEXEC) != 0) {
        int saved = errno;
        close_pair(to_server);
        close_pair(from_server);
        return rlb_fail(failure, RLB_ERR_SYSTEM, 1, "pipe: %s", strerror(saved));
    }
    pid_t child = fork();
    if (child == 0) {
        move_fd(to_server[0], STDIN_FILENO);
        move_fd(from_server[1], STDOUT_FILENO);
        execvp(argv[0], argv);
        int error = errno;
        ssize_t reported = write(exec_status[1], &error, sizeof error);
        _exit(reported == sizeof error ? 127 : 126);
    }
    int saved = errno;
    close(to_server[0]);
    close(from_server[1]);
    close(exec_status[1]);
    int exec_error = 0;
    if (child > 0 && read(exec_status[0], &exec_error, sizeof exec_error) == sizeof exec_error) {
        waitpid(child, NULL, 0);
        child = -1;
        saved = exec_error;
    }
    close(exec_status[0]);
    if (child < 0) {
        close(to_server[1]);
        close(from_server[0]);
        return rlb_fail(failure, RLB_ERR_SYSTEM, 1, "cannot start %s: %s", argv[0],
                        strerror(saved));
    }
    return rlb_pipe_transport(from_server[0], to_server[1], child, timeout_ms, out, failure);
}
