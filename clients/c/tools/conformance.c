/* rlb-conformance: the C client's conformance testee (tests/conformance/README.md).
 * Commands come on stdin, one per line; each gets one JSON line on stdout. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rlbench.h"

#define MAX_WORDS 64
#define MAX_BATCH 4096

static rlb_session *session;

static void print_double(double value)
{
    if (isnan(value))
        fputs("\"nan\"", stdout);
    else if (isinf(value))
        fputs(value > 0 ? "\"inf\"" : "\"-inf\"", stdout);
    else
        printf("%.17g", value);
}

static void print_element(const rlb_array *array, size_t i)
{
    if (array->dtype == RLB_BOOL)
        fputs(rlb_array_i64(array, i) ? "true" : "false", stdout);
    else if (array->dtype == RLB_FLOAT32 || array->dtype == RLB_FLOAT64)
        print_double(rlb_array_f64(array, i));
    else if (array->dtype == RLB_UINT64)
        printf("%llu", (unsigned long long)(uint64_t)rlb_array_i64(array, i));
    else
        printf("%lld", (long long)rlb_array_i64(array, i));
}

/* Elements first .. first+count-1 as a JSON list. */
static void print_elements(const rlb_array *array, size_t first, size_t count)
{
    putchar('[');
    for (size_t i = 0; i < count; i++) {
        if (i > 0)
            putchar(',');
        print_element(array, first + i);
    }
    putchar(']');
}

/* Item i of a batch: a scalar for a 1-d batch, else the row flattened. */
static void print_point(const rlb_array *batch, size_t i)
{
    size_t size = batch->shape[0] ? rlb_array_count(batch) / batch->shape[0] : 0;
    if (batch->ndim == 1)
        print_element(batch, i);
    else
        print_elements(batch, i * size, size);
}

static void print_points(const rlb_array *batch)
{
    putchar('[');
    for (size_t i = 0; i < batch->shape[0]; i++) {
        if (i > 0)
            putchar(',');
        print_point(batch, i);
    }
    putchar(']');
}

static void print_all(const char *key, const rlb_array *array, int last)
{
    printf("\"%s\":", key);
    print_elements(array, 0, rlb_array_count(array));
    fputs(last ? "" : ",", stdout);
}

static void print_batch(const char *key, const rlb_array *array, int last)
{
    printf("\"%s\":", key);
    print_points(array);
    fputs(last ? "" : ",", stdout);
}

static void print_error(rlb_error error)
{
    const char *code = "connection_closed"; /* every client-side failure */
    if (error >= RLB_ERR_MALFORMED_MESSAGE && error <= RLB_ERR_UNAUTHORIZED)
        code = rlb_error_name(error);
    else if (error == RLB_ERR_UNKNOWN_CODE)
        code = rlb_last_error_code(session);
    int fatal = session ? rlb_last_error_fatal(session) : 1;
    printf("{\"error\":\"%s\",\"fatal\":%s}\n", code, fatal ? "true" : "false");
}

/* ---- arguments ---- */

static int64_t integer(const char *word)
{
    return strtoll(word, NULL, 10);
}

/* A batch of `count` copies of the state in words (one number per element of the space).
 * Without a state space (hidden below generative) the words go as float64, as the
 * reference does, and the library refuses the call. */
static int state_batch(char **words, int word_count, size_t count, rlb_array *batch,
                       int64_t *integers, double *reals)
{
    const rlb_welcome *welcome = rlb_welcome_info(session);
    const rlb_space *space = welcome ? welcome->state_space : NULL;
    size_t size = space ? space->size : (size_t)word_count;
    if ((space != NULL && (size_t)word_count != size) || count * size > MAX_BATCH)
        return 0;
    memset(batch, 0, sizeof *batch);
    batch->shape[0] = (uint32_t)count;
    batch->ndim = 1 + (space ? space->ndim : 1);
    if (space != NULL)
        memcpy(batch->shape + 1, space->shape, sizeof(uint32_t) * space->ndim);
    else
        batch->shape[1] = (uint32_t)size;
    /* As the reference: integers for a discrete space, float64 otherwise. */
    int discrete = space && space->kind == RLB_SPACE_DISCRETE;
    batch->dtype = discrete ? RLB_INT64 : RLB_FLOAT64;
    batch->data = discrete ? (void *)integers : (void *)reals;
    for (size_t item = 0; item < count; item++)
        for (size_t i = 0; i < size; i++) {
            integers[item * size + i] = integer(words[i]);
            reals[item * size + i] = strtod(words[i], NULL);
        }
    return 1;
}

static rlb_array int64_vector(int64_t *data, size_t count)
{
    rlb_array array = {.dtype = RLB_INT64, .ndim = 1, .shape = {(uint32_t)count}, .data = data};
    return array;
}

/* ---- commands ---- */

