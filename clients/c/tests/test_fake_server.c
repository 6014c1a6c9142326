/* test_fake_server: the library against a scripted server, over real pipes.
 *
 * The replies of protocol/vectors/messages.json are written into the client's read pipe
 * before each call, and every request the client sends is compared byte for byte with the
 * request vector it must equal. Then bad server input: garbage, truncated and oversized
 * frames, unexpected and error replies, a vanished peer, a silent one, a spawned command
 * that does not exist or only echoes, and random bytes; each must give an error code, never a
 * crash (valgrind checks the memory). */
#define _GNU_SOURCE
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "internal.h"
#include "check.h"

static json *messages;
static int to_client[2], from_client[2]; /* [1] of to_client and [0] of from_client are ours */

static void write_bytes(const void *bytes, size_t size)
{
    if (write(to_client[1], bytes, size) != (ssize_t)size) {
        perror("write");
        exit(2);
    }
}

static void serve_body(const void *body, size_t size)
{
    rlb_failure failure;
    if (rlb_frame_write(to_client[1], body, size, &failure) != RLB_OK) {
        fprintf(stderr, "serve: %s\n", failure.message);
        exit(2);
    }
}

/* Queues the reply vector `name` for the client. */
static void serve(const char *name)
{
    size_t size;
    unsigned char *body = hex_bytes(vector_hex(messages, name), &size);
    serve_body(body, size);
    free(body);
}

/* The next request the client sent equals the request vector `name`. */
static int sent(const char *name)
{
    const char *hex = vector_hex(messages, name);
    char *body = NULL;
    size_t size;
    rlb_failure failure;
    if (rlb_frame_read(from_client[0], RLB_MAX_FRAME, 1000, &body, &size, &failure) != RLB_OK)
        return 0;
    size_t expected_size;
    unsigned char *expected = hex_bytes(hex, &expected_size);
    int same = size == expected_size && memcmp(body, expected, size) == 0;
    free(expected);
    free(body);
    return same;
}

/* Reads and drops the next request (one whose bytes no vector holds). */
static int drained(void)
{
    char *body = NULL;
    size_t size;
    rlb_failure failure;
    rlb_error status = rlb_frame_read(from_client[0], RLB_MAX_FRAME, 1000, &body, &size, &failure);
    free(body);
    return status == RLB_OK;
}

/* Our ends of two fresh pipes, and the address of the client's ends. */
static void new_pipes(char *address, size_t size)
{
    if (pipe(to_client) != 0 || pipe(from_client) != 0) {
        perror("pipe");
        exit(2);
    }
    snprintf(address, size, "fd:%d,%d", to_client[0], from_client[1]);
}

static void close_ours(void)
{
    close(to_client[1]);
    close(from_client[0]);
}

/* rlb_close waits for close_reply if the session is open, so queue one first. */
static void finish(rlb_session *session)
{
    if (!rlb_is_closed(session))
        serve("close_reply");
    CHECK(rlb_close(session) == RLB_OK);
    close_ours();
}

/* A session opened on the welcome vector `welcome`; hello is drained. */
static rlb_session *open_session(const char *welcome, const rlb_options *options, rlb_error *status)
{
    char address[64];
    rlb_session *session;
    new_pipes(address, sizeof address);
    serve(welcome);
    *status = rlb_connect(&session, address, "explicit", options);
    char *hello = NULL;
    size_t size;
    rlb_failure failure;
    if (rlb_frame_read(from_client[0], RLB_MAX_FRAME, 1000, &hello, &size, &failure) == RLB_OK)
        free(hello);
    return session;
}

/* A session replayed from the vectors: it sends the request vector `hello` and gets the reply
 * vector `welcome`. */
static rlb_session *replayed_session(const char *welcome, const char *access,
                                     const rlb_options *options, const char *hello)
{
    char address[64];
    rlb_session *session;
    new_pipes(address, sizeof address);
    serve(welcome);
    rlb_error status = rlb_connect(&session, address, access, options);
    CHECK(status == RLB_OK && sent(hello));
    return session;
}

