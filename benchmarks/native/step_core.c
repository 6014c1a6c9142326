/* rlb-step-core: a prototype of a native server core (issue 22): what the step path of
 * `rlbench serve cart-pole-v1` costs when it is C instead of CPython.
 *
 *   rlb-step-core        # speaks protocol v1 on stdin/stdout to one client, like `rlbench serve`
 *
 * It serves cart-pole-v1 under the reset model to one instance and answers `hello`, `reset`,
 * `step`, `ping` and `close` with the messages SPEC.md gives them, byte-compatible with what the
 * Python, C and Rust clients expect (the same welcome fields, the ndarray extension, ids copied
 * back). It keeps the rules of that path: the handshake first, the action's type, shape and range,
 * a running episode, the budget, termination and truncation at the horizon, typed errors for the
 * rest. It is a prototype, not a server: one problem, no evaluation (`evaluate` is refused), no
 * other access model, and its start states come from its own generator (SplitMix64), not from the
 * session stream SPEC.md specifies, so its episodes are not the reference server's. The benchmark
 * (`benchmarks/overhead.py`) drives it with each client to show what a native core would buy. */
#define _GNU_SOURCE
#include <errno.h>
#include <math.h>
#include <msgpack.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>

#define MAX_REQUEST (1 << 20)
#define HORIZON 500
#define BUDGET 1000000000000LL
#define X_THRESHOLD 2.4
#define THETA_THRESHOLD (12 * 2 * M_PI / 360)
#define NDARRAY_EXT 1
#define INT64_CODE 8
#define FLOAT32_CODE 10
#define FLOAT64_CODE 11
#define BOOL_CODE 1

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

typedef struct {
    double state[4]; /* x, x_dot, theta, theta_dot */
    int greeted, running, closing;
    int64_t steps, used;
    uint64_t generator;
    msgpack_sbuffer reply;
    msgpack_packer packer;
} core;

/* The fields of a request this core reads. */
typedef struct {
    const msgpack_object *type, *id, *actions, *access, *protocol, *instances;
} request;

