/* session.c: sessions and the calls of SPEC.md 7 on top of a transport. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "internal.h"

#define DEFAULT_CLIENT_NAME "rlbench-c/1"

/* Blocks freed together: a reply's arrays, or the welcome's strings and spaces. */
typedef struct pool {
    void **blocks;
    size_t count, capacity;
} pool;

struct rlb_session {
    rlb_transport *transport; /* NULL once the session is over */
    int64_t last_id;
    rlb_failure failure;
    msgpack_sbuffer request;
    char *reply_body; /* the last reply and what was decoded from it */
    msgpack_unpacked reply;
    pool reply_pool;
    pool welcome_pool;
    int has_welcome;
    rlb_welcome welcome;
    rlb_space state_space;
    rlb_array initial_observations;
    msgpack_sbuffer record_json;
};

/* ---- errors ---- */

static const struct {
    const char *name;
    const char *description;
    int fatal; /* of a wire code, when its error reply does not say */
} ERRORS[] = {
    [RLB_OK] = {"ok", "success", 0},
    [RLB_ERR_MALFORMED_MESSAGE] = {"malformed_message", "a frame body is not a valid message", 0},
    [RLB_ERR_FRAME_TOO_LARGE] = {"frame_too_large", "a frame exceeds the size limit", 1},
    [RLB_ERR_UNKNOWN_MESSAGE] = {"unknown_message", "the message type is unknown", 0},
    [RLB_ERR_INVALID_ARGUMENT] = {"invalid_argument", "a field is missing or ill-typed", 0},
    [RLB_ERR_OUT_OF_RANGE] = {"out_of_range", "a value lies outside its space", 0},
    [RLB_ERR_PROTOCOL_MISMATCH] = {"protocol_mismatch", "no protocol version in common", 1},
    [RLB_ERR_ACCESS_UNAVAILABLE] = {"access_unavailable", "this access model is not offered", 1},
    [RLB_ERR_ACCESS_DENIED] = {"access_denied", "the call needs a richer access model", 0},
    [RLB_ERR_BUDGET_EXHAUSTED] = {"budget_exhausted", "the call would exceed the budget", 0},
    [RLB_ERR_OUT_OF_SEQUENCE] = {"out_of_sequence", "a valid call at the wrong time", 0},
    [RLB_ERR_LIMIT_EXCEEDED] = {"limit_exceeded", "a request exceeds a server limit", 0},
    [RLB_ERR_INTERNAL_ERROR] = {"internal_error", "the problem failed inside the server", 0},
    [RLB_ERR_SERVER_CLOSING] = {"server_closing", "the server is shutting down", 1},
    [RLB_ERR_UNAUTHORIZED] = {"unauthorized", "the server refused the handshake", 1},
    [RLB_ERR_UNKNOWN_CODE] = {"unknown_code", "an error code this library does not know", 0},
    [RLB_ERR_CLOSED] = {"closed", "the connection is closed or the peer vanished", 0},
    [RLB_ERR_TRUNCATED] = {"truncated", "the stream ended inside a frame", 0},
    [RLB_ERR_TIMEOUT] = {"timeout", "no reply within the deadline", 0},
    [RLB_ERR_NOMEM] = {"nomem", "out of memory", 0},
    [RLB_ERR_SYSTEM] = {"system", "a system call failed", 0},
    [RLB_ERR_BAD_REPLY] = {"bad_reply", "the reply does not answer the request", 0},
    [RLB_ERR_UNSUPPORTED] = {"unsupported", "not supported by this client", 0},
    [RLB_ERR_USAGE] = {"usage", "invalid use of the library", 0},
    [RLB_ERR_POLICY] = {"policy", "the evaluation policy failed", 0},
};

static int known(rlb_error error)
{
    return error >= RLB_OK && error <= RLB_ERR_POLICY;
}

const char *rlb_strerror(rlb_error error)
{
    return known(error) ? ERRORS[error].description : "unknown rlbench error";
}

const char *rlb_error_name(rlb_error error)
{
    return known(error) ? ERRORS[error].name : "unknown";
}

/* A NULL session is what rlb_connect/rlb_spawn leave when they run out of memory. */
rlb_error rlb_last_error(const rlb_session *session)
{
    return session ? session->failure.code : RLB_ERR_NOMEM;
}

const char *rlb_last_error_message(const rlb_session *session)
{
    return session ? session->failure.message : "no session (out of memory creating it)";
}

int rlb_last_error_fatal(const rlb_session *session)
{
    return session ? session->failure.fatal : 1;
}

const char *rlb_last_error_code(const rlb_session *session)
{
    return session ? session->failure.wire_code : "";
}

int rlb_is_closed(const rlb_session *session)
{
    return session == NULL || session->transport == NULL;
}

const rlb_welcome *rlb_welcome_info(const rlb_session *session)
{
    return session && session->has_welcome ? &session->welcome : NULL;
}

/* ---- memory ---- */

static void *pool_alloc(pool *memory, size_t size)
{
    if (memory->count == memory->capacity) {
        size_t capacity = memory->capacity ? 2 * memory->capacity : 16;
        void **blocks = realloc(memory->blocks, capacity * sizeof *blocks);
        if (blocks == NULL)
            return NULL;
        memory->blocks = blocks;
        memory->capacity = capacity;
    }
    void *block = malloc(size ? size : 1);
    if (block != NULL)
        memory->blocks[memory->count++] = block;
    return block;
}

static void pool_clear(pool *memory)
{
    for (size_t i = 0; i < memory->count; i++)
        free(memory->blocks[i]);
    memory->count = 0;
}

static void pool_free(pool *memory)
{
    pool_clear(memory);
    free(memory->blocks);
    memory->blocks = NULL;
    memory->capacity = 0;
}