/* ---- whole sessions replayed from the vectors ---- */

static int scripted_policy(void *user, const rlb_array *observations, const int64_t *episodes,
                           size_t n, int64_t step, rlb_array *actions)
{
    static const int64_t SCRIPT[2][4] = {{1, 0, 1, 1}, {0, 0, 0, 0}};
    int *calls = user;
    if (n != 4 || step != *calls || episodes[3] != 3 || actions->dtype != RLB_INT64
        || observations->dtype != RLB_INT64 || *calls > 1)
        return 1;
    memcpy(actions->data, SCRIPT[(*calls)++], sizeof SCRIPT[0]);
    return 0;
}

static void discrete_session(void)
{
    rlb_options options = {.client_name = "rlbench-python/1"};
    rlb_session *session = replayed_session("welcome_discrete", "explicit", &options, "hello");
    const rlb_welcome *welcome = rlb_welcome_info(session);
    CHECK(welcome != NULL && strcmp(welcome->problem, "kakade-two-state-v1") == 0);
    CHECK(welcome && welcome->action_space.kind == RLB_SPACE_DISCRETE
          && welcome->action_space.n == 2);
    CHECK(welcome && welcome->state_space != NULL && strcmp(welcome->explicit_form, "tables") == 0);
    CHECK(welcome && welcome->max_frame == 67108864 && welcome->max_reply == 67108864
          && welcome->max_checkpoints == 20 && welcome->checkpoint_episodes == 10);

    serve("pong");
    CHECK(rlb_ping(session) == RLB_OK && sent("ping"));

    rlb_explicit_tables tables;
    serve("tables_reply");
    CHECK(rlb_tables(session, &tables) == RLB_OK && sent("tables"));
    CHECK(tables.num_states == 2 && tables.reward.ndim == 2 && tables.reward.dtype == RLB_FLOAT64);
    CHECK(tables.transition.state.shape[0] == 4 && tables.terminal.dtype == RLB_BOOL);

    uint64_t seeds[] = {7, UINT64_MAX};
    rlb_array states, observations;
    serve("start_reply_discrete");
    CHECK(rlb_start(session, seeds, 2, &states, &observations) == RLB_OK && sent("start_seeds"));
    CHECK(states.dtype == RLB_INT64 && states.shape[0] == 2);

    int64_t from[] = {0, 1, 1}, actions[] = {1, 0, 1};
    uint64_t sample_seeds[] = {1, 2, 3};
    rlb_array state_batch = {.dtype = RLB_INT64, .ndim = 1, .shape = {3}, .data = from};
    rlb_array action_batch = {.dtype = RLB_INT64, .ndim = 1, .shape = {3}, .data = actions};
    rlb_transitions transitions;
    serve("sample_reply_discrete");
    CHECK(rlb_sample(session, &state_batch, &action_batch, sample_seeds, &transitions) == RLB_OK
          && sent("sample_seeded"));
    CHECK(rlb_array_i64(&transitions.states, 2) == 0 && transitions.rewards.dtype == RLB_FLOAT64);

    rlb_array instances;
    serve("reset_reply_discrete");
    CHECK(rlb_reset(session, NULL, 0, &instances, &observations) == RLB_OK && sent("reset"));

    int64_t one[] = {1};
    rlb_array step_actions = {.dtype = RLB_INT64, .ndim = 1, .shape = {1}, .data = one};
    rlb_steps steps;
    serve("step_reply_discrete");
    CHECK(rlb_step(session, &step_actions, &steps) == RLB_OK && sent("step"));
    CHECK(steps.terminated.dtype == RLB_BOOL && rlb_array_i64(&steps.observations, 0) == 1);

    int calls = 0;
    rlb_result result;
    serve("observe");
    serve("observe_after_act");
    serve("result");
    CHECK(rlb_evaluate(session, scripted_policy, &calls, &result) == RLB_OK && calls == 2);
    CHECK(sent("evaluate") && sent("act") && sent("act_last"));
    CHECK(result.episodes == 4 && result.samples_used == 7 && result.has_ci95
          && result.score == 15.999535175519473 && result.ci95[1] == 22.364216460522506);
    CHECK(strstr(result.record_json, "\"criterion\":\"discounted_return\"") != NULL);

    serve("close_reply");
    CHECK(rlb_close(session) == RLB_OK && sent("close"));
    close_ours();
}

