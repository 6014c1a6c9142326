/* rlbench.h: the C client of the rlbench protocol, version 1 (protocol/SPEC.md).
 *
 * Every function that can fail returns an rlb_error (RLB_OK == 0). After a failure the
 * session keeps a detail message (rlb_last_error_message) and whether the session is over
 * (rlb_last_error_fatal).
 *
 * Ownership, in one rule: everything a call hands back (arrays, strings, records) belongs to
 * the session and stays valid until the next call on that session, except the welcome
 * (rlb_welcome_info) and its spaces, valid until rlb_close. The caller owns what it passes
 * in; the library never keeps a pointer to it after the call returns.
 *
 * One session is one conversation; a session must not be used by two threads at once.
 */
#ifndef RLBENCH_H
#define RLBENCH_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* librlbench.so exports these and nothing else. */
#define RLB_API __attribute__((visibility("default")))

/* ---- errors ------------------------------------------------------------------------- */

typedef enum rlb_error {
    RLB_OK = 0,
    /* The codes of SPEC.md section 8, as the server sends them (unauthorized: client-side). */
    RLB_ERR_MALFORMED_MESSAGE,
    RLB_ERR_FRAME_TOO_LARGE,
    RLB_ERR_UNKNOWN_MESSAGE,
    RLB_ERR_INVALID_ARGUMENT,
    RLB_ERR_OUT_OF_RANGE,
    RLB_ERR_PROTOCOL_MISMATCH,
    RLB_ERR_ACCESS_UNAVAILABLE,
    RLB_ERR_ACCESS_DENIED,
    RLB_ERR_BUDGET_EXHAUSTED,
    RLB_ERR_OUT_OF_SEQUENCE,
    RLB_ERR_LIMIT_EXCEEDED,
    RLB_ERR_INTERNAL_ERROR,
    RLB_ERR_SERVER_CLOSING,
    RLB_ERR_UNAUTHORIZED,
    /* An error reply whose code this library does not know (rlb_last_error_code names it). */
    RLB_ERR_UNKNOWN_CODE,
    /* Client-side failures. */
    RLB_ERR_CLOSED,    /* the peer closed the connection or vanished; or the session is closed */
    RLB_ERR_TRUNCATED, /* the stream ended inside a frame */
    RLB_ERR_TIMEOUT,   /* no reply within the deadline; the session is given up */
    RLB_ERR_NOMEM,
    RLB_ERR_SYSTEM,      /* a system call failed (errno is in the message) */
    RLB_ERR_BAD_REPLY,   /* a valid message, but not the reply the request asks for */
    RLB_ERR_UNSUPPORTED, /* an address form or space kind this library does not handle */
    RLB_ERR_USAGE,       /* the caller passed something unusable (NULL, wrong shape, ...) */
    RLB_ERR_POLICY       /* the evaluation policy returned non-zero */
} rlb_error;

/* A static, human-readable description of the code. */
RLB_API const char *rlb_strerror(rlb_error error);
/* The code as a short name: the SPEC.md wire code ("access_denied") for the codes of
 * section 8, else a client-side name ("closed", "timeout", ...). Static. */
RLB_API const char *rlb_error_name(rlb_error error);

/* ---- arrays -------------------------------------------------------------------------- */

/* The dtype codes of SPEC.md 3.2. */
typedef enum rlb_dtype {
    RLB_BOOL = 1,
    RLB_INT8,
    RLB_UINT8,
    RLB_INT16,
    RLB_UINT16,
    RLB_INT32,
    RLB_UINT32,
    RLB_INT64,
    RLB_UINT64,
    RLB_FLOAT32,
    RLB_FLOAT64
} rlb_dtype;

#define RLB_MAX_NDIM 32

/* A C-order array of native (little-endian) elements. In arrays the library hands back,
 * data is suitably aligned for dtype. */
typedef struct rlb_array {
    rlb_dtype dtype;
    uint32_t ndim;
    uint32_t shape[RLB_MAX_NDIM];
    void *data;
} rlb_array;

RLB_API size_t rlb_dtype_size(rlb_dtype dtype); /* bytes per element; 0 for an unknown code */
RLB_API size_t rlb_array_count(const rlb_array *array); /* product of the shape (1 for ndim 0) */
/* Element i (flat, C order) converted to double / int64 (bool gives 0 or 1). */
RLB_API double rlb_array_f64(const rlb_array *array, size_t i);
RLB_API int64_t rlb_array_i64(const rlb_array *array, size_t i);

/* ---- spaces (SPEC.md 4) --------------------------------------------------------------- */