static void release_reply(rlb_session *session)
{
    pool_clear(&session->reply_pool);
    msgpack_unpacked_destroy(&session->reply);
    msgpack_unpacked_init(&session->reply);
    free(session->reply_body);
    session->reply_body = NULL;
}

static void shut(rlb_session *session)
{
    if (session->transport != NULL) {
        session->transport->destroy(session->transport);
        session->transport = NULL;
    }
}

/* Every failure goes through here, so a fatal one always ends the session. */
static rlb_error failed(rlb_session *session)
{
    if (session->failure.fatal)
        shut(session);
    return session->failure.code;
}

/* ---- one request, one reply ---- */

/* RLB_OK, or why no call can start: no session, or one that is over. */
static rlb_error begin_call(rlb_session *session, msgpack_packer *packer)
{
    if (session == NULL)
        return RLB_ERR_USAGE;
    memset(&session->failure, 0, sizeof session->failure);
    if (session->transport == NULL)
        return rlb_fail(&session->failure, RLB_ERR_CLOSED, 1, "the session is closed");
    release_reply(session);
    msgpack_sbuffer_clear(&session->request);
    msgpack_packer_init(packer, &session->request, msgpack_sbuffer_write);
    return RLB_OK;
}

static rlb_error error_reply(rlb_session *session, const msgpack_object *reply)
{
    rlb_failure *failure = &session->failure;
    const msgpack_object *code = rlb_map_get(reply, "code");
    const msgpack_object *message = rlb_map_get(reply, "message");
    const msgpack_object *fatal = rlb_map_get(reply, "fatal");
    rlb_error error = RLB_ERR_UNKNOWN_CODE;
    for (rlb_error wire = RLB_ERR_MALFORMED_MESSAGE; wire <= RLB_ERR_UNAUTHORIZED; wire++)
        if (code != NULL && rlb_is_str(code, ERRORS[wire].name))
            error = wire;
    int is_fatal = fatal != NULL && fatal->type == MSGPACK_OBJECT_BOOLEAN ? fatal->via.boolean
                                                                          : ERRORS[error].fatal;
    if (message != NULL && message->type == MSGPACK_OBJECT_STR && message->via.str.size > 0)
        rlb_fail(failure, error, is_fatal, "%.*s", (int)message->via.str.size,
                 message->via.str.ptr);
    else
        rlb_fail(failure, error, is_fatal, "%s", rlb_strerror(error));
    if (code != NULL && code->type == MSGPACK_OBJECT_STR)
        snprintf(failure->wire_code, sizeof failure->wire_code, "%.*s", (int)code->via.str.size,
                 code->via.str.ptr);
    return failed(session);
}

/* Sends the packed request and reads its reply, which must have one of the expected types. */
static rlb_error exchange(rlb_session *session, int pack_status, const char *request_type,
                          const char *expected, const char *also_expected,
                          const msgpack_object **reply)
{
    rlb_failure *failure = &session->failure;
    if (pack_status != 0) {
        rlb_fail(failure, RLB_ERR_NOMEM, 0, "out of memory building a request");
        return failed(session);
    }
    size_t size;
    if (session->transport->send(session->transport, session->request.data, session->request.size,
                                 failure)
            != RLB_OK
        || session->transport->recv(session->transport, &session->reply_body, &size, failure)
               != RLB_OK
        || rlb_decode_message(session->reply_body, size, &session->reply, failure) != RLB_OK)
        return failed(session);
    const msgpack_object *root = &session->reply.data;
    const msgpack_object *type = rlb_map_get(root, "type");
    if (rlb_is_str(type, "error"))
        return error_reply(session, root);
    if (!rlb_is_str(type, expected) && !(also_expected && rlb_is_str(type, also_expected))) {
        rlb_fail(failure, RLB_ERR_BAD_REPLY, 0, "expected %s in reply to %s, got '%.*s'", expected,
                 request_type, (int)type->via.str.size, type->via.str.ptr);
        return failed(session);
    }
    *reply = root;
    return RLB_OK;
}

/* ---- reading replies ---- */

static rlb_error bad_field(rlb_session *session, const char *key, const char *wanted)
{
    return rlb_fail(&session->failure, RLB_ERR_BAD_REPLY, 0,
                    "reply field '%s' is missing or not %s", key, wanted);
}

static rlb_error field_int(rlb_session *session, const msgpack_object *map, const char *key,
                           int64_t *out)
{
    const msgpack_object *value = rlb_map_get(map, key);
    if (value != NULL && value->type == MSGPACK_OBJECT_NEGATIVE_INTEGER) {
        *out = value->via.i64;
        return RLB_OK;
    }
    if (value != NULL && value->type == MSGPACK_OBJECT_POSITIVE_INTEGER
        && value->via.u64 <= INT64_MAX) {
        *out = (int64_t)value->via.u64;
        return RLB_OK;
    }
    return bad_field(session, key, "an integer");
}

static int as_double(const msgpack_object *value, double *out)
{
    switch (value->type) {
    case MSGPACK_OBJECT_FLOAT32:
    case MSGPACK_OBJECT_FLOAT64: *out = value->via.f64; return 1;
    case MSGPACK_OBJECT_POSITIVE_INTEGER: *out = (double)value->via.u64; return 1;
    case MSGPACK_OBJECT_NEGATIVE_INTEGER: *out = (double)value->via.i64; return 1;
    default: return 0;
    }
}

static rlb_error field_double(rlb_session *session, const msgpack_object *map, const char *key,
                              double *out)
{
    const msgpack_object *value = rlb_map_get(map, key);
    return value != NULL && as_double(value, out) ? RLB_OK : bad_field(session, key, "a number");
}