static void box_session(void)
{
    rlb_options options = {.instances = 3, .client_name = "rlbench-python/1"};
    rlb_session *session =
        replayed_session("welcome_box", "generative", &options, "hello_generative");
    const rlb_welcome *welcome = rlb_welcome_info(session);
    CHECK(welcome && welcome->observation_space.kind == RLB_SPACE_BOX
          && welcome->observation_space.size == 2
          && rlb_array_f64(&welcome->observation_space.low, 0) == -1.2);

    rlb_array states, observations;
    serve("start_reply_box");
    CHECK(rlb_start(session, NULL, 2, &states, &observations) == RLB_OK && sent("start_count"));
    CHECK(states.ndim == 2 && states.shape[1] == 2
          && ((double *)states.data)[0] == -0.4645606286049796);

    double from[] = {-0.5, 0.0, 0.45, 0.05};
    int64_t actions[] = {2, 2};
    rlb_array state_batch = {.dtype = RLB_FLOAT64, .ndim = 2, .shape = {2, 2}, .data = from};
    rlb_array action_batch = {.dtype = RLB_INT64, .ndim = 1, .shape = {2}, .data = actions};
    rlb_transitions transitions;
    serve("sample_reply_box");
    CHECK(rlb_sample(session, &state_batch, &action_batch, NULL, &transitions) == RLB_OK
          && sent("sample"));

    int64_t which[] = {0, 2};
    rlb_array instances;
    serve("reset_reply_box");
    CHECK(rlb_reset(session, which, 2, &instances, &observations) == RLB_OK
          && sent("reset_instances"));
    CHECK(rlb_array_i64(&instances, 1) == 2 && observations.shape[0] == 2);
    finish(session);
}

static void trace_session(void)
{
    rlb_error status;
    rlb_options options = {.instances = 2};
    rlb_session *session = open_session("welcome_trace", &options, &status);
    const rlb_welcome *welcome = rlb_welcome_info(session);
    CHECK(status == RLB_OK && welcome->state_space == NULL && welcome->initial_observations != NULL
          && welcome->initial_observations->shape[0] == 2);

    int64_t actions[] = {2, 0};
    rlb_array action_batch = {.dtype = RLB_INT64, .ndim = 1, .shape = {2}, .data = actions};
    rlb_steps steps;
    serve("step_reply_box");
    CHECK(rlb_step(session, &action_batch, &steps) == RLB_OK && sent("step_trace"));

    rlb_result result;
    serve("result_trace");
    CHECK(rlb_evaluate(session, NULL, NULL, &result) == RLB_OK && sent("evaluate_trace"));
    CHECK(result.score == -1.0 && result.episodes == 2 && result.budget == 2);

    /* Plain lists where ndarrays belong are read as int64, float64 or bool arrays. */
    msgpack_sbuffer buffer;
    msgpack_packer packer;
    msgpack_sbuffer_init(&buffer);
    msgpack_packer_init(&packer, &buffer, msgpack_sbuffer_write);
    msgpack_pack_map(&packer, 5);
    msgpack_pack_str_with_body(&packer, "type", 4);
    msgpack_pack_str_with_body(&packer, "step_reply", 10);
    msgpack_pack_str_with_body(&packer, "observations", 12);
    msgpack_pack_array(&packer, 2);
    for (int row = 0; row < 2; row++) {
        msgpack_pack_array(&packer, 2);
        msgpack_pack_double(&packer, 0.5 + row);
        msgpack_pack_int64(&packer, -row);
    }
    msgpack_pack_str_with_body(&packer, "rewards", 7);
    msgpack_pack_array(&packer, 2);
    msgpack_pack_int64(&packer, -1);
    msgpack_pack_int64(&packer, 7);
    for (int flag = 0; flag < 2; flag++) {
        msgpack_pack_str_with_body(&packer, flag ? "truncated" : "terminated", flag ? 9 : 10);
        msgpack_pack_array(&packer, 2);
        msgpack_pack_false(&packer);
        msgpack_pack_true(&packer);
    }
    serve_body(buffer.data, buffer.size);
    CHECK(rlb_step(session, &action_batch, &steps) == RLB_OK);
    CHECK(steps.observations.dtype == RLB_FLOAT64 && steps.observations.ndim == 2
          && ((double *)steps.observations.data)[2] == 1.5
          && ((double *)steps.observations.data)[3] == -1);
    CHECK(steps.rewards.dtype == RLB_INT64 && rlb_array_i64(&steps.rewards, 1) == 7);
    CHECK(steps.truncated.dtype == RLB_BOOL && rlb_array_i64(&steps.truncated, 1) == 1);
    buffer.data[buffer.size - 1] = (char)0xc0; /* a nil among the flags */
    serve_body(buffer.data, buffer.size);
    CHECK(rlb_step(session, &action_batch, &steps) == RLB_ERR_BAD_REPLY && !rlb_is_closed(session));
    msgpack_sbuffer_destroy(&buffer);
    CHECK(drained() && drained());

    rlb_transitions transitions;
    CHECK(rlb_sample(session, &action_batch, &action_batch, NULL, &transitions)
          == RLB_ERR_ACCESS_DENIED);
    finish(session);
}