static uint64_t splitmix64(uint64_t *state)
{
    uint64_t z = (*state += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

/* cart_pole.dynamics: one explicit Euler step of the spec sheet's equations. */
static void cart_pole_step(double *s, double force)
{
    const double gravity = 9.8, pole_mass = 0.1, total_mass = 1.1, half_length = 0.5, tau = 0.02;
    const double pole_mass_length = pole_mass * half_length;
    double c = cos(s[2]), si = sin(s[2]);
    double temp = (force + pole_mass_length * (s[3] * s[3]) * si) / total_mass;
    double theta_acc =
        (gravity * si - c * temp) / (half_length * (4.0 / 3.0 - pole_mass * (c * c) / total_mass));
    double x_acc = temp - pole_mass_length * theta_acc * c / total_mass;
    s[0] += tau * s[1];
    s[1] += tau * x_acc;
    s[2] += tau * s[3];
    s[3] += tau * theta_acc;
}

static void pack_str(msgpack_packer *packer, const char *text)
{
    msgpack_pack_str_with_body(packer, text, strlen(text));
}

/* An ndarray extension of one dimension: header (code, ndim 1, two zero bytes, the length), data.
 */
static void pack_vector(msgpack_packer *packer, int code, uint32_t length, const void *data,
                        size_t item)
{
    unsigned char header[8] = {(unsigned char)code, 1, 0, 0, 0, 0, 0, 0};
    memcpy(header + 4, &length, 4); /* little-endian hosts only: a prototype */
    msgpack_pack_ext(packer, 8 + length * item, NDARRAY_EXT);
    msgpack_pack_ext_body(packer, header, 8);
    msgpack_pack_ext_body(packer, data, length * item);
}

/* An ndarray extension of shape (1, 4), float32: a batch of one observation. */
static void pack_observation(msgpack_packer *packer, const double *state)
{
    unsigned char header[16] = {FLOAT32_CODE, 2, 0, 0, 1, 0, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0};
    float observation[4] = {(float)state[0], (float)state[1], (float)state[2], (float)state[3]};
    msgpack_pack_ext(packer, 16 + sizeof observation, NDARRAY_EXT);
    msgpack_pack_ext_body(packer, header, 16);
    msgpack_pack_ext_body(packer, observation, sizeof observation);
}

/* The start of a reply of `fields` fields besides `type` and the `id` copied from the request. */
static void begin_reply(core *server, const request *message, const char *type, uint32_t fields)
{
    server->reply.size = 4; /* the frame's length prefix, filled in by `send_reply` */
    msgpack_pack_map(&server->packer, 1 + fields + (message->id != NULL));
    pack_str(&server->packer, "type");
    pack_str(&server->packer, type);
    if (message->id != NULL) {
        pack_str(&server->packer, "id");
        msgpack_pack_object(&server->packer, *message->id);
    }
}

static void error_reply(core *server, const request *message, const char *code, const char *text,
                        int fatal)
{
    begin_reply(server, message, "error", 4);
    pack_str(&server->packer, "code");
    pack_str(&server->packer, code);
    pack_str(&server->packer, "message");
    pack_str(&server->packer, text);
    pack_str(&server->packer, "fatal");
    fatal ? msgpack_pack_true(&server->packer) : msgpack_pack_false(&server->packer);
    server->closing |= fatal;
    pack_str(&server->packer, "in_reply_to");
    if (message->type != NULL)
        msgpack_pack_str_with_body(&server->packer, message->type->via.str.ptr,
                                   message->type->via.str.size);
    else
        msgpack_pack_nil(&server->packer);
}

static int is(const msgpack_object *field, const char *text)
{
    return field != NULL && field->type == MSGPACK_OBJECT_STR && field->via.str.size == strlen(text)
           && memcmp(field->via.str.ptr, text, field->via.str.size) == 0;
}

static void welcome(core *server, const request *message)
{
    int speaks_v1 = 0;
    if (message->protocol != NULL && message->protocol->type == MSGPACK_OBJECT_ARRAY)
        for (uint32_t i = 0; i < message->protocol->via.array.size; i++)
            speaks_v1 |= message->protocol->via.array.ptr[i].type == MSGPACK_OBJECT_POSITIVE_INTEGER
                         && message->protocol->via.array.ptr[i].via.u64 == 1;
    if (server->greeted) {
        error_reply(server, message, "out_of_sequence", "hello was already received", 0);
        return;
    }
    if (!speaks_v1) {
        error_reply(server, message, "protocol_mismatch", "this server speaks protocol 1", 1);
        return;
    }
    if (!is(message->access, "reset")) {
        error_reply(server, message, "access_unavailable", "this prototype serves the reset model",
                    1);
        return;
    }
    if (message->instances != NULL
        && !(message->instances->type == MSGPACK_OBJECT_POSITIVE_INTEGER
             && message->instances->via.u64 == 1)) {
        error_reply(server, message, "invalid_argument", "this prototype serves one instance", 0);
        return;
    }
    server->greeted = 1;
    msgpack_packer *p = &server->packer;
    const float low[4] = {-4.8f, -INFINITY, -(float)(2 * THETA_THRESHOLD), -INFINITY};
    const float high[4] = {4.8f, INFINITY, (float)(2 * THETA_THRESHOLD), INFINITY};
    begin_reply(server, message, "welcome", 14);
    pack_str(p, "protocol");
    msgpack_pack_int(p, 1);
    pack_str(p, "session");
    pack_str(p, "0000000000000000");
    pack_str(p, "problem");
    msgpack_pack_map(p, 4);
    pack_str(p, "id");
    pack_str(p, "cart-pole");
    pack_str(p, "version");
    msgpack_pack_int(p, 1);
    pack_str(p, "name");
    pack_str(p, "cart-pole-v1");
    pack_str(p, "kwargs");
    msgpack_pack_map(p, 0);
    pack_str(p, "access");
    pack_str(p, "reset");
    pack_str(p, "offered");
    msgpack_pack_array(p, 1);
    pack_str(p, "reset");
    pack_str(p, "instances");
    msgpack_pack_int(p, 1);
    pack_str(p, "spaces");
    msgpack_pack_map(p, 2);
    pack_str(p, "observation");
    msgpack_pack_map(p, 3);
    pack_str(p, "kind");
    pack_str(p, "box");
    pack_str(p, "low");
    pack_vector(p, FLOAT32_CODE, 4, low, sizeof *low);
    pack_str(p, "high");
    pack_vector(p, FLOAT32_CODE, 4, high, sizeof *high);
    pack_str(p, "action");
    msgpack_pack_map(p, 2);
    pack_str(p, "kind");
    pack_str(p, "discrete");
    pack_str(p, "n");
    msgpack_pack_int(p, 2);
    pack_str(p, "discount");
    msgpack_pack_double(p, 1.0);
    pack_str(p, "horizon");
    msgpack_pack_int(p, HORIZON);
    pack_str(p, "reward_range");
    msgpack_pack_array(p, 2);
    msgpack_pack_double(p, 1.0);
    msgpack_pack_double(p, 1.0);
    pack_str(p, "budget");
    msgpack_pack_int64(p, BUDGET);
    pack_str(p, "evaluation_episodes");
    msgpack_pack_int(p, 100);
    pack_str(p, "checkpoint_episodes");
    msgpack_pack_int(p, 10);
    pack_str(p, "limits");
    msgpack_pack_map(p, 5);
    pack_str(p, "max_frame");
    msgpack_pack_int(p, MAX_REQUEST);
    pack_str(p, "max_reply");
    msgpack_pack_int(p, MAX_REQUEST);
    pack_str(p, "max_batch");
    msgpack_pack_int(p, 1);
    pack_str(p, "max_instances");
    msgpack_pack_int(p, 1);
    pack_str(p, "max_checkpoints");
    msgpack_pack_int(p, 0);
}

static void reset(core *server, const request *message)
{
    if (server->used + 1 > BUDGET) {
        error_reply(server, message, "budget_exhausted", "reset would exceed the budget", 0);
        return;
    }
    for (int i = 0; i < 4; i++) /* Uniform[-0.05, 0.05), from 53 random bits */
        server->state[i] = -0.05 + 0.1 * (double)(splitmix64(&server->generator) >> 11) * 0x1.0p-53;
    server->running = 1;
    server->steps = 0;
    server->used++;
    const int64_t instance = 0;
    begin_reply(server, message, "reset_reply", 2);
    pack_str(&server->packer, "instances");
    pack_vector(&server->packer, INT64_CODE, 1, &instance, sizeof instance);
    pack_str(&server->packer, "observations");
    pack_observation(&server->packer, server->state);
}

/* The action of a step request, checked as the server checks it; -1 (an error reply made) if
 * invalid. */
static int64_t checked_action(core *server, const request *message)
{
    static const unsigned char header[8] = {INT64_CODE, 1, 0, 0,
                                            1,          0, 0, 0}; /* int64, shape (1,) */
    const msgpack_object *actions = message->actions;
    if (actions == NULL) {
        error_reply(server, message, "invalid_argument", "'step' needs the field 'actions'", 0);
        return -1;
    }
    if (actions->type != MSGPACK_OBJECT_EXT || actions->via.ext.type != NDARRAY_EXT
        || actions->via.ext.size != 16
        || memcmp(actions->via.ext.ptr, header, sizeof header) != 0) {
        error_reply(server, message, "invalid_argument",
                    "actions: this prototype takes an int64 array of shape (1,)", 0);
        return -1;
    }
    int64_t action;
    memcpy(&action, actions->via.ext.ptr + 8, sizeof action);
    if (action < 0 || action > 1) {
        error_reply(server, message, "out_of_range", "actions: values must lie in [0, 1]", 0);
        return -1;
    }
    return action;
}

static void step(core *server, const request *message)
{
    int64_t action = checked_action(server, message);
    if (action < 0)
        return;
    if (!server->running) {
        error_reply(server, message, "out_of_sequence",
                    "instance 0 has no running episode: call reset first", 0);
        return;
    }
    if (server->used + 1 > BUDGET) {
        error_reply(server, message, "budget_exhausted", "step would exceed the budget", 0);
        return;
    }
    cart_pole_step(server->state, action == 1 ? 10.0 : -10.0);
    _Bool terminated =
        fabs(server->state[0]) > X_THRESHOLD || fabs(server->state[2]) > THETA_THRESHOLD;
    _Bool truncated = !terminated && server->steps >= HORIZON - 1;
    server->steps++;
    server->used++;
    server->running = !(terminated || truncated);
    const double reward = 1.0;
    begin_reply(server, message, "step_reply", 4);
    pack_str(&server->packer, "observations");
    pack_observation(&server->packer, server->state);
    pack_str(&server->packer, "rewards");
    pack_vector(&server->packer, FLOAT64_CODE, 1, &reward, sizeof reward);
    pack_str(&server->packer, "terminated");
    pack_vector(&server->packer, BOOL_CODE, 1, &terminated, 1);
    pack_str(&server->packer, "truncated");
    pack_vector(&server->packer, BOOL_CODE, 1, &truncated, 1);
}

/* Answer one decoded request; 0 once the session is over (after `close` or a fatal error). */
static int answer(core *server, const msgpack_object *body)
{
    request message = {0};
    if (body->type == MSGPACK_OBJECT_MAP)
        for (uint32_t i = 0; i < body->via.map.size; i++) {
            const msgpack_object *key = &body->via.map.ptr[i].key,
                                 *value = &body->via.map.ptr[i].val;
            if (value->type == MSGPACK_OBJECT_NIL) /* a field at nil is a field not given */
                continue;
            const msgpack_object **slot = is(key, "type")        ? &message.type
                                          : is(key, "id")        ? &message.id
                                          : is(key, "actions")   ? &message.actions
                                          : is(key, "access")    ? &message.access
                                          : is(key, "protocol")  ? &message.protocol
                                          : is(key, "instances") ? &message.instances
                                                                 : NULL;
            if (slot != NULL)
                *slot = value;
        }
    if (message.type == NULL || message.type->type != MSGPACK_OBJECT_STR) {
        message.type = NULL;
        error_reply(server, &message, "malformed_message",
                    "a message must be a map with a string 'type'", 0);
    } else if (is(message.type, "ping"))
        begin_reply(server, &message, "pong", 0);
    else if (is(message.type, "close")) {
        begin_reply(server, &message, "close_reply", 0);
        return 0;
    } else if (is(message.type, "hello"))
        welcome(server, &message);
    else if (!server->greeted)
        error_reply(server, &message, "out_of_sequence", "the session starts with a hello", 0);
    else if (is(message.type, "step"))
        step(server, &message);
    else if (is(message.type, "reset"))
        reset(server, &message);
    else
        error_reply(server, &message, "unknown_message",
                    "this prototype answers hello, reset, step, ping, close", 0);
    return !server->closing;
}

int main(void)
{
    static char body[MAX_REQUEST];
    core server = {.generator = 0};
    msgpack_sbuffer_init(&server.reply);
    msgpack_packer_init(&server.packer, &server.reply, msgpack_sbuffer_write);
    msgpack_sbuffer_write(&server.reply, "\0\0\0\0", 4);
    msgpack_unpacked decoded;
    msgpack_unpacked_init(&decoded);
    int open = 1;
    uint32_t length;
    while (open && read_length(0, &length)) {
        if (length > MAX_REQUEST) {
            request none = {0};
            error_reply(&server, &none, "frame_too_large", "the frame exceeds max_frame", 1);
            open = 0;
        } else if (!read_exact(0, body, length))
            break;
        else {
            size_t offset = 0;
            if (msgpack_unpack_next(&decoded, body, length, &offset) == MSGPACK_UNPACK_SUCCESS
                && offset == length)
                open = answer(&server, &decoded.data);
            else {
                request none = {0};
                error_reply(&server, &none, "malformed_message",
                            "the frame body is not one msgpack value", 0);
            }
        }
        put_length(server.reply.data, server.reply.size - 4);
        if (!write_all(1, server.reply.data, server.reply.size))
            break;
    }
    msgpack_unpacked_destroy(&decoded);
    msgpack_sbuffer_destroy(&server.reply);
    return 0;
}