static rlb_error field_pair(rlb_session *session, const msgpack_object *map, const char *key,
                            double out[2])
{
    const msgpack_object *value = rlb_map_get(map, key);
    if (value != NULL && value->type == MSGPACK_OBJECT_ARRAY && value->via.array.size == 2
        && as_double(&value->via.array.ptr[0], &out[0])
        && as_double(&value->via.array.ptr[1], &out[1]))
        return RLB_OK;
    return bad_field(session, key, "a list of two numbers");
}

static rlb_error field_str(rlb_session *session, const msgpack_object *map, const char *key,
                           pool *memory, const char **out)
{
    const msgpack_object *value = rlb_map_get(map, key);
    if (value == NULL || value->type != MSGPACK_OBJECT_STR)
        return bad_field(session, key, "a str");
    char *text = pool_alloc(memory, value->via.str.size + 1);
    if (text == NULL)
        return rlb_fail(&session->failure, RLB_ERR_NOMEM, 0, "out of memory");
    memcpy(text, value->via.str.ptr, value->via.str.size);
    text[value->via.str.size] = '\0';
    *out = text;
    return RLB_OK;
}

static rlb_error field_map(rlb_session *session, const msgpack_object *map, const char *key,
                           const msgpack_object **out)
{
    *out = rlb_map_get(map, key);
    return *out != NULL && (*out)->type == MSGPACK_OBJECT_MAP ? RLB_OK
                                                              : bad_field(session, key, "a map");
}

typedef struct leaf_tally {
    size_t count, floats, booleans;
} leaf_tally;

/* 1 if value is a rectangular list with shape's axes whose leaves are numbers or booleans;
 * counts them. It visits only objects that exist, so its time is bounded by the message. */
static int check_list(const msgpack_object *value, const rlb_array *shape, uint32_t axis,
                      leaf_tally *tally)
{
    if (axis < shape->ndim) {
        if (value->type != MSGPACK_OBJECT_ARRAY || value->via.array.size != shape->shape[axis])
            return 0;
        for (uint32_t i = 0; i < value->via.array.size; i++)
            if (!check_list(&value->via.array.ptr[i], shape, axis + 1, tally))
                return 0;
        return 1;
    }
    tally->count++;
    switch (value->type) {
    case MSGPACK_OBJECT_FLOAT32:
    case MSGPACK_OBJECT_FLOAT64: tally->floats++; return 1;
    case MSGPACK_OBJECT_BOOLEAN: tally->booleans++; return 1;
    case MSGPACK_OBJECT_NEGATIVE_INTEGER: return 1;
    case MSGPACK_OBJECT_POSITIVE_INTEGER: return value->via.u64 <= INT64_MAX;
    default: return 0;
    }
}

/* Writes the leaves of a checked list in C order. */
static void fill_from_list(const msgpack_object *value, rlb_array *out, size_t *index)
{
    if (value->type == MSGPACK_OBJECT_ARRAY) {
        for (uint32_t i = 0; i < value->via.array.size; i++)
            fill_from_list(&value->via.array.ptr[i], out, index);
    } else if (out->dtype == RLB_BOOL) {
        ((uint8_t *)out->data)[(*index)++] = value->via.boolean;
    } else if (out->dtype == RLB_INT64) {
        ((int64_t *)out->data)[(*index)++] = value->via.i64;
    } else {
        as_double(value, &((double *)out->data)[(*index)++]);
    }
}

/* A plain list where an ndarray is expected (SPEC.md 4 allows lists for batches): all
 * integers give int64, any float float64, all booleans bool. 0 if it is none of these. */
static int array_from_list(const msgpack_object *list, pool *memory, rlb_array *out)
{
    memset(out, 0, sizeof *out);
    for (const msgpack_object *level = list; level->type == MSGPACK_OBJECT_ARRAY;
         level = &level->via.array.ptr[0]) {
        if (out->ndim == RLB_MAX_NDIM)
            return 0;
        out->shape[out->ndim++] = level->via.array.size;
        if (level->via.array.size == 0)
            break;
    }
    leaf_tally tally = {0};
    if (!check_list(list, out, 0, &tally) || (tally.booleans && tally.booleans != tally.count))
        return 0;
    out->dtype = tally.booleans ? RLB_BOOL : tally.floats ? RLB_FLOAT64 : RLB_INT64;
    out->data = pool_alloc(memory, tally.count * rlb_dtype_size(out->dtype));
    size_t index = 0;
    if (out->data != NULL)
        fill_from_list(list, out, &index);
    return out->data != NULL;
}

/* An ndarray (or a plain list) named key, copied into memory so that its data is aligned. */
static rlb_error array_value(rlb_session *session, const msgpack_object *value, const char *key,
                             pool *memory, rlb_array *out)
{
    const char *why;
    if (value != NULL && value->type == MSGPACK_OBJECT_ARRAY)
        return array_from_list(value, memory, out) ? RLB_OK
                                                   : bad_field(session, key, "a list of numbers");
    if (value == NULL || value->type != MSGPACK_OBJECT_EXT || value->via.ext.type != RLB_NDARRAY_EXT
        || rlb_ndarray_parse(value->via.ext.ptr, value->via.ext.size, out, &why) != RLB_OK)
        return bad_field(session, key, "an ndarray");
    size_t size = rlb_array_count(out) * rlb_dtype_size(out->dtype);
    void *data = pool_alloc(memory, size);
    if (data == NULL)
        return rlb_fail(&session->failure, RLB_ERR_NOMEM, 0, "out of memory");
    memcpy(data, out->data, size);
    out->data = data;
    return RLB_OK;
}

static rlb_error field_array(rlb_session *session, const msgpack_object *map, const char *key,
                             pool *memory, rlb_array *out)
{
    return array_value(session, rlb_map_get(map, key), key, memory, out);
}

