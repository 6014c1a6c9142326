"""Natural (covariant) policy gradient (thesis ch. 5): ascend G^-1 grad J, G the Fisher metric
of the distribution over paths, exactly from the explicit tables or from sampled episodes.

Steepest ascent measured by a metric G is delta theta ~ G^-1 grad J (eq. 5.5). On the
manifold of path distributions p(xi; theta) the metric is the Fisher information (5.6),
G = E[d_i log p(xi) d_j log p(xi)], and since d log p(xi) = sum_t grad log pi(a_t | o_t)
(the transitions cancel) with E[grad log pi(a_t | o_t) | past] = 0, it is a sum over time of
the policy's own Fisher information G_o = sum_a pi(a|o) grad log pi grad log pi^T:

  * finite-horizon (5.3.1, Algorithm 3):  G = E[z z^T], z = sum_{t<T} grad log pi_t
                                            = sum_{t<T} E_{o_t}[G_o];
  * start-state, discounted (Theorem 5.3.2): the path stopped at each step with probability
    1 - gamma, G = sum_t gamma^t E_{o_t}[G_o];
  * infinite-horizon, average reward (Theorem 5.3.1): G = E_{d(o)}[G_o] under the stationary
    distribution, the limit of the finite-horizon metric over T;
  * partially observed (5.3.3): the same forms, over the distribution of observations
    (here p(o | s) is folded into every one, so a fully observed problem is the special case).

Compatible least squares (5.5.1): with psi = grad log pi(a | o), the weights w minimising
||w . psi - Q||_pi (eq. 5.11) solve G w = grad J, so regressing the returns on psi gives the
natural gradient directly (Kakade 2002, Theorem 1).

The policy is log-linear, pi(a | o) = softmax_a(theta . basis[o, a]). On the explicit model
the agent ascends with the exact J, grad J and G of a tabular softmax over observations; under
the reset model with REINFORCE's softmax policy (its features, episode sampler and Algorithm 1
gradient, rlbench_agent_shared.policy_gradient) and G estimated from the same episodes.
`reproduce_two_state` is the case study of 5.6 on Kakade's two-state MDP.

    rlbench run --problem kakade-two-state-v1 --access reset --budget 20000 -- \\
        python -m rlbench_agent_natural_policy_gradient
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

import rlbench
from rlbench.protocol.spaces import Discrete
from rlbench_agent_shared.policy_gradient import (
    EpisodeSampler,
    Features,
    Policy,
    reinforce_delta,
    softmax,
    step_baseline,
)

METRICS = ("finite-horizon", "start-state", "average")
ESTIMATORS = ("expected", "compatible", "path")
STEPS = ("fixed", "metric", "euclidean")


@dataclass
class Settings:
    metric: str = "start-state"
    """The Fisher metric: "finite-horizon" (Algorithm 3), "start-state" (Theorem 5.3.2) or, on
    the explicit model only, "average" (Theorem 5.3.1, with J the average reward)."""
    estimator: str = "expected"
    """Reset model, how G is estimated from the episodes (each unbiased): "expected" sums the
    policy's exact G_o over the observations visited, sum_t w_t G_{o_t} (5.3.1-5.3.2's
    E_{o_t}[G_o]); "path" is Algorithm 3, z z^T, whose cross terms psi_t psi_k^T (t != k) have
    mean 0 and a variance growing with T^2; "compatible" regresses the returns on
    psi_t = grad log pi(a_t | o_t) (5.5.1), its normal matrix being sum_t w_t psi_t psi_t^T. The
    last two see a rare action only when it is drawn, so near a deterministic policy they
    underestimate G along it and the natural step overshoots. "expected" and "path" invert G
    on the REINFORCE gradient (agents/reinforce, beta = 1)."""
    step: str = "metric"
    """Step rule: "fixed" theta += eta d; "metric" theta += eta d / max(1, sqrt(d^T G d)), a step
    of metric length at most eta (covariant, a trust region); "euclidean" theta += eta d / |d|."""
    learning_rate: float = 0.5
    """eta of the step rule."""
    ridge: float = 0.1
    """Added to G's diagonal before solving G d = grad J, times the mean of that diagonal: the
    softmax's metric is singular along the logits' shift and at unvisited observations, and a
    sampled G is noisy (the explicit model's exact G needs far less: try 1e-3)."""
    iterations: int = 200
    """Explicit model: natural gradient steps computed exactly from the tables."""
    episodes_per_update: int = 16
    """Reset model: episodes per step, for both the gradient and the metric."""
    instances: int = 16
    """Reset model: episodes run side by side."""
    horizon: int = 0
    """Reset model: the agent cuts episodes after this many steps (0: the problem's H)."""
    baseline: bool = True
    """Reset model: subtract agents/reinforce's step baseline from the returns."""
    greedy_evaluation: bool = False
    """Let the server score the most probable action instead of the stochastic policy."""
    seed: int = int(os.environ.get("RLBENCH_SEED", "0"))
    """Seed of the agent's own generator (the runner passes its --seed as RLBENCH_SEED)."""


# ---- the explicit model: exact J, grad J and G -----------------------------------------------------


@dataclass
class Model:
    """A tabular POMDP from the explicit tables (dense arrays)."""

    transition: np.ndarray  # P(s' | s, a), [S, A, S]
    reward: np.ndarray  # R(s, a), [S, A]
    start: np.ndarray  # [S]
    terminal: np.ndarray  # [S] bool: entering one ends the episode
    observe: np.ndarray  # p(o | s), [S, O]
    discount: float
    horizon: int

    @classmethod
    def from_tables(cls, tables: rlbench.Tables, discount: float, horizon: int) -> Model:
        s, a, o = tables.num_states, tables.num_actions, tables.num_observations
        transition, observe, start = np.zeros((s, a, s)), np.zeros((s, o)), np.zeros(s)
        t, ob = tables.transition, tables.observation
        np.add.at(transition, (t["state"], t["action"], t["next_state"]), t["probability"])
        np.add.at(observe, (ob["state"], ob["observation"]), ob["probability"])
        np.add.at(start, tables.start["state"], tables.start["probability"])
        return cls(
            transition,
            np.asarray(tables.reward, dtype=float),
            start,
            np.asarray(tables.terminal, dtype=bool),
            observe,
            discount,
            horizon,
        )


class Exact(NamedTuple):
    value: float  # J
    gradient: np.ndarray  # grad J, [n]
    fisher: np.ndarray  # G, [n, n]


def log_linear(basis: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """pi(a | o) = softmax_a(basis[o, a] . theta) and psi(o, a) = grad_theta log pi(a | o)."""
    pi = softmax(basis @ theta)
    return pi, basis - np.einsum("oa,oan->on", pi, basis)[:, None, :]


def tabular_basis(observations: int, actions: int) -> np.ndarray:
    """basis[o, a] = the unit vector of (o, a): theta is a table of logits W[o, a], flattened."""
    return np.eye(observations * actions).reshape(observations, actions, -1)


def policy_fisher(pi: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """G_o = sum_a pi(a|o) psi(o,a) psi(o,a)^T for each observation: [O, n, n]."""
    return np.einsum("oa,oan,oam->onm", pi, psi, psi)


def finite_horizon(model: Model, pi: np.ndarray, psi: np.ndarray, metric: str = "finite-horizon") -> Exact:
    """J = E[sum_{t<H} gamma^t r_t] from the start, its gradient sum_t gamma^t E[psi_t Q_t(s_t, a_t)]
    (3.2; Q_t the action value with H - t steps to go, which a memoryless policy makes a function
    of the state), and G = sum_t w_t E_{o_t}[G_o] with w_t = 1 (Algorithm 3) or gamma^t (5.3.2)."""
    horizon, gamma = model.horizon, model.discount
    acting = model.observe @ pi  # pi(a | s) = sum_o p(o|s) pi(a|o)
    going = model.transition * ~model.terminal  # an entered terminal state ends it
    q = np.zeros((horizon + 1, *model.reward.shape))
    for t in reversed(range(horizon)):
        q[t] = model.reward + gamma * going @ (acting * q[t + 1]).sum(axis=1)
    g_o, here = policy_fisher(pi, psi), model.start.copy()
    gradient, fisher = np.zeros(psi.shape[-1]), np.zeros((psi.shape[-1],) * 2)
    for t in range(horizon):
        gradient += gamma**t * np.einsum("s,so,oa,oan,sa->n", here, model.observe, pi, psi, q[t])
        fisher += (gamma**t if metric == "start-state" else 1.0) * np.einsum("o,onm->nm", here @ model.observe, g_o)
        here = np.einsum("s,sa,sat->t", here, acting, going)
    return Exact(float(model.start @ (acting * q[0]).sum(axis=1)), gradient, fisher)


def stationary(chain: np.ndarray) -> np.ndarray:
    """d with d P = d and sum d = 1 (unique for an ergodic chain, which the average-reward forms assume)."""
    n = len(chain)
    system = np.vstack([chain.T - np.eye(n), np.ones((1, n))])
    d = np.linalg.lstsq(system, np.r_[np.zeros(n), 1.0], rcond=None)[0]
    # Where d is 0 (a terminal state, never entered: the chain restarts instead) lstsq leaves round-off
    # of either sign, and a negative probability poisons sqrt(d) in exact_compatible.
    d = np.maximum(d, 0.0)
    return d / d.sum()


def differential(model: Model, pi: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """The stationary distribution d(s), the average reward J and the differential action values
    Q(s, a) = R(s, a) - J + sum_s' P(s'|s,a) h(s') of the policy as the trace model lives it:
    entering a terminal state restarts from the start distribution (the truncation at H is ignored)."""
    acting = model.observe @ pi
    ended = (model.transition * model.terminal).sum(axis=2, keepdims=True)
    restarting = model.transition * ~model.terminal + ended * model.start  # [S, A, S]
    chain = np.einsum("sa,sat->st", acting, restarting)
    d = stationary(chain)
    r = (acting * model.reward).sum(axis=1)
    value = float(d @ r)
    # h - P h = r - J with d . h = 0; least squares, since a saturated policy can make the chain reducible
    h = np.linalg.lstsq(np.eye(len(d)) - chain + np.outer(np.ones(len(d)), d), r - value, rcond=None)[0]
    return d, value, model.reward - value + restarting @ h


def average_reward(model: Model, pi: np.ndarray, psi: np.ndarray) -> Exact:
    """The infinite-horizon average reward J = sum_s d(s) r_pi(s) of the stationary policy, its
    gradient sum d(s) p(o|s) pi(a|o) psi(o,a) Q(s,a) (the policy gradient theorem 3.3.1 with the
    differential action value) and the metric of Theorem 5.3.1, E_d(o)[G_o]."""
    d, value, q = differential(model, pi)
    gradient = np.einsum("s,so,oa,oan,sa->n", d, model.observe, pi, psi, q)
    fisher = np.einsum("o,onm->nm", d @ model.observe, policy_fisher(pi, psi))
    return Exact(value, gradient, fisher)


def exact(model: Model, basis: np.ndarray, theta: np.ndarray, metric: str) -> Exact:
    pi, psi = log_linear(basis, theta)
    return average_reward(model, pi, psi) if metric == "average" else finite_horizon(model, pi, psi, metric)


def exact_compatible(model: Model, basis: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """5.5.1 from the tables: argmin_w sum_{s,o,a} d(s) p(o|s) pi(a|o) (w . psi(o,a) - Q(s,a))^2 under
    the stationary distribution, by weighted least squares; it equals G^-1 grad J (5.11)."""
    pi, psi = log_linear(basis, theta)
    d, _, q = differential(model, pi)
    weight = np.sqrt(np.einsum("s,so,oa->soa", d, model.observe, pi).ravel())
    rows = np.broadcast_to(psi[None], (len(d), *psi.shape)).reshape(-1, psi.shape[-1])
    targets = np.broadcast_to(q[:, None, :], (len(d), *pi.shape)).ravel()
    return np.linalg.lstsq(rows * weight[:, None], targets * weight, rcond=None)[0]


# ---- the natural step -------------------------------------------------------------------------------


def natural_direction(gradient: np.ndarray, fisher: np.ndarray, ridge: float) -> np.ndarray:
    """d = (G + ridge * mean(diag G) * I)^-1 grad J."""
    scale = max(float(np.mean(np.diag(fisher))), 1e-300)
    return np.linalg.solve(fisher + ridge * scale * np.eye(len(fisher)), gradient)


def step_size(direction: np.ndarray, fisher: np.ndarray, rule: str, learning_rate: float) -> float:
    """The multiple of `direction` that a step rule takes. "metric" is a trust region: the step
    eta d, shrunk to metric length eta when longer (dividing a near-zero direction by its length
    would blow round-off up into a step that flips a converged policy)."""
    if rule == "fixed":
        return learning_rate
    if rule == "metric":
        return learning_rate / max(1.0, np.sqrt(max(direction @ fisher @ direction, 0.0)))
    length = np.linalg.norm(direction)
    return learning_rate / length if length > 0 else 0.0


# ---- the reset model: the metric from sampled episodes ------------------------------------------------


def time_weights(length: int, metric: str, discount: float) -> np.ndarray:
    return discount ** np.arange(length) if metric == "start-state" else np.ones(length)


def path_fisher(psi: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Algorithm 3 on one path of score terms psi_t (flattened, [T, n]): z z^T for z = sum_t psi_t
    when every weight is 1, and in general sum_{t,k} w_max(t,k) psi_t psi_k^T (the path stopped at
    a random time with P(still going at t) = w_t: gamma^t gives Theorem 5.3.2's metric)."""
    u = np.cumsum(psi, axis=0)
    cross = np.einsum("t,tn,tm->nm", weights, psi, u)
    return cross + cross.T - np.einsum("t,tn,tm->nm", weights, psi, psi)


def observation_fisher(phi: np.ndarray, probabilities: np.ndarray) -> np.ndarray:
    """G_o of the softmax policy at each row: E_a[psi psi^T] = (phi phi^T) kron (diag pi - pi pi^T), [T, n, n]."""
    spread = np.einsum("ta,ab->tab", probabilities, np.eye(probabilities.shape[1])) - np.einsum(
        "ta,tb->tab", probabilities, probabilities
    )
    outer = np.einsum("tf,tg,tab->tfagb", phi, phi, spread)
    n = phi.shape[1] * probabilities.shape[1]
    return outer.reshape(len(phi), n, n)


def sampled_metric(episodes, metric: str, discount: float, form: str) -> np.ndarray:
    """The mean over episodes of an unbiased estimate of the finite-horizon or start-state G:
    Algorithm 3's path form ("path"), sum_t w_t psi_t psi_t^T ("steps"), or sum_t w_t G_{o_t}
    ("expected"); the last two are the forms the proofs of Theorems 5.3.1 and 5.3.2 reach once
    the cross terms' zero mean is used, and the last also averages over the action exactly."""
    total: np.ndarray | float = 0.0
    for episode in episodes:
        psi = episode.scores().reshape(len(episode.rewards), -1)
        w = time_weights(len(psi), metric, discount)
        if form == "path":
            total = total + path_fisher(psi, w)
        elif form == "steps":
            total = total + np.einsum("t,tn,tm->nm", w, psi, psi)
        else:
            total = total + np.tensordot(w, observation_fisher(episode.phi, episode.probabilities), axes=1)
    return np.asarray(total / len(episodes))  # an array once an episode was added (there always is one)


def compatible_weights(episodes, metric: str, discount: float, baseline: np.ndarray | None, ridge: float) -> np.ndarray:
    """5.5.1 from samples: least squares of the return on psi_t = grad log pi(a_t | o_t), each step
    weighted by w_t, the target being (sum_{t'>=t} gamma^t' r_t' - B_t) / w_t. Its normal equations are
    (sum w_t psi psi^T) w = the REINFORCE gradient: the per-step estimate of G inverted on it."""
    psis, credits, step_weights = [], [], []
    for episode in episodes:
        psi = episode.scores().reshape(len(episode.rewards), -1)
        credit = np.cumsum((discount ** np.arange(len(psi)) * episode.rewards)[::-1])[::-1]
        if baseline is not None:
            credit = credit - baseline[: len(psi)]
        w = time_weights(len(psi), metric, discount)
        psis.append(psi)
        credits.append(credit / w)
        step_weights.append(w)
    rows, targets, weights = np.vstack(psis), np.concatenate(credits), np.concatenate(step_weights) / len(episodes)
    root = np.sqrt(weights)
    gram_scale = max(float(np.mean((rows**2 * weights[:, None]).sum(axis=0))), 1e-300)
    damping = np.sqrt(ridge * gram_scale) * np.eye(rows.shape[1])
    system = np.vstack([rows * root[:, None], damping])
    return np.linalg.lstsq(system, np.r_[targets * root, np.zeros(rows.shape[1])], rcond=None)[0]


# ---- the agent ---------------------------------------------------------------------------------------


def explicit_ascent(session: rlbench.Session, settings: Settings) -> tuple[np.ndarray, str]:
    """Natural gradient ascent on the tabular softmax W[o, a], every quantity exact from the tables."""
    model = Model.from_tables(session.tables(), session.discount, session.horizon)
    basis = tabular_basis(model.observe.shape[1], model.reward.shape[1])
    theta = np.zeros(basis.shape[-1])
    for _ in range(settings.iterations):
        found = exact(model, basis, theta, settings.metric)
        d = natural_direction(found.gradient, found.fisher, settings.ridge)
        theta = theta + step_size(d, found.fisher, settings.step, settings.learning_rate) * d
    value = exact(model, basis, theta, settings.metric).value
    summary = f"{settings.iterations} exact natural steps, J = {value:.6f} ({settings.metric})"
    return theta.reshape(basis.shape[:2]), summary


def sampled_ascent(session: rlbench.Session, policy: Policy, settings: Settings, rng) -> str:
    """Natural gradient ascent from episodes under the reset model, until the budget runs out."""
    if settings.metric == "average":
        raise SystemExit(
            "natural-policy-gradient: the average-reward metric needs the explicit model; "
            "under reset use finite-horizon or start-state"
        )
    horizon = min(settings.horizon or session.horizon, session.horizon)
    sampler = EpisodeSampler(session, policy, horizon, rng)
    baseline, updates = None, 0
    while not sampler.exhausted:
        episodes = sampler.collect(settings.episodes_per_update)
        if not episodes:
            break
        if settings.estimator == "compatible":
            fisher = sampled_metric(episodes, settings.metric, session.discount, "steps")
            d = compatible_weights(episodes, settings.metric, session.discount, baseline, settings.ridge)
        else:
            fisher = sampled_metric(episodes, settings.metric, session.discount, settings.estimator)
            gradient = np.mean([reinforce_delta(e, session.discount, 1.0, baseline) for e in episodes], axis=0)
            d = natural_direction(gradient.ravel(), fisher, settings.ridge)
        policy.weights += step_size(d, fisher, settings.step, settings.learning_rate) * d.reshape(policy.weights.shape)
        updates += 1
        if settings.baseline:
            baseline = step_baseline(episodes, session.discount, 1.0, horizon)
    return f"natural gradient ({settings.estimator}, {settings.metric}): {updates} updates, {session.used} samples"


def check(settings: Settings) -> None:
    for name, allowed in (("metric", METRICS), ("estimator", ESTIMATORS), ("step", STEPS)):
        if getattr(settings, name) not in allowed:
            raise SystemExit(
                f"natural-policy-gradient: --{name} is one of {', '.join(allowed)}, not {getattr(settings, name)!r}"
            )
    if (
        min(settings.iterations, settings.episodes_per_update, settings.instances) < 1
        or settings.horizon < 0
        or settings.learning_rate <= 0
        or settings.ridge < 0
    ):
        raise SystemExit(
            "natural-policy-gradient: --iterations, --episodes-per-update, --instances and "
            "--learning-rate must be positive, --horizon and --ridge at least 0"
        )


def main(settings: Settings) -> None:
    check(settings)
    rng = np.random.default_rng(settings.seed)
    access = os.environ.get(rlbench.client.ACCESS_VARIABLE)
    with rlbench.connect(instances=settings.instances if access == "reset" else 1) as session:
        if not isinstance(session.action_space, Discrete):
            raise SystemExit(f"natural-policy-gradient: needs Discrete actions, not {session.action_space}")
        policy = Policy(Features(session.observation_space), session.action_space.n)
        if session.access == "explicit":
            if not isinstance(session.observation_space, Discrete):
                raise SystemExit("natural-policy-gradient: the explicit model needs Discrete observations")
            policy.weights, summary = explicit_ascent(session, settings)
        elif session.access == "reset":
            summary = sampled_ascent(session, policy, settings, rng)
        else:
            raise SystemExit(f"natural-policy-gradient: runs under the explicit or reset model, not {session.access}")
        start = session.action_space.start
        record = session.evaluate_batch(
            lambda observations, episodes, step: policy.act(observations, rng, settings.greedy_evaluation) + start
        )
    print(f"{summary}: server score {record['score']:.4f} on {record['problem']}")