static void factored_session(void)
{
    rlb_options options = {.client_name = "rlbench-python/1"};
    rlb_session *session =
        replayed_session("welcome_factored_spaces", "explicit", &options, "hello");
    const rlb_welcome *welcome = rlb_welcome_info(session);
    CHECK(welcome && welcome->state_space->kind == RLB_SPACE_MULTI_DISCRETE
          && welcome->state_space->size == 2 && rlb_array_i64(&welcome->state_space->starts, 1) == 0
          && strcmp(welcome->explicit_form, "factored") == 0);

    rlb_factored_tables factored;
    serve("factored_reply");
    CHECK(rlb_factored(session, &factored) == RLB_OK && sent("factored"));
    CHECK(factored.transition_count == 2 && factored.reward_count == 2
          && factored.start_count == 2);
    CHECK(factored.transition[1].table.ndim == 4
          && rlb_array_i64(&factored.transition[1].state_parents, 0) == 1);
    CHECK(rlb_array_f64(&factored.transition[0].table, 12) == 0.050000000000000044);
    CHECK(factored.start[1].dtype == RLB_FLOAT64 && factored.start[1].shape[0] == 2);
    finish(session);
}

/* A planner's policy calls the session while it acts; its observations must stay valid. */
static int planning_policy(void *user, const rlb_array *observations, const int64_t *episodes,
                           size_t n, int64_t step, rlb_array *actions)
{
    rlb_session *session = user;
    int64_t first = rlb_array_i64(observations, 0);
    if (rlb_ping(session) != RLB_OK || rlb_array_i64(observations, 0) != first
        || rlb_array_i64(observations, 0) != (step == 0 ? 0 : 1) || episodes[n - 1] != 3)
        return 1;
    for (size_t i = 0; i < n; i++)
        ((int64_t *)actions->data)[i] = 1;
    return 0;
}

static void planner_session(void)
{
    rlb_error status;
    rlb_session *session = open_session("welcome_discrete", NULL, &status);
    rlb_result result;
    serve("observe");
    serve("pong");
    serve("observe_after_act");
    serve("pong");
    serve("result");
    CHECK(rlb_evaluate(session, planning_policy, session, &result) == RLB_OK
          && result.episodes == 4);
    for (int request = 0; request < 5; request++) /* evaluate, ping, act, ping, act */
        CHECK(drained());

    serve("observe"); /* a policy that gives up leaves a usable session */
    CHECK(rlb_evaluate(session, planning_policy, NULL, &result) == RLB_ERR_POLICY
          && !rlb_is_closed(session));
    finish(session);
}