/* A batch of n: at least one axis, n long. */
static rlb_error field_batch(rlb_session *session, const msgpack_object *map, const char *key,
                             int64_t n, rlb_array *out)
{
    rlb_error status = field_array(session, map, key, &session->reply_pool, out);
    if (status == RLB_OK && (out->ndim == 0 || (n >= 0 && out->shape[0] != (uint64_t)n)))
        return bad_field(session, key, "a batch of the requested size");
    return status;
}

/* ---- spaces ---- */

static rlb_error parse_space(rlb_session *session, const msgpack_object *description,
                             const char *name, rlb_space *space)
{
    rlb_failure *failure = &session->failure;
    pool *memory = &session->welcome_pool;
    const msgpack_object *kind = rlb_map_get(description, "kind");
    memset(space, 0, sizeof *space);
    space->size = 1;
    if (kind == NULL || kind->type != MSGPACK_OBJECT_STR)
        return rlb_fail(failure, RLB_ERR_BAD_REPLY, 1, "the %s space has no kind", name);
    if (rlb_is_str(kind, "discrete")) {
        space->kind = RLB_SPACE_DISCRETE;
        space->dtype = RLB_INT64;
        if (field_int(session, description, "n", &space->n) != RLB_OK)
            return failure->code;
        if (rlb_map_get(description, "start") != NULL)
            return field_int(session, description, "start", &space->start);
        return RLB_OK;
    }
    if (rlb_is_str(kind, "multi_binary")) {
        space->kind = RLB_SPACE_MULTI_BINARY;
        space->dtype = RLB_INT8;
        if (field_int(session, description, "n", &space->n) != RLB_OK)
            return failure->code;
        if (space->n < 1 || space->n > UINT32_MAX)
            return bad_field(session, "n", "a positive 32-bit integer");
        space->ndim = 1;
        space->shape[0] = (uint32_t)space->n;
        space->size = (size_t)space->n;
        return RLB_OK;
    }
    if (rlb_is_str(kind, "box")) {
        space->kind = RLB_SPACE_BOX;
        if (field_array(session, description, "low", memory, &space->low) != RLB_OK
            || field_array(session, description, "high", memory, &space->high) != RLB_OK)
            return failure->code;
        if (space->low.dtype != space->high.dtype || space->low.ndim != space->high.ndim
            || memcmp(space->low.shape, space->high.shape, 4 * space->low.ndim) != 0
            || space->low.dtype == RLB_BOOL)
            return bad_field(session, "high", "a numeric ndarray like 'low'");
        space->dtype = space->low.dtype;
        space->ndim = space->low.ndim;
        memcpy(space->shape, space->low.shape, sizeof space->shape);
        space->size = rlb_array_count(&space->low);
        return RLB_OK;
    }
    if (rlb_is_str(kind, "multi_discrete")) {
        space->kind = RLB_SPACE_MULTI_DISCRETE;
        space->dtype = RLB_INT64;
        if (field_array(session, description, "nvec", memory, &space->nvec) != RLB_OK)
            return failure->code;
        if (space->nvec.ndim != 1 || space->nvec.dtype != RLB_INT64)
            return bad_field(session, "nvec", "a 1-d int64 ndarray");
        space->ndim = 1;
        space->shape[0] = space->nvec.shape[0];
        space->size = space->nvec.shape[0];
        if (rlb_map_get(description, "start") != NULL) {
            if (field_array(session, description, "start", memory, &space->starts) != RLB_OK)
                return failure->code;
            if (space->starts.dtype != RLB_INT64 || space->starts.ndim != 1
                || space->starts.shape[0] != space->size)
                return bad_field(session, "start", "an int64 ndarray like 'nvec'");
            return RLB_OK;
        }
        space->starts = space->nvec;
        space->starts.data = pool_alloc(memory, space->size * sizeof(int64_t));
        if (space->starts.data == NULL)
            return rlb_fail(failure, RLB_ERR_NOMEM, 1, "out of memory");
        memset(space->starts.data, 0, space->size * sizeof(int64_t));
        return RLB_OK;
    }
    return rlb_fail(failure, RLB_ERR_UNSUPPORTED, 1,
                    "the %s space is of kind '%.*s', which this client does not support "
                    "(it reads discrete, box, multi_discrete and multi_binary)",
                    name, (int)kind->via.str.size, kind->via.str.ptr);
}

/* ---- the handshake ---- */