static int constant_policy(void *user, const rlb_array *observations, const int64_t *episodes,
                           size_t n, int64_t step, rlb_array *actions)
{
    (void)observations, (void)episodes, (void)step;
    for (size_t i = 0; i < n; i++)
        ((int64_t *)actions->data)[i] = *(const int64_t *)user;
    return 0;
}

static rlb_error connect_command(char **words, int count)
{
    if (count != 2)
        return RLB_ERR_USAGE;
    rlb_options options = {.instances = integer(words[1])};
    rlb_close(session);
    rlb_error error = rlb_connect(&session, NULL, words[0], &options);
    if (error != RLB_OK)
        return error;
    const rlb_welcome *welcome = rlb_welcome_info(session);
    printf("{\"ok\":{\"problem\":\"%s\",\"access\":\"%s\",\"budget\":%lld,\"instances\":%lld,"
           "\"evaluation_episodes\":%lld}}\n",
           welcome->problem, welcome->access, (long long)welcome->budget,
           (long long)welcome->instances, (long long)welcome->evaluation_episodes);
    return RLB_OK;
}

static rlb_error tables_command(void)
{
    rlb_explicit_tables t;
    rlb_error error = rlb_tables(session, &t);
    if (error != RLB_OK)
        return error;
    printf("{\"ok\":{\"num_states\":%lld,\"num_actions\":%lld,\"num_observations\":%lld,"
           "\"transition\":{",
           (long long)t.num_states, (long long)t.num_actions, (long long)t.num_observations);
    print_all("state", &t.transition.state, 0);
    print_all("action", &t.transition.action, 0);
    print_all("next_state", &t.transition.next_state, 0);
    print_all("probability", &t.transition.probability, 1);
    fputs("},\"observation\":{", stdout);
    print_all("state", &t.observation.state, 0);
    print_all("observation", &t.observation.observation, 0);
    print_all("probability", &t.observation.probability, 1);
    fputs("},", stdout);
    print_all("reward", &t.reward, 0);
    fputs("\"start\":{", stdout);
    print_all("state", &t.start.state, 0);
    print_all("probability", &t.start.probability, 1);
    fputs("},", stdout);
    print_all("terminal", &t.terminal, 1);
    fputs("}}\n", stdout);
    return RLB_OK;
}

/* start SEED | start_batch SEED N | start_count N */
static rlb_error start_command(const char *command, char **words, int count)
{
    uint64_t seeds[MAX_BATCH];
    int seeded = strcmp(command, "start_count") != 0;
    size_t n = strcmp(command, "start") == 0 ? 1 : (size_t)integer(words[count - 1]);
    if (count != (strcmp(command, "start_batch") == 0 ? 2 : 1) || n > MAX_BATCH)
        return RLB_ERR_USAGE;
    for (size_t i = 0; seeded && i < n; i++)
        seeds[i] = strtoull(words[0], NULL, 10) + i;
    rlb_array states, observations;
    rlb_error error = rlb_start(session, seeded ? seeds : NULL, n, &states, &observations);
    if (error != RLB_OK)
        return error;
    fputs("{\"ok\":", stdout);
    if (strcmp(command, "start") == 0)
        print_point(&states, 0);
    else
        print_points(&states);
    fputs("}\n", stdout);
    return RLB_OK;
}

/* sample SEED ACTION STATE | sample_unseeded ACTION STATE | sample_batch SEED N ACTION STATE */
static rlb_error sample_command(const char *command, char **words, int count)
{
    static int64_t integers[MAX_BATCH];
    static double reals[MAX_BATCH];
    uint64_t seeds[MAX_BATCH];
    int64_t actions[MAX_BATCH];
    int batched = strcmp(command, "sample_batch") == 0;
    int seeded = strcmp(command, "sample_unseeded") != 0;
    int first = seeded + batched; /* index of ACTION */
    if (count < first + 2)
        return RLB_ERR_USAGE;
    size_t n = batched ? (size_t)integer(words[1]) : 1;
    rlb_array states;
    if (n > MAX_BATCH
        || !state_batch(words + first + 1, count - first - 1, n, &states, integers, reals))
        return RLB_ERR_USAGE;
    for (size_t i = 0; i < n; i++) {
        seeds[i] = seeded ? strtoull(words[0], NULL, 10) + i : 0;
        actions[i] = integer(words[first]);
    }
    rlb_array action_batch = int64_vector(actions, n);
    rlb_transitions out;
    rlb_error error = rlb_sample(session, &states, &action_batch, seeded ? seeds : NULL, &out);
    if (error != RLB_OK)
        return error;
    if (batched) {
        fputs("{\"ok\":{", stdout);
        print_batch("states", &out.states, 0);
        print_batch("observations", &out.observations, 0);
        print_batch("rewards", &out.rewards, 0);
        print_batch("terminal", &out.terminal, 1);
    } else {
        fputs("{\"ok\":{\"state\":", stdout);
        print_point(&out.states, 0);
        fputs(",\"observation\":", stdout);
        print_point(&out.observations, 0);
        fputs(",\"reward\":", stdout);
        print_point(&out.rewards, 0);
        fputs(",\"terminal\":", stdout);
        print_point(&out.terminal, 0);
    }
    fputs("}}\n", stdout);
    return RLB_OK;
}