typedef enum rlb_space_kind {
    RLB_SPACE_DISCRETE = 1,
    RLB_SPACE_BOX,
    RLB_SPACE_MULTI_DISCRETE,
    RLB_SPACE_MULTI_BINARY
} rlb_space_kind;

typedef struct rlb_space {
    rlb_space_kind kind;
    rlb_dtype dtype; /* dtype of a batch on the wire */
    uint32_t ndim;   /* of one value (0 for discrete) */
    uint32_t shape[RLB_MAX_NDIM];
    size_t size;            /* elements of one value: product of shape */
    int64_t n, start;       /* discrete: n and start; multi_binary: n */
    rlb_array low, high;    /* box bounds */
    rlb_array nvec, starts; /* multi_discrete; starts are zeros when the server omits them */
} rlb_space;

/* ---- sessions ------------------------------------------------------------------------- */

typedef struct rlb_session rlb_session;

typedef struct rlb_options {
    int64_t instances;       /* 0: 1 */
    int timeout_ms;          /* deadline of each reply; 0: none */
    const char *server_key;  /* CURVE: server public key, Z85; NULL: $RLBENCH_SERVER_KEY */
    const char *client_key;  /* CURVE: client secret key, Z85; NULL: $RLBENCH_CLIENT_KEY */
    const char *client_name; /* hello.client; NULL: "rlbench-c/1" */
} rlb_options;

/* Opens a session (sends hello, parses the welcome). address: "fd:R,W", "ipc:///PATH" or
 * "tcp://HOST:PORT", NULL for $RLBENCH_ADDRESS; access NULL for $RLBENCH_ACCESS; options
 * may be NULL. *session is set even on failure (NULL only for RLB_ERR_NOMEM), so the
 * message can be read; the caller always rlb_close()s it. An fd: session owns the two
 * descriptors and closes them. */
RLB_API rlb_error rlb_connect(rlb_session **session, const char *address, const char *access,
                              const rlb_options *options);
/* Like rlb_connect, for a server started here: argv (NULL-terminated, argv[0] looked up in
 * PATH) runs with its stdin/stdout as the pipes. rlb_close waits for it (10 s, then kills). */
RLB_API rlb_error rlb_spawn(rlb_session **session, char *const argv[], const char *access,
                            const rlb_options *options);
/* Sends close if the session is open (and waits for close_reply, within the deadline if one
 * was set), releases everything, frees the handle (NULL is fine). Returns the outcome of the
 * close exchange; the handle is gone either way. */
RLB_API rlb_error rlb_close(rlb_session *session);

/* What the welcome said. Strings and spaces are owned by the session until rlb_close. */
typedef struct rlb_welcome {
    int64_t protocol;
    const char *session_id;
    const char *problem; /* name, "<id>-v<version>" */
    const char *problem_id;
    int64_t problem_version;
    const char *access;
    const char *explicit_form; /* "tables" or "factored" at explicit, else NULL */
    int64_t budget, evaluation_episodes, instances, horizon;
    double discount, reward_range[2];
    int64_t max_frame, max_batch, max_instances;
    int64_t max_reply; /* largest reply the server sends, bytes; 0 where it does not say */
    /* Checkpoint evaluations (SPEC.md 7.7): at most max_checkpoints of checkpoint_episodes
     * episodes each; 0 where the server does not say. */
    int64_t max_checkpoints, checkpoint_episodes;
    rlb_space observation_space, action_space;
    const rlb_space *state_space;          /* NULL below generative */
    const rlb_array *initial_observations; /* trace only, else NULL */
} rlb_welcome;

/* NULL until a welcome has arrived. */
RLB_API const rlb_welcome *rlb_welcome_info(const rlb_session *session);

/* The last failure on this session (RLB_OK after a success). These accept the NULL session
 * that an out-of-memory rlb_connect leaves (it reads as RLB_ERR_NOMEM, fatal, closed); the
 * calls below return RLB_ERR_USAGE for it. */
RLB_API rlb_error rlb_last_error(const rlb_session *session);
RLB_API const char *rlb_last_error_message(const rlb_session *session); /* "" if none */
RLB_API int rlb_last_error_fatal(const rlb_session *session);           /* 1: the session is over */
/* The wire code of the last error reply ("budget_exhausted"), "" if it was client-side. */
RLB_API const char *rlb_last_error_code(const rlb_session *session);
RLB_API int rlb_is_closed(const rlb_session *session);

/* ---- calls (SPEC.md 7) -------------------------------------------------------------------
 * Output structs are filled with arrays owned by the session, valid until the next call. */

RLB_API rlb_error rlb_ping(rlb_session *session);