static rlb_error parse_welcome(rlb_session *session, const msgpack_object *reply)
{
    rlb_welcome *welcome = &session->welcome;
    pool *memory = &session->welcome_pool;
    const msgpack_object *problem, *spaces, *limits, *description;
    if (field_int(session, reply, "protocol", &welcome->protocol) != RLB_OK
        || field_str(session, reply, "session", memory, &welcome->session_id) != RLB_OK
        || field_map(session, reply, "problem", &problem) != RLB_OK
        || field_str(session, problem, "id", memory, &welcome->problem_id) != RLB_OK
        || field_int(session, problem, "version", &welcome->problem_version) != RLB_OK
        || field_str(session, problem, "name", memory, &welcome->problem) != RLB_OK
        || field_str(session, reply, "access", memory, &welcome->access) != RLB_OK
        || field_map(session, reply, "spaces", &spaces) != RLB_OK
        || field_map(session, spaces, "observation", &description) != RLB_OK
        || parse_space(session, description, "observation", &welcome->observation_space) != RLB_OK
        || field_map(session, spaces, "action", &description) != RLB_OK
        || parse_space(session, description, "action", &welcome->action_space) != RLB_OK
        || field_pair(session, reply, "reward_range", welcome->reward_range) != RLB_OK
        || field_double(session, reply, "discount", &welcome->discount) != RLB_OK
        || field_int(session, reply, "horizon", &welcome->horizon) != RLB_OK
        || field_int(session, reply, "budget", &welcome->budget) != RLB_OK
        || field_int(session, reply, "evaluation_episodes", &welcome->evaluation_episodes) != RLB_OK
        || field_int(session, reply, "instances", &welcome->instances) != RLB_OK
        || field_map(session, reply, "limits", &limits) != RLB_OK
        || field_int(session, limits, "max_frame", &welcome->max_frame) != RLB_OK
        || field_int(session, limits, "max_batch", &welcome->max_batch) != RLB_OK
        || field_int(session, limits, "max_instances", &welcome->max_instances) != RLB_OK)
        return session->failure.code;
    if (rlb_map_get(spaces, "state") != NULL) {
        if (field_map(session, spaces, "state", &description) != RLB_OK
            || parse_space(session, description, "state", &session->state_space) != RLB_OK)
            return session->failure.code;
        welcome->state_space = &session->state_space;
    }
    if (rlb_map_get(reply, "explicit_form") != NULL
        && field_str(session, reply, "explicit_form", memory, &welcome->explicit_form) != RLB_OK)
        return session->failure.code;
    if ((rlb_map_get(limits, "max_reply") != NULL
         && field_int(session, limits, "max_reply", &welcome->max_reply) != RLB_OK)
        || (rlb_map_get(limits, "max_checkpoints") != NULL
            && field_int(session, limits, "max_checkpoints", &welcome->max_checkpoints) != RLB_OK)
        || (rlb_map_get(reply, "checkpoint_episodes") != NULL
            && field_int(session, reply, "checkpoint_episodes", &welcome->checkpoint_episodes)
                   != RLB_OK))
        return session->failure.code;
    if (rlb_map_get(reply, "observations") != NULL) {
        if (field_array(session, reply, "observations", memory, &session->initial_observations)
            != RLB_OK)
            return session->failure.code;
        welcome->initial_observations = &session->initial_observations;
    }
    session->has_welcome = 1;
    return RLB_OK;
}

static rlb_error hello(rlb_session *session, const char *access, const rlb_options *options)
{
    static const int64_t protocols[] = {1};
    msgpack_packer packer;
    const msgpack_object *reply;
    int64_t instances = options && options->instances > 0 ? options->instances : 1;
    const char *client =
        options && options->client_name ? options->client_name : DEFAULT_CLIENT_NAME;
    rlb_error status = begin_call(session, &packer);
    if (status != RLB_OK)
        return status;
    int packed =
        rlb_pack_hello(&packer, ++session->last_id, protocols, 1, access, instances, client);
    if (exchange(session, packed, "hello", "welcome", NULL, &reply) != RLB_OK)
        return session->failure.code;
    /* A welcome this client cannot read leaves no usable session. */
    if (parse_welcome(session, reply) != RLB_OK) {
        session->failure.fatal = 1;
        return failed(session);
    }
    return RLB_OK;
}

static rlb_session *new_session(void)
{
    rlb_session *session = calloc(1, sizeof *session);
    if (session != NULL) {
        msgpack_sbuffer_init(&session->request);
        msgpack_sbuffer_init(&session->record_json);
        msgpack_unpacked_init(&session->reply);
    }
    return session;
}

static const char *from_environment(const char *given, const char *variable)
{
    const char *value = given ? given : getenv(variable);
    return value && value[0] ? value : NULL;
}

/* "fd:R,W" with two decimal descriptors. */
static int parse_fd_address(const char *address, int *read_fd, int *write_fd)
{
    char *end;
    long first = strtol(address + 3, &end, 10);
    if (end == address + 3 || *end != ',' || first < 0 || first > INT32_MAX)
        return 0;
    const char *second_text = end + 1;
    long second = strtol(second_text, &end, 10);
    if (end == second_text || *end != '\0' || second < 0 || second > INT32_MAX)
        return 0;
    *read_fd = (int)first;
    *write_fd = (int)second;
    return 1;
}

static rlb_error open_transport(rlb_session *session, const char *address,
                                const rlb_options *options)
{
    rlb_failure *failure = &session->failure;
    int timeout_ms = options ? options->timeout_ms : 0;
    if (strncmp(address, "fd:", 3) == 0) {
        int read_fd, write_fd;
        if (!parse_fd_address(address, &read_fd, &write_fd))
            return rlb_fail(failure, RLB_ERR_USAGE, 1,
                            "malformed rlbench address '%s'; expected fd:READ_FD,WRITE_FD",
                            address);
        return rlb_pipe_transport(read_fd, write_fd, 0, timeout_ms, &session->transport, failure);
    }
    /* CURVE whenever keys are given, as the reference client: a tcp server always asks for
     * them, an ipc server may (SPEC.md 2.3). */
    if (strncmp(address, "ipc://", 6) == 0 || strncmp(address, "tcp://", 6) == 0)
        return rlb_zmq_transport(
            address, from_environment(options ? options->server_key : NULL, "RLBENCH_SERVER_KEY"),
            from_environment(options ? options->client_key : NULL, "RLBENCH_CLIENT_KEY"),
            timeout_ms, &session->transport, failure);
    return rlb_fail(failure, RLB_ERR_UNSUPPORTED, 1,
                    "unsupported rlbench address '%s'; expected fd:R,W, ipc:///PATH or "
                    "tcp://HOST:PORT",
                    address);
}