static rlb_error reset_command(void)
{
    rlb_array instances, observations;
    rlb_error error = rlb_reset(session, NULL, 0, &instances, &observations);
    if (error != RLB_OK)
        return error;
    fputs("{\"ok\":", stdout);
    print_points(&observations);
    fputs("}\n", stdout);
    return RLB_OK;
}

static rlb_error step_command(char **words, int count)
{
    int64_t actions[MAX_WORDS];
    for (int i = 0; i < count; i++)
        actions[i] = integer(words[i]);
    rlb_array batch = int64_vector(actions, (size_t)count);
    rlb_steps out;
    rlb_error error = rlb_step(session, &batch, &out);
    if (error != RLB_OK)
        return error;
    fputs("{\"ok\":{", stdout);
    print_batch("observations", &out.observations, 0);
    print_batch("rewards", &out.rewards, 0);
    print_batch("terminated", &out.terminated, 0);
    print_batch("truncated", &out.truncated, 1);
    fputs("}}\n", stdout);
    return RLB_OK;
}

/* `evaluate ACTION` and `checkpoint ACTION`: the constant policy, scored by the server. */
static rlb_error evaluate_command(int checkpoint, char **words, int count)
{
    if (count != 1)
        return RLB_ERR_USAGE;
    int64_t action = integer(words[0]);
    rlb_result result;
    rlb_error error =
        (checkpoint ? rlb_checkpoint : rlb_evaluate)(session, constant_policy, &action, &result);
    if (error != RLB_OK)
        return error;
    fputs("{\"ok\":{", stdout);
    if (checkpoint) { /* the record's own number, read from its JSON */
        const char *field = strstr(result.record_json, "\"checkpoint\":");
        if (field == NULL)
            return RLB_ERR_BAD_REPLY;
        printf("\"checkpoint\":%lld,", strtoll(field + strlen("\"checkpoint\":"), NULL, 10));
    }
    fputs("\"score\":", stdout);
    print_double(result.score);
    printf(",\"episodes\":%lld,\"samples_used\":%lld}}\n", (long long)result.episodes,
           (long long)result.samples_used);
    return RLB_OK;
}

static int is_session_command(const char *command)
{
    static const char *const COMMANDS[] = {
        "ping",         "tables",          "start", "start_batch", "start_count", "sample",
        "sample_batch", "sample_unseeded", "reset", "step",        "evaluate",    "checkpoint"};
    for (size_t i = 0; i < sizeof COMMANDS / sizeof *COMMANDS; i++)
        if (strcmp(command, COMMANDS[i]) == 0)
            return 1;
    return 0;
}

/* Runs one command and prints its answer. */
static void run(char *line)
{
    char *words[MAX_WORDS];
    int count = 0;
    for (char *word = strtok(line, " "); word != NULL && count < MAX_WORDS;
         word = strtok(NULL, " "))
        words[count++] = word;
    if (count == 0) {
        puts("{\"error\":\"testee_unknown_command\",\"fatal\":false}");
        return;
    }
    const char *command = words[0];
    char **arguments = words + 1;
    int argument_count = count - 1;
    rlb_error error;
    if (strcmp(command, "connect") == 0) {
        error = connect_command(arguments, argument_count);
    } else if (strcmp(command, "close") == 0) {
        rlb_close(session); /* the reference ignores close's outcome too */
        session = NULL;
        error = RLB_OK;
        puts("{\"ok\":null}");
    } else if (!is_session_command(command)) {
        puts("{\"error\":\"testee_unknown_command\",\"fatal\":false}");
        return;
    } else if (session == NULL) {
        error = RLB_ERR_CLOSED;
    } else if (strcmp(command, "ping") == 0) {
        error = rlb_ping(session);
        if (error == RLB_OK)
            puts("{\"ok\":null}");
    } else if (strcmp(command, "tables") == 0) {
        error = tables_command();
    } else if (strncmp(command, "start", 5) == 0) {
        error = start_command(command, arguments, argument_count);
    } else if (strncmp(command, "sample", 6) == 0) {
        error = sample_command(command, arguments, argument_count);
    } else if (strcmp(command, "reset") == 0) {
        error = reset_command();
    } else if (strcmp(command, "step") == 0) {
        error = step_command(arguments, argument_count);
    } else {
        error = evaluate_command(strcmp(command, "checkpoint") == 0, arguments, argument_count);
    }
    if (error != RLB_OK)
        print_error(error);
}

int main(void)
{
    char line[4096];
    while (fgets(line, sizeof line, stdin) != NULL) {
        line[strcspn(line, "\r\n")] = '\0';
        run(line);
        fflush(stdout);
    }
    rlb_close(session);
    return 0;
}