/* ---- bad input ---- */

static void bad_replies(void)
{
    rlb_error status;
    rlb_session *session = open_session("welcome_discrete", NULL, &status);
    CHECK(status == RLB_OK);

    serve_body("\xc1", 1); /* garbage: framing intact, so the session goes on */
    CHECK(rlb_ping(session) == RLB_ERR_MALFORMED_MESSAGE && !rlb_last_error_fatal(session));
    static const char TRAILING[] = "\x82\xa4type\xa4pong\xa2id\x02\xc0";
    serve_body(TRAILING, sizeof TRAILING - 1);
    CHECK(rlb_ping(session) == RLB_ERR_MALFORMED_MESSAGE);
    serve("pong");
    CHECK(rlb_ping(session) == RLB_OK && rlb_last_error(session) == RLB_OK);

    rlb_explicit_tables tables;
    serve("pong"); /* an unexpected message type */
    CHECK(rlb_tables(session, &tables) == RLB_ERR_BAD_REPLY && !rlb_is_closed(session));
    serve("reset_reply_discrete"); /* the expected type without its fields */
    CHECK(rlb_tables(session, &tables) == RLB_ERR_BAD_REPLY);

    int64_t zero[] = {0, 0};
    rlb_array batch = {.dtype = RLB_INT64, .ndim = 1, .shape = {2}, .data = zero};
    rlb_transitions transitions;
    serve("error_budget_exhausted");
    CHECK(rlb_sample(session, &batch, &batch, NULL, &transitions) == RLB_ERR_BUDGET_EXHAUSTED);
    CHECK(!rlb_last_error_fatal(session)
          && strcmp(rlb_last_error_code(session), "budget_exhausted") == 0);
    CHECK(strcmp(rlb_last_error_message(session),
                 "sample of 2 would exceed the budget: 99999 of 100000 samples used")
          == 0);

    static const char UNKNOWN[] = "\x84\xa4type\xa5"
                                  "error\xa4"
                                  "code\xa9"
                                  "brand_new\xa5"
                                  "fatal\xc2"
                                  "\xa7message\xa1x";
    serve_body(UNKNOWN, sizeof UNKNOWN - 1);
    CHECK(rlb_ping(session) == RLB_ERR_UNKNOWN_CODE
          && strcmp(rlb_last_error_code(session), "brand_new") == 0);
    CHECK(!rlb_is_closed(session));

    serve("error_protocol_mismatch"); /* fatal: the session is over */
    CHECK(rlb_ping(session) == RLB_ERR_PROTOCOL_MISMATCH && rlb_last_error_fatal(session));
    CHECK(rlb_is_closed(session) && rlb_ping(session) == RLB_ERR_CLOSED);
    finish(session);
}