rlb_error rlb_connect(rlb_session **out, const char *address, const char *access,
                      const rlb_options *options)
{
    rlb_session *session = *out = new_session();
    if (session == NULL)
        return RLB_ERR_NOMEM;
    address = from_environment(address, "RLBENCH_ADDRESS");
    access = from_environment(access, "RLBENCH_ACCESS");
    if (address == NULL)
        return rlb_fail(&session->failure, RLB_ERR_USAGE, 1,
                        "no address given: pass one or set RLBENCH_ADDRESS");
    if (access == NULL)
        return rlb_fail(&session->failure, RLB_ERR_USAGE, 1,
                        "no access model given: pass one or set RLBENCH_ACCESS");
    if (open_transport(session, address, options) != RLB_OK)
        return session->failure.code;
    return hello(session, access, options);
}

rlb_error rlb_spawn(rlb_session **out, char *const argv[], const char *access,
                    const rlb_options *options)
{
    rlb_session *session = *out = new_session();
    if (session == NULL)
        return RLB_ERR_NOMEM;
    access = from_environment(access, "RLBENCH_ACCESS");
    if (argv == NULL || argv[0] == NULL || access == NULL)
        return rlb_fail(&session->failure, RLB_ERR_USAGE, 1,
                        "rlb_spawn needs a command and an access model");
    if (rlb_spawn_transport(argv, options ? options->timeout_ms : 0, &session->transport,
                            &session->failure)
        != RLB_OK)
        return session->failure.code;
    return hello(session, access, options);
}

rlb_error rlb_close(rlb_session *session)
{
    if (session == NULL)
        return RLB_OK;
    rlb_error status = RLB_OK;
    msgpack_packer packer;
    const msgpack_object *reply;
    if (session->transport != NULL && begin_call(session, &packer) == RLB_OK)
        status = exchange(session, rlb_pack_bare(&packer, "close", ++session->last_id), "close",
                          "close_reply", NULL, &reply);
    shut(session);
    release_reply(session);
    msgpack_unpacked_destroy(&session->reply);
    pool_free(&session->reply_pool);
    pool_free(&session->welcome_pool);
    msgpack_sbuffer_destroy(&session->request);
    msgpack_sbuffer_destroy(&session->record_json);
    free(session);
    return status;
}

/* ---- calls ---- */

rlb_error rlb_ping(rlb_session *session)
{
    msgpack_packer packer;
    const msgpack_object *reply;
    rlb_error status = begin_call(session, &packer);
    if (status != RLB_OK)
        return status;
    return exchange(session, rlb_pack_bare(&packer, "ping", ++session->last_id), "ping", "pong",
                    NULL, &reply);
}

rlb_error rlb_tables(rlb_session *session, rlb_explicit_tables *tables)
{
    msgpack_packer packer;
    const msgpack_object *reply, *transition, *observation, *start;
    pool *memory = &session->reply_pool;
    rlb_error status = begin_call(session, &packer);
    if (status != RLB_OK)
        return status;
    if (exchange(session, rlb_pack_bare(&packer, "tables", ++session->last_id), "tables",
                 "tables_reply", NULL, &reply)
        != RLB_OK)
        return session->failure.code;
    if (field_int(session, reply, "num_states", &tables->num_states) != RLB_OK
        || field_int(session, reply, "num_actions", &tables->num_actions) != RLB_OK
        || field_int(session, reply, "num_observations", &tables->num_observations) != RLB_OK
        || field_map(session, reply, "transition", &transition) != RLB_OK
        || field_array(session, transition, "state", memory, &tables->transition.state) != RLB_OK
        || field_array(session, transition, "action", memory, &tables->transition.action) != RLB_OK
        || field_array(session, transition, "next_state", memory, &tables->transition.next_state)
               != RLB_OK
        || field_array(session, transition, "probability", memory, &tables->transition.probability)
               != RLB_OK
        || field_map(session, reply, "observation", &observation) != RLB_OK
        || field_array(session, observation, "state", memory, &tables->observation.state) != RLB_OK
        || field_array(session, observation, "observation", memory,
                       &tables->observation.observation)
               != RLB_OK
        || field_array(session, observation, "probability", memory,
                       &tables->observation.probability)
               != RLB_OK
        || field_array(session, reply, "reward", memory, &tables->reward) != RLB_OK
        || field_map(session, reply, "start", &start) != RLB_OK
        || field_array(session, start, "state", memory, &tables->start.state) != RLB_OK
        || field_array(session, start, "probability", memory, &tables->start.probability) != RLB_OK
        || field_array(session, reply, "terminal", memory, &tables->terminal) != RLB_OK)
        return failed(session);
    return RLB_OK;
}

static rlb_error field_list(rlb_session *session, const msgpack_object *map, const char *key,
                            const msgpack_object_array **out)
{
    const msgpack_object *value = rlb_map_get(map, key);
    if (value == NULL || value->type != MSGPACK_OBJECT_ARRAY)
        return bad_field(session, key, "a list");
    *out = &value->via.array;
    return RLB_OK;
}

/* A list of factor maps, into an array of rlb_factor in the reply pool. */
static rlb_error field_factors(rlb_session *session, const msgpack_object *map, const char *key,
                               const rlb_factor **factors, size_t *count)
{
    const msgpack_object_array *list = NULL;
    pool *memory = &session->reply_pool;
    if (field_list(session, map, key, &list) != RLB_OK)
        return session->failure.code;
    rlb_factor *out = pool_alloc(memory, list->size * sizeof *out);
    if (out == NULL)
        return rlb_fail(&session->failure, RLB_ERR_NOMEM, 0, "out of memory");
    for (uint32_t i = 0; i < list->size; i++) {
        const msgpack_object *factor = &list->ptr[i];
        if (factor->type != MSGPACK_OBJECT_MAP)
            return bad_field(session, key, "a list of factor maps");
        if (field_array(session, factor, "state_parents", memory, &out[i].state_parents) != RLB_OK
            || field_array(session, factor, "action_parents", memory, &out[i].action_parents)
                   != RLB_OK
            || field_array(session, factor, "table", memory, &out[i].table) != RLB_OK)
            return session->failure.code;
    }
    *factors = out;
    *count = list->size;
    return RLB_OK;
}

