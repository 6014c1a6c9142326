/* internal.h: what the library's sources (and its tests) share; not installed. */
#ifndef RLBENCH_INTERNAL_H
#define RLBENCH_INTERNAL_H

#include <msgpack.h>
#include <sys/types.h>
#include <time.h>

#include "rlbench.h"

#if __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "rlbench's C client uses ndarray data in place, which needs a little-endian machine"
#endif

#define RLB_MAX_FRAME (64u * 1024u * 1024u) /* SPEC.md 2.1 */
#define RLB_NDARRAY_EXT 1

/* Why the last call failed; every layer fills it through rlb_fail. */
typedef struct rlb_failure {
    rlb_error code;
    int fatal;
    char wire_code[64]; /* an error reply's code, "" for client-side failures */
    char message[512];
} rlb_failure;

rlb_error rlb_fail(rlb_failure *failure, rlb_error code, int fatal, const char *format, ...)
    __attribute__((format(printf, 4, 5)));

/* Milliseconds on the monotonic clock: the transports' deadlines. */
static inline int64_t rlb_now_ms(void)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (int64_t)now.tv_sec * 1000 + now.tv_nsec / 1000000;
}

/* ---- codec.c ---- */

/* Parses an ext type 1 payload; out->data points into payload (maybe unaligned). On error
 * *why says what is wrong. */
rlb_error rlb_ndarray_parse(const char *payload, size_t size, rlb_array *out, const char **why);
/* Packs an array as the ndarray extension; 0 on success, -1 when out of memory. */
int rlb_pack_ndarray(msgpack_packer *packer, const rlb_array *array);
/* Decodes one frame body and checks it is a valid message (SPEC.md 2.1): exactly one value,
 * every map with distinct str keys, a str type, well-formed ndarrays. On success *out holds
 * objects pointing into body; the caller destroys it either way. */
rlb_error rlb_decode_message(const char *body, size_t size, msgpack_unpacked *out,
                             rlb_failure *failure);
const msgpack_object *rlb_map_get(const msgpack_object *map, const char *key);
int rlb_is_str(const msgpack_object *object, const char *text);
/* Appends object as JSON to out; 0 on success, -1 when out of memory. */
int rlb_object_to_json(const msgpack_object *object, msgpack_sbuffer *out);

/* Request bodies in the key order of SPEC.md 7. A negative id leaves `id` out. Each returns
 * 0 on success, -1 when out of memory. */
int rlb_pack_hello(msgpack_packer *packer, int64_t id, const int64_t *protocols,
                   size_t protocol_count, const char *access, int64_t instances,
                   const char *client);
int rlb_pack_bare(msgpack_packer *packer, const char *type, int64_t id);
int rlb_pack_evaluate(msgpack_packer *packer, int64_t id, int checkpoint);
int rlb_pack_start(msgpack_packer *packer, int64_t id, const uint64_t *seeds, size_t count);
int rlb_pack_sample(msgpack_packer *packer, int64_t id, const rlb_array *states,
                    const rlb_array *actions, const uint64_t *seeds);
int rlb_pack_reset(msgpack_packer *packer, int64_t id, const int64_t *instances, size_t count);
int rlb_pack_actions(msgpack_packer *packer, const char *type, int64_t id,
                     const rlb_array *actions);

/* ---- transports ---- */

typedef struct rlb_transport rlb_transport;
struct rlb_transport {
    /* Sends one message body. */
    rlb_error (*send)(rlb_transport *self, const char *body, size_t size, rlb_failure *failure);
    /* Receives one body into *body (malloc'd, the caller frees it). */
    rlb_error (*recv)(rlb_transport *self, char **body, size_t *size, rlb_failure *failure);
    void (*destroy)(rlb_transport *self);
};

/* Frames over file descriptors (SPEC.md 2.1). A clean end of stream is RLB_ERR_CLOSED. */
rlb_error rlb_frame_read(int fd, uint32_t max_frame, int timeout_ms, char **body, size_t *size,
                         rlb_failure *failure);
rlb_error rlb_frame_write(int fd, const char *body, size_t size, rlb_failure *failure);

/* Takes ownership of both descriptors (closed on failure too); a child > 0 is waited for
 * on destroy. */
rlb_error rlb_pipe_transport(int read_fd, int write_fd, pid_t child, int timeout_ms,
                             rlb_transport **out, rlb_failure *failure);
/* Starts argv with its stdin and stdout as the pipes of a pipe transport. */
rlb_error rlb_spawn_transport(char *const argv[], int timeout_ms, rlb_transport **out,
                              rlb_failure *failure);
rlb_error rlb_zmq_transport(const char *address, const char *server_key, const char *client_key,
                            int timeout_ms, rlb_transport **out, rlb_failure *failure);

#endif