static void broken_streams(void)
{
    rlb_error status;
    rlb_session *session = open_session("welcome_discrete", NULL, &status);
    write_bytes("\xff\xff\xff\xff\x00\x00", 6); /* oversized: refused without reading on */
    CHECK(rlb_ping(session) == RLB_ERR_FRAME_TOO_LARGE && rlb_is_closed(session));
    rlb_close(session);
    close_ours();

    session = open_session("welcome_discrete", NULL, &status);
    write_bytes("\x00\x00\x00\x0f\x82\xa4typ", 9);
    close(to_client[1]); /* the stream ends inside the frame */
    CHECK(rlb_ping(session) == RLB_ERR_TRUNCATED && rlb_last_error_fatal(session));
    rlb_close(session);
    close(from_client[0]);

    session = open_session("welcome_discrete", NULL, &status);
    close(to_client[1]); /* a clean end of stream */
    CHECK(rlb_ping(session) == RLB_ERR_CLOSED && rlb_is_closed(session));
    rlb_close(session);
    close(from_client[0]);

    session = open_session("welcome_discrete", NULL, &status);
    close(from_client[0]); /* the server vanished: EPIPE, not a SIGPIPE death */
    CHECK(rlb_ping(session) == RLB_ERR_CLOSED);
    rlb_close(session);
    close(to_client[1]);

    rlb_options impatient = {.timeout_ms = 50};
    session = open_session("welcome_discrete", &impatient, &status);
    CHECK(rlb_ping(session) == RLB_ERR_TIMEOUT && rlb_is_closed(session));
    rlb_close(session);
    close_ours();

    session = open_session("welcome_composite", NULL, &status);
    CHECK(status == RLB_ERR_UNSUPPORTED && rlb_is_closed(session));
    CHECK(strstr(rlb_last_error_message(session), "'dict'") != NULL);
    rlb_close(session);
    close_ours();

    char address[64];
    new_pipes(address, sizeof address);
    close(to_client[1]); /* the server dies before the welcome */
    CHECK(rlb_connect(&session, address, "explicit", NULL) == RLB_ERR_CLOSED);
    rlb_close(session);
    close(from_client[0]);

    CHECK(rlb_connect(&session, "fd:x,1", "reset", NULL) == RLB_ERR_USAGE);
    rlb_close(session);
    CHECK(rlb_connect(&session, "udp://localhost:9", "reset", NULL) == RLB_ERR_UNSUPPORTED);
    rlb_close(session);
    char *missing[] = {"/nonexistent/rlbench-server", NULL};
    CHECK(rlb_spawn(&session, missing, "reset", NULL) == RLB_ERR_SYSTEM
          && strstr(rlb_last_error_message(session), "No such file") != NULL);
    rlb_close(session);
    char *echo[] = {"cat", NULL}; /* a "server" that echoes: its reply to hello is a hello */
    CHECK(rlb_spawn(&session, echo, "reset", NULL) == RLB_ERR_BAD_REPLY && !rlb_is_closed(session));
    CHECK(rlb_close(session) == RLB_ERR_BAD_REPLY); /* and cat, waited for, is gone */
    CHECK(rlb_ping(NULL) == RLB_ERR_USAGE && rlb_is_closed(NULL) && rlb_welcome_info(NULL) == NULL);
}

/* Random bodies, some behind a valid map header: any outcome but a crash or a leak. */
static void random_replies(void)
{
    uint64_t state = 0x9e3779b97f4a7c15u;
    rlb_error status;
    rlb_session *session = open_session("welcome_discrete", NULL, &status);
    int errors = 0;
    for (int round = 0; round < 400; round++) {
        unsigned char body[80];
        size_t size = 0;
        if (round % 2 == 0) {
            memcpy(body, "\x82\xa4type\xa4pong", 11);
            size = 11;
        }
        size_t extra = (state >> 33) % 64;
        for (size_t i = 0; i < extra; i++) {
            state = state * 6364136223846793005u + 1442695040888963407u;
            body[size++] = (unsigned char)(state >> 56);
        }
        serve_body(body, size);
        errors += rlb_ping(session) != RLB_OK;
        if (rlb_is_closed(session)) {
            finish(session);
            session = open_session("welcome_discrete", NULL, &status);
        }
    }
    CHECK(errors > 0);
    finish(session);
}

int main(void)
{
    FILE *file = fopen(VECTORS "/messages.json", "rb");
    if (file == NULL) {
        perror(VECTORS "/messages.json");
        return 2;
    }
    static char text[1 << 20];
    size_t size = fread(text, 1, sizeof text, file);
    fclose(file);
    messages = json_parse(text, size);
    if (messages == NULL)
        return 2;
    discrete_session();
    box_session();
    trace_session();
    factored_session();
    planner_session();
    bad_replies();
    broken_streams();
    random_replies();
    json_free(messages);
    printf("test_fake_server: %d checks, %d failures\n", checks, failures);
    return failures ? 1 : 0;
}