rlb_error rlb_factored(rlb_session *session, rlb_factored_tables *factored)
{
    msgpack_packer packer;
    const msgpack_object *reply;
    const msgpack_object_array *start = NULL;
    pool *memory = &session->reply_pool;
    rlb_error status = begin_call(session, &packer);
    if (status != RLB_OK)
        return status;
    if (exchange(session, rlb_pack_bare(&packer, "factored", ++session->last_id), "factored",
                 "factored_reply", NULL, &reply)
        != RLB_OK)
        return session->failure.code;
    if (field_array(session, reply, "state_values", memory, &factored->state_values) != RLB_OK
        || field_array(session, reply, "action_values", memory, &factored->action_values) != RLB_OK
        || field_factors(session, reply, "transition", &factored->transition,
                         &factored->transition_count)
               != RLB_OK
        || field_factors(session, reply, "reward", &factored->reward, &factored->reward_count)
               != RLB_OK
        || field_list(session, reply, "start", &start) != RLB_OK)
        return failed(session);
    rlb_array *marginals = pool_alloc(memory, start->size * sizeof *marginals);
    if (marginals == NULL) {
        rlb_fail(&session->failure, RLB_ERR_NOMEM, 0, "out of memory");
        return failed(session);
    }
    for (uint32_t i = 0; i < start->size; i++)
        if (array_value(session, &start->ptr[i], "start", memory, &marginals[i]) != RLB_OK)
            return failed(session);
    factored->start = marginals;
    factored->start_count = start->size;
    return RLB_OK;
}

rlb_error rlb_start(rlb_session *session, const uint64_t *seeds, size_t count, rlb_array *states,
                    rlb_array *observations)
{
    msgpack_packer packer;
    const msgpack_object *reply;
    rlb_error status = begin_call(session, &packer);
    if (status != RLB_OK)
        return status;
    if (exchange(session, rlb_pack_start(&packer, ++session->last_id, seeds, count), "start",
                 "start_reply", NULL, &reply)
        != RLB_OK)
        return session->failure.code;
    if (field_batch(session, reply, "states", (int64_t)count, states) != RLB_OK
        || field_batch(session, reply, "observations", (int64_t)count, observations) != RLB_OK)
        return failed(session);
    return RLB_OK;
}

static rlb_error check_batch(rlb_session *session, const rlb_array *batch, const char *name)
{
    if (batch == NULL || batch->ndim < 1 || batch->ndim > RLB_MAX_NDIM
        || rlb_dtype_size(batch->dtype) == 0 || (batch->data == NULL && rlb_array_count(batch)))
        return rlb_fail(&session->failure, RLB_ERR_USAGE, 0,
                        "%s must be a batch: an array with at least one axis and a known dtype",
                        name);
    return RLB_OK;
}

rlb_error rlb_sample(rlb_session *session, const rlb_array *states, const rlb_array *actions,
                     const uint64_t *seeds, rlb_transitions *out)
{
    msgpack_packer packer;
    const msgpack_object *reply;
    rlb_error status = begin_call(session, &packer);
    if (status != RLB_OK)
        return status;
    if (check_batch(session, states, "states") != RLB_OK
        || check_batch(session, actions, "actions") != RLB_OK)
        return failed(session);
    int64_t n = states->shape[0];
    if (session->has_welcome && session->welcome.state_space == NULL) {
        rlb_fail(&session->failure, RLB_ERR_ACCESS_DENIED, 0,
                 "states are hidden under the %s access model", session->welcome.access);
        return failed(session);
    }
    if (actions->shape[0] != states->shape[0]) {
        rlb_fail(&session->failure, RLB_ERR_USAGE, 0, "states and actions differ in length");
        return failed(session);
    }
    if (exchange(session, rlb_pack_sample(&packer, ++session->last_id, states, actions, seeds),
                 "sample", "sample_reply", NULL, &reply)
        != RLB_OK)
        return session->failure.code;
    if (field_batch(session, reply, "states", n, &out->states) != RLB_OK
        || field_batch(session, reply, "observations", n, &out->observations) != RLB_OK
        || field_batch(session, reply, "rewards", n, &out->rewards) != RLB_OK
        || field_batch(session, reply, "terminal", n, &out->terminal) != RLB_OK)
        return failed(session);
    return RLB_OK;
}

rlb_error rlb_reset(rlb_session *session, const int64_t *instances, size_t count,
                    rlb_array *instances_out, rlb_array *observations)
{
    msgpack_packer packer;
    const msgpack_object *reply;
    rlb_array reset_ids;
    rlb_error status = begin_call(session, &packer);
    if (status != RLB_OK)
        return status;
    if (exchange(session, rlb_pack_reset(&packer, ++session->last_id, instances, count), "reset",
                 "reset_reply", NULL, &reply)
        != RLB_OK)
        return session->failure.code;
    int64_t n = instances ? (int64_t)count : -1;
    if (field_batch(session, reply, "instances", n, &reset_ids) != RLB_OK
        || field_batch(session, reply, "observations", reset_ids.shape[0], observations) != RLB_OK)
        return failed(session);
    if (instances_out != NULL)
        *instances_out = reset_ids;
    return RLB_OK;
}

