/* reinforce.c: episodic REINFORCE with eligibility traces (thesis Algorithm 1), in C.
 *
 * The policy is a softmax over the discrete actions, linear in features of the observation:
 *     pi(a | o) = exp(theta_a . phi(o)) / sum_b exp(theta_b . phi(o)),
 * with phi(o) one-hot for a discrete observation space (a table of action preferences) and
 * phi(o) = (o_1, ..., o_d, 1) otherwise. For one episode, Algorithm 1 keeps
 *     e_{t+1} = gamma e_t + grad pi(a_t | o_t) / pi(a_t | o_t)
 *     Delta_{t+1} = Delta_t + (r_t e_{t+1} - Delta_t) / (t + 1),
 * and theta moves by learning_rate times the mean Delta of a batch of episodes. The thesis
 * pairs r(s_t) with e_t; here a step's reward follows its action, so it pairs with the trace
 * that already holds that action's term.
 *
 * It trains under the reset model until the budget cannot pay for another episode, then lets
 * the server score the learned policy. It links the rlbench C client only.
 *
 *     rlbench run --problem kakade-two-state-v1 --access reset --
 * agents/reinforce-c/build/reinforce
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rlbench.h"

typedef struct settings {
    /* Gradient steps at most; training also ends when the budget cannot pay for an episode. */
    long updates;
    /* Episodes whose update vectors Delta are averaged into one gradient step. */
    long episodes_per_update;
    /* Step size of the ascent theta <- theta + learning_rate * mean Delta. */
    double learning_rate;
    /* gamma of the eligibility trace; negative means the problem's discount. */
    double trace_decay;
    /* Score the policy's most probable action (1) instead of the learned stochastic policy (0).
     * On a POMDP the stochastic one can be far better: no memoryless deterministic policy
     * solves McCallum's maze. */
    int greedy_evaluation;
    /* Seed of the agent's own random numbers; $RLBENCH_SEED, when set, takes its place. */
    uint64_t seed;
    /* When set, the learning curve goes there as CSV: update, samples_used, mean_return (the
     * mean discounted return of the update's episodes). "-" is stdout: a sandboxed agent can
     * write no file but under /tmp, which vanishes with it. */
    const char *curve_path;
    /* Checkpoint evaluations (SPEC.md 7.7) spread evenly over the budget: the server's own
     * learning curve of this run, which the leaderboard plots. 0 takes none. */
    long checkpoints;
} settings;

static const settings DEFAULTS = {
    .updates = 1000000,
    .episodes_per_update = 10,
    .learning_rate = 0.5,
    .trace_decay = -1.0,
    .greedy_evaluation = 0,
    .seed = 1,
    .curve_path = NULL,
    .checkpoints = 5,
};

/* ---- random numbers: splitmix64 -------------------------------------------------------- */

static uint64_t random_state;