typedef struct rlb_tables {
    int64_t num_states, num_actions, num_observations;
    struct {
        rlb_array state, action, next_state, probability;
    } transition;
    struct {
        rlb_array state, observation, probability;
    } observation;
    rlb_array reward; /* float64 (S, A) */
    struct {
        rlb_array state, probability;
    } start;
    rlb_array terminal; /* bool (S,) */
} rlb_explicit_tables;

/* Explicit model. The optional uncertainty set is not read. */
RLB_API rlb_error rlb_tables(rlb_session *session, rlb_explicit_tables *tables);

/* One factor of a dynamic Bayesian network (SPEC.md 7.2b). */
typedef struct rlb_factor {
    rlb_array state_parents, action_parents; /* int64 indices of the variables it reads */
    rlb_array table; /* float64, one axis per parent (a transition factor: one more, last) */
} rlb_factor;

typedef struct rlb_factored_tables {
    rlb_array state_values, action_values; /* int64: values of each state / action variable */
    size_t transition_count, reward_count, start_count;
    const rlb_factor *transition; /* one per state variable */
    const rlb_factor *reward;     /* the reward is the sum of these */
    const rlb_array *start;       /* one float64 marginal per state variable */
} rlb_factored_tables;

/* Explicit model of a factored problem (welcome explicit_form "factored"). */
RLB_API rlb_error rlb_factored(rlb_session *session, rlb_factored_tables *factored);

/* seeds != NULL: count seeded draws, one per seed (seeded-generative); seeds == NULL:
 * count draws with the server's randomness (generative). */
RLB_API rlb_error rlb_start(rlb_session *session, const uint64_t *seeds, size_t count,
                            rlb_array *states, rlb_array *observations);

typedef struct rlb_transitions {
    rlb_array states, observations, rewards, terminal;
} rlb_transitions;

/* N = states->shape[0] transitions from (states[i], actions[i]); seeds NULL for unseeded,
 * else N seeds. Batches may have any dtype the spec allows (SPEC.md 4). */
RLB_API rlb_error rlb_sample(rlb_session *session, const rlb_array *states,
                             const rlb_array *actions, const uint64_t *seeds, rlb_transitions *out);

/* Resets the listed instances (instances NULL: all; count 0 with a non-NULL list: none).
 * instances_out (may be NULL) gets the int64 ids reset, observations one per instance. */
RLB_API rlb_error rlb_reset(rlb_session *session, const int64_t *instances, size_t count,
                            rlb_array *instances_out, rlb_array *observations);

typedef struct rlb_steps {
    rlb_array observations, rewards, terminated, truncated;
} rlb_steps;

/* One action per instance, in instance order. */
RLB_API rlb_error rlb_step(rlb_session *session, const rlb_array *actions, rlb_steps *out);

/* An evaluation policy. It gets the observations of the n running episodes (ids ascending)
 * at time step `step`, and writes n actions into actions_out, which arrives allocated with
 * the action space's dtype and shape (n, *action shape). It may instead point
 * actions_out->data (and dtype) at its own buffer, which must stay valid until it is next
 * called or rlb_evaluate returns. The observations stay valid during the call even if the
 * policy calls rlb_sample/rlb_start (a planner). Return 0 to go on; non-zero stops
 * rlb_evaluate with RLB_ERR_POLICY (the server's evaluation stays pending). */
typedef int (*rlb_policy)(void *user, const rlb_array *observations, const int64_t *episodes,
                          size_t n, int64_t step, rlb_array *actions_out);

typedef struct rlb_result {
    double score;
    int has_ci95; /* 0 when the record's ci95 is nil (one episode) */
    double ci95[2];
    int64_t episodes, samples_used, budget;
    const char *record_json; /* the whole record as JSON (ndarrays as flat lists,
                                non-finite floats as "inf"/"-inf"/"nan") */
} rlb_result;

/* Runs the evaluation to its result record (under trace the policy is never called). */
RLB_API rlb_error rlb_evaluate(rlb_session *session, rlb_policy policy, void *user,
                               rlb_result *result);
/* A checkpoint (SPEC.md 7.7): the policy is scored on the welcome's checkpoint_episodes
 * episodes of seeds of their own, and the session goes on. It is paid for like reset and
 * step: one sample per episode started and per step taken (result->samples_used is the
 * session's total after it), and it needs checkpoint_episodes * (horizon + 1) samples left to
 * begin (RLB_ERR_BUDGET_EXHAUSTED otherwise). result holds the checkpoint record (record_json
 * has "status": "checkpoint"). Not under trace. */
RLB_API rlb_error rlb_checkpoint(rlb_session *session, rlb_policy policy, void *user,
                                 rlb_result *result);

#ifdef __cplusplus
}
#endif

#endif