rlb_error rlb_step(rlb_session *session, const rlb_array *actions, rlb_steps *out)
{
    msgpack_packer packer;
    const msgpack_object *reply;
    rlb_error status = begin_call(session, &packer);
    if (status != RLB_OK)
        return status;
    if (check_batch(session, actions, "actions") != RLB_OK)
        return failed(session);
    if (exchange(session, rlb_pack_actions(&packer, "step", ++session->last_id, actions), "step",
                 "step_reply", NULL, &reply)
        != RLB_OK)
        return session->failure.code;
    int64_t n = actions->shape[0];
    if (field_batch(session, reply, "observations", n, &out->observations) != RLB_OK
        || field_batch(session, reply, "rewards", n, &out->rewards) != RLB_OK
        || field_batch(session, reply, "terminated", n, &out->terminated) != RLB_OK
        || field_batch(session, reply, "truncated", n, &out->truncated) != RLB_OK)
        return failed(session);
    return RLB_OK;
}

/* ---- evaluation ---- */

static rlb_error read_result(rlb_session *session, const msgpack_object *reply, rlb_result *result)
{
    const msgpack_object *record, *ci95;
    if (field_map(session, reply, "record", &record) != RLB_OK
        || field_double(session, record, "score", &result->score) != RLB_OK
        || field_int(session, record, "episodes", &result->episodes) != RLB_OK
        || field_int(session, record, "samples_used", &result->samples_used) != RLB_OK
        || field_int(session, record, "budget", &result->budget) != RLB_OK)
        return failed(session);
    ci95 = rlb_map_get(record, "ci95");
    result->has_ci95 = ci95 != NULL && ci95->type != MSGPACK_OBJECT_NIL;
    if (result->has_ci95 && field_pair(session, record, "ci95", result->ci95) != RLB_OK)
        return failed(session);
    msgpack_sbuffer_clear(&session->record_json);
    if (rlb_object_to_json(record, &session->record_json) != 0
        || msgpack_sbuffer_write(&session->record_json, "", 1) != 0) {
        rlb_fail(&session->failure, RLB_ERR_NOMEM, 0, "out of memory writing the record");
        return failed(session);
    }
    result->record_json = session->record_json.data;
    return RLB_OK;
}

/* One observe handed to the policy. Its arrays live in their own pool, so the policy may make
 * calls (which release the session's reply) while it looks at them. */
static rlb_error answer_observe(rlb_session *session, const msgpack_object *observe,
                                rlb_policy policy, void *user, pool *observe_pool,
                                rlb_array *actions)
{
    rlb_array episodes, observations;
    int64_t step;
    const rlb_space *space = &session->welcome.action_space;
    if (field_batch(session, observe, "episodes", -1, &episodes) != RLB_OK
        || field_batch(session, observe, "observations", episodes.shape[0], &observations) != RLB_OK
        || field_int(session, observe, "step", &step) != RLB_OK)
        return failed(session);
    if (episodes.dtype != RLB_INT64 || episodes.ndim != 1)
        return bad_field(session, "episodes", "a 1-d int64 ndarray");
    /* The arrays move from the session's reply pool to the observe's own. */
    pool swap = *observe_pool;
    *observe_pool = session->reply_pool;
    session->reply_pool = swap;
    size_t n = episodes.shape[0];
    size_t item_size = rlb_dtype_size(space->dtype);
    actions->dtype = space->dtype;
    actions->ndim = 1 + space->ndim;
    actions->shape[0] = (uint32_t)n;
    memcpy(actions->shape + 1, space->shape, sizeof(uint32_t) * space->ndim);
    actions->data = pool_alloc(observe_pool, n * space->size * item_size);
    if (actions->data == NULL)
        return rlb_fail(&session->failure, RLB_ERR_NOMEM, 0, "out of memory for actions");
    memset(actions->data, 0, n * space->size * item_size);
    int refusal = policy(user, &observations, episodes.data, n, step, actions);
    if (refusal != 0)
        return rlb_fail(&session->failure, RLB_ERR_POLICY, 0, "the policy returned %d", refusal);
    return RLB_OK;
}

static rlb_error evaluate(rlb_session *session, int checkpoint, rlb_policy policy, void *user,
                          rlb_result *result)
{
    msgpack_packer packer;
    const msgpack_object *reply;
    rlb_error status = begin_call(session, &packer);
    if (status != RLB_OK)
        return status;
    if (exchange(session, rlb_pack_evaluate(&packer, ++session->last_id, checkpoint), "evaluate",
                 "observe", "result", &reply)
        != RLB_OK)
        return session->failure.code;
    pool observe_pool = {0};
    /* Episodes run in lockstep, so at most horizon + 1 observes come before the result. */
    for (int64_t round = 0; rlb_is_str(rlb_map_get(reply, "type"), "observe"); round++) {
        rlb_array actions;
        if (round > session->welcome.horizon) {
            rlb_fail(&session->failure, RLB_ERR_BAD_REPLY, 0,
                     "more observes than the horizon allows");
            break;
        }
        if (policy == NULL) {
            rlb_fail(&session->failure, RLB_ERR_USAGE, 0, "the evaluation needs a policy");
            break;
        }
        if (answer_observe(session, reply, policy, user, &observe_pool, &actions) != RLB_OK
            || begin_call(session, &packer) != RLB_OK
            || check_batch(session, &actions, "actions") != RLB_OK)
            break;
        status = exchange(session, rlb_pack_actions(&packer, "act", ++session->last_id, &actions),
                          "act", "observe", "result", &reply);
        pool_clear(&observe_pool);
        if (status != RLB_OK)
            break;
    }
    pool_free(&observe_pool);
    if (session->failure.code != RLB_OK)
        return failed(session);
    return read_result(session, reply, result);
}

rlb_error rlb_evaluate(rlb_session *session, rlb_policy policy, void *user, rlb_result *result)
{
    return evaluate(session, 0, policy, user, result);
}

rlb_error rlb_checkpoint(rlb_session *session, rlb_policy policy, void *user, rlb_result *result)
{
    return evaluate(session, 1, policy, user, result);
}