static double uniform(void)
{
    uint64_t z = (random_state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return (double)((z ^ (z >> 31)) >> 11) * 0x1.0p-53;
}

/* ---- the softmax policy ----------------------------------------------------------------- */

typedef struct policy {
    size_t actions, features;
    int64_t action_start;
    const rlb_space *observations;
    double *theta; /* actions x features, row-major */
    double *phi, *probability;
} policy;

static int policy_init(policy *p, const rlb_welcome *welcome)
{
    p->observations = &welcome->observation_space;
    p->actions = (size_t)welcome->action_space.n;
    p->action_start = welcome->action_space.start;
    p->features = p->observations->kind == RLB_SPACE_DISCRETE ? (size_t)p->observations->n
                                                              : p->observations->size + 1;
    p->theta = calloc(p->actions * p->features, sizeof(double));
    p->phi = calloc(p->features, sizeof(double));
    p->probability = calloc(p->actions, sizeof(double));
    return p->theta && p->phi && p->probability;
}

static void policy_free(policy *p)
{
    free(p->theta);
    free(p->phi);
    free(p->probability);
}

/* phi and pi(. | o) for observation `row` of a batch of observations. */
static void policy_evaluate(policy *p, const rlb_array *batch, size_t row)
{
    memset(p->phi, 0, p->features * sizeof(double));
    if (p->observations->kind == RLB_SPACE_DISCRETE) {
        p->phi[rlb_array_i64(batch, row) - p->observations->start] = 1.0;
    } else {
        size_t d = p->observations->size;
        for (size_t f = 0; f < d; f++)
            p->phi[f] = rlb_array_f64(batch, row * d + f);
        p->phi[d] = 1.0;
    }
    double largest = -INFINITY, total = 0.0;
    for (size_t a = 0; a < p->actions; a++) {
        double logit = 0.0;
        for (size_t f = 0; f < p->features; f++)
            logit += p->theta[a * p->features + f] * p->phi[f];
        p->probability[a] = logit;
        if (logit > largest)
            largest = logit;
    }
    for (size_t a = 0; a < p->actions; a++)
        total += (p->probability[a] = exp(p->probability[a] - largest));
    for (size_t a = 0; a < p->actions; a++)
        p->probability[a] /= total;
}

static size_t policy_draw(const policy *p)
{
    double u = uniform(), cumulative = 0.0;
    for (size_t a = 0; a + 1 < p->actions; a++)
        if (u < (cumulative += p->probability[a]))
            return a;
    return p->actions - 1;
}

static size_t policy_most_probable(const policy *p)
{
    size_t best = 0;
    for (size_t a = 1; a < p->actions; a++)
        if (p->probability[a] > p->probability[best])
            best = a;
    return best;
}

/* e <- gamma e + grad log pi(a | o), with d log pi(a|o) / d theta_bf = phi_f ([a == b] - pi_b). */
static void add_score(const policy *p, size_t action, double gamma, double *trace)
{
    for (size_t b = 0; b < p->actions; b++)
        for (size_t f = 0; f < p->features; f++) {
            double *e = &trace[b * p->features + f];
            *e = gamma * *e + p->phi[f] * ((b == action) - p->probability[b]);
        }
}

/* Writes action index `a` (plus the space's start) as element i of an action batch. */
static void put_action(rlb_array *actions, size_t i, int64_t value)
{
    switch (actions->dtype) {
    case RLB_INT8: ((int8_t *)actions->data)[i] = (int8_t)value; break;
    case RLB_UINT8: ((uint8_t *)actions->data)[i] = (uint8_t)value; break;
    case RLB_INT16: ((int16_t *)actions->data)[i] = (int16_t)value; break;
    case RLB_UINT16: ((uint16_t *)actions->data)[i] = (uint16_t)value; break;
    case RLB_INT32: ((int32_t *)actions->data)[i] = (int32_t)value; break;
    case RLB_UINT32: ((uint32_t *)actions->data)[i] = (uint32_t)value; break;
    case RLB_UINT64: ((uint64_t *)actions->data)[i] = (uint64_t)value; break;
    default: ((int64_t *)actions->data)[i] = value; break;
    }
}

/* ---- one episode of Algorithm 1 ----------------------------------------------------------- */

/* Runs an episode with the current policy, adding its Delta into `delta_sum`; sets *ret to
 * its return discounted by `discount` (the problem's, as the server scores) and *steps_taken
 * to its length. */
static rlb_error run_episode(rlb_session *session, policy *p, double gamma, double discount,
                             double *trace, double *delta, double *delta_sum, double *ret,
                             long *steps_taken)
{
    size_t n = p->actions * p->features;
    rlb_array observations, action = {.dtype = RLB_INT64, .ndim = 1, .shape = {1}};
    int64_t chosen;
    rlb_steps steps;
    rlb_error error = rlb_reset(session, NULL, 0, NULL, &observations);
    memset(trace, 0, n * sizeof(double));
    memset(delta, 0, n * sizeof(double));
    *ret = 0.0;
    double weight = 1.0;
    for (long t = 0; error == RLB_OK; t++, weight *= discount) {
        policy_evaluate(p, &observations, 0);
        size_t a = policy_draw(p);
        add_score(p, a, gamma, trace);
        chosen = (int64_t)a + p->action_start;
        action.data = &chosen;
        if ((error = rlb_step(session, &action, &steps)) != RLB_OK)
            break;
        double reward = rlb_array_f64(&steps.rewards, 0);
        for (size_t k = 0; k < n; k++)
            delta[k] += (reward * trace[k] - delta[k]) / (double)(t + 1);
        *ret += weight * reward;
        *steps_taken = t + 1;
        if (rlb_array_i64(&steps.terminated, 0) || rlb_array_i64(&steps.truncated, 0)) {
            for (size_t k = 0; k < n; k++)
                delta_sum[k] += delta[k];
            return RLB_OK;
        }
        observations = steps.observations;
    }
    return error;
}

/* ---- evaluation ------------------------------------------------------------------------------ */

typedef struct evaluation {
    policy *p;
    int greedy;
} evaluation;

static int act(void *user, const rlb_array *observations, const int64_t *episodes, size_t n,
               int64_t step, rlb_array *actions_out)
{
    evaluation *how = user;
    (void)episodes, (void)step;
    for (size_t i = 0; i < n; i++) {
        policy_evaluate(how->p, observations, i);
        size_t a = how->greedy ? policy_most_probable(how->p) : policy_draw(how->p);
        put_action(actions_out, i, (int64_t)a + how->p->action_start);
    }
    return 0;
}

/* ---- command line ---------------------------------------------------------------------------- */

static int parse(int argc, char **argv, settings *s)
{
    for (int i = 1; i < argc; i++) {
        const char *value = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(argv[i], "--greedy-evaluation")) {
            s->greedy_evaluation = 1;
            continue;
        }
        if (!value)
            return 0;
        if (!strcmp(argv[i], "--updates"))
            s->updates = atol(value);
        else if (!strcmp(argv[i], "--episodes-per-update"))
            s->episodes_per_update = atol(value);
        else if (!strcmp(argv[i], "--learning-rate"))
            s->learning_rate = atof(value);
        else if (!strcmp(argv[i], "--trace-decay"))
            s->trace_decay = atof(value);
        else if (!strcmp(argv[i], "--seed"))
            s->seed = strtoull(value, NULL, 10);
        else if (!strcmp(argv[i], "--curve"))
            s->curve_path = value;
        else if (!strcmp(argv[i], "--checkpoints"))
            s->checkpoints = atol(value);
        else
            return 0;
        i++;
    }
    return s->updates > 0 && s->episodes_per_update > 0 && s->checkpoints >= 0;
}

static int fail(rlb_session *session, rlb_error error, const char *what)
{
    fprintf(stderr, "reinforce: %s: %s: %s\n", what, rlb_strerror(error),
            session ? rlb_last_error_message(session) : "");
    rlb_close(session);
    return 1;
}

int main(int argc, char **argv)
{
    settings s = DEFAULTS;
    if (!parse(argc, argv, &s)) {
        fprintf(stderr,
                "usage: reinforce [--updates N] [--episodes-per-update M] [--learning-rate A] "
                "[--trace-decay G] [--seed S] [--curve FILE.csv|-] [--checkpoints K] "
                "[--greedy-evaluation]\n");
        return 2;
    }
    const char *seed = getenv("RLBENCH_SEED");
    random_state = seed ? strtoull(seed, NULL, 10) : s.seed;

    rlb_session *session = NULL;
    rlb_error error = rlb_connect(&session, NULL, NULL, NULL);
    if (error != RLB_OK)
        return fail(session, error, "cannot open a session");
    const rlb_welcome *welcome = rlb_welcome_info(session);
    if (welcome->action_space.kind != RLB_SPACE_DISCRETE
        || (welcome->observation_space.kind != RLB_SPACE_DISCRETE
            && welcome->observation_space.kind != RLB_SPACE_BOX)) {
        fprintf(stderr, "reinforce: needs discrete actions and discrete or box observations\n");
        rlb_close(session);
        return 1;
    }
    policy p;
    if (!policy_init(&p, welcome))
        return fail(session, RLB_ERR_NOMEM, "cannot allocate the policy");
    size_t n = p.actions * p.features;
    double *trace = calloc(n, sizeof(double)), *delta = calloc(n, sizeof(double)),
           *delta_sum = calloc(n, sizeof(double));
    int curve_to_stdout = s.curve_path && !strcmp(s.curve_path, "-");
    FILE *curve = curve_to_stdout ? stdout : s.curve_path ? fopen(s.curve_path, "w") : NULL;
    if (!trace || !delta || !delta_sum)
        return fail(session, RLB_ERR_NOMEM, "cannot allocate the traces");
    if (curve)
        fprintf(curve, "update,samples_used,mean_return\n");

    double gamma = s.trace_decay >= 0 ? s.trace_decay : welcome->discount;
    /* A reset and up to `horizon` steps: the most one episode can cost. */
    long episode_cost = welcome->horizon > 0 ? welcome->horizon + 1 : 1;
    /* What the server holds back for a checkpoint: each of its episodes run to the horizon. */
    long checkpoint_cost = welcome->checkpoint_episodes * episode_cost;
    long samples_used = 0, update = 0, checkpoints_taken = 0;
    evaluation how = {&p, s.greedy_evaluation};
    while (update < s.updates && samples_used + episode_cost <= welcome->budget) {
        double return_sum = 0.0;
        long episodes = 0;
        memset(delta_sum, 0, n * sizeof(double));
        while (episodes < s.episodes_per_update && samples_used + episode_cost <= welcome->budget) {
            double ret;
            long steps = 0;
            error = run_episode(session, &p, gamma, welcome->discount, trace, delta, delta_sum,
                                &ret, &steps);
            if (error != RLB_OK)
                break;
            samples_used += steps + 1;
            return_sum += ret;
            episodes++;
        }
        if (episodes == 0)
            break;
        for (size_t k = 0; k < n; k++)
            p.theta[k] += s.learning_rate * delta_sum[k] / (double)episodes;
        update++;
        if (curve)
            fprintf(curve, "%ld,%ld,%.6f\n", update, samples_used, return_sum / (double)episodes);
        if (error != RLB_OK)
            break;
        if (checkpoints_taken < s.checkpoints && samples_used + checkpoint_cost <= welcome->budget
            && samples_used >= (checkpoints_taken + 1) * (welcome->budget / (s.checkpoints + 1))) {
            rlb_result point;
            if (rlb_checkpoint(session, act, &how, &point) != RLB_OK) {
                fprintf(stderr, "reinforce: no more checkpoints: %s\n",
                        rlb_last_error_message(session));
                s.checkpoints = checkpoints_taken; /* the server said no; train on */
            } else {
                checkpoints_taken++;
                samples_used = point.samples_used; /* a checkpoint's episodes are paid for */
            }
        }
    }
    if (curve && !curve_to_stdout)
        fclose(curve);
    free(trace);
    free(delta);
    free(delta_sum);
    if (error != RLB_OK && error != RLB_ERR_BUDGET_EXHAUSTED) {
        policy_free(&p);
        return fail(session, error, "training failed");
    }
    fprintf(stderr, "reinforce: %ld updates, %ld samples\n", update, samples_used);

    rlb_result result;
    error = rlb_evaluate(session, act, &how, &result);
    policy_free(&p);
    if (error != RLB_OK)
        return fail(session, error, "evaluation failed");
    printf("reinforce: score %.6g over %lld episodes\n", result.score, (long long)result.episodes);
    rlb_close(session);
    return 0;
}
