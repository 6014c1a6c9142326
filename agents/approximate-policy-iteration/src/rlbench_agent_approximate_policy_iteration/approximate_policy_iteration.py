"""Rollout-based approximate policy iteration on the reset model (the comparison of thesis ch. 7).

The agent may only reset episodes to the start distribution and step them; the state stays
hidden and it acts on observations. Each iteration k improves a stationary policy pi_k:

  1. Q samples by exploration starts along the path: run episodes of pi_k from reset; in each,
     the action at one uniformly random step tau < T is replaced by a uniformly random action
     a. The discounted return from tau to the episode's end (pi_k acts after tau) is an
     unbiased sample of Q^pi_k(s_tau, a), labelled with the observation o_tau.
  2. Fit Q~(o, a): for Discrete observations the average of the samples per (o, a); for Box
     observations ridge regression per action on Gaussian radial-basis features.
  3. pi_{k+1}(o) = argmax_a Q~(o, a). Where (o, pi_k(o)) has no sample there is nothing to
     compare with, and pi_{k+1}(o) = pi_k(o).

It stops after `iterations`, when the policy stops changing, or when the budget runs out. It
keeps the policy whose episodes in step 1 scored best (mean discounted return from the start,
the one random action included), and the server scores that one.

On a POMDP no deterministic memoryless policy may be good (on McCallum's maze the best scores
-121, uniform actions -83). `--epsilon` makes the policy acted and scored epsilon-greedy over
Q~ (soft policy iteration); then all actions occur after tau too, and `--every-step` takes
every step after tau as a Q sample as well (from tau on, the episode follows pi_k).

    rlbench run --problem kakade-two-state-v1 --access reset --budget 20000 \\
        -- python -m rlbench_agent_approximate_policy_iteration
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

import rlbench

Policy = Callable[[np.ndarray], np.ndarray]  # a batch of observations -> a batch of action indices


@dataclass
class Settings:
    iterations: int = 30
    """Most policy-improvement steps; it stops earlier when the policy stops changing."""
    episodes_per_iteration: int = 32
    """Episodes of pi_k per iteration; each gives one Q sample, or none if it ends before its tau."""
    instances: int = 32
    """Episodes run side by side, one round trip per step for all (the server's welcome decides)."""
    features: int = 7
    """Box observations: radial-basis centres per observation dimension, on a grid (features^d)."""
    ridge: float = 1.0
    """Box observations: ridge penalty of the per-action least squares; shrinks Q~ to the mean return."""
    epsilon: float = 0.0
    """Probability of a uniformly random action in the policy acted and scored (0: pi_k itself)."""
    every_step: bool = False
    """Also take the return from each step t > tau as a sample of Q^pi_k(s_t, a_t)."""
    seed: int = int(os.environ.get("RLBENCH_SEED", "0"))
    """Seed of the agent's own generator (the runner passes its --seed as RLBENCH_SEED)."""


@dataclass
class Samples:
    """One iteration's data: Q samples (o, a, return from there) and each episode's score."""

    observations: np.ndarray
    actions: np.ndarray
    returns: np.ndarray
    scores: np.ndarray  # discounted return from the start, one per episode


def returns_along(path: list[tuple], discount: float) -> list[tuple]:
    """[(o_t, a_t, G_t)] for a path [(o_t, a_t, r_t)] that runs to the episode's end."""
    out, tail = [], 0.0
    for o, a, r in reversed(path):
        tail = r + discount * tail
        out.append((o, a, tail))
    return out[::-1]


def collect(
    session: rlbench.Session, policy: Policy, episodes: int, every_step: bool, rng: np.random.Generator
) -> Samples:
    """Run `episodes` episodes of `policy`, each with a uniformly random action at a uniform step tau.

    The instances step together. One whose episode ends is reset at once; once `episodes` have
    started it runs filler episodes, not recorded, until the last counted one ends (keeping the
    first episodes to end would favour short ones). A call the budget cannot pay for raises
    BudgetExhausted before it is sent (`Session.afford`; resets cost one sample per instance, steps one each).
    """
    n, discount = session.instances, session.discount
    action_space = session.action_space
    if not isinstance(action_space, rlbench.Discrete):
        raise ValueError(f"approximate policy iteration needs Discrete actions, not {action_space}")
    samples, scores = [], []
    session.afford(n)
    _, o = session.reset_batch()
    counted = np.arange(n) < episodes  # this instance's episode is one of the `episodes`
    started = int(counted.sum())
    t, tau, from_start = np.zeros(n, dtype=np.int64), rng.integers(session.horizon, size=n), np.zeros(n)
    paths: list[list] = [[] for _ in range(n)]  # (o_t, a_t, r_t) for t >= tau, per instance
    while counted.any():
        a = policy(o)
        explore = t == tau
        a[explore] = rng.integers(action_space.n, size=int(explore.sum()))
        session.afford(n)
        step = session.step_batch(a + action_space.start)
        from_start += discount**t * step.rewards
        for i in np.flatnonzero(t >= tau):
            paths[i].append((o[i], a[i], step.rewards[i]))
        t, o = t + 1, step.observations.copy()
        ended = np.flatnonzero(step.terminated | step.truncated)
        for i in ended[counted[ended]]:
            scores.append(from_start[i])
            samples += returns_along(paths[i], discount)[: None if every_step else 1]  # [] if it ended before tau
        fresh = ended[: max(episodes - started, 0)]
        counted[ended], counted[fresh], started = False, True, started + len(fresh)
        if ended.size and counted.any():
            session.afford(len(ended))
            _, o[ended] = session.reset_batch(ended)
            t[ended], tau[ended], from_start[ended] = 0, rng.integers(session.horizon, size=ended.size), 0
            for i in ended:
                paths[i] = []
    observations, actions, returns = (np.array(column) for column in zip(*samples)) if samples else ([], [], [])
    return Samples(np.array(observations), np.array(actions, dtype=np.int64), np.array(returns), np.array(scores))


def tabular_q(samples: Samples, observations_n: int, actions_n: int) -> tuple[np.ndarray, np.ndarray]:
    """Q~(o, a): the average of the samples at (o, a), and how many there were."""
    sums, counts = np.zeros((observations_n, actions_n)), np.zeros((observations_n, actions_n))
    np.add.at(sums, (samples.observations, samples.actions), samples.returns)
    np.add.at(counts, (samples.observations, samples.actions), 1)
    return sums / np.maximum(counts, 1), counts


def table_policy(table: np.ndarray, start: int) -> Policy:
    """The policy that looks up the action of observation o at table[o - start]."""
    return lambda observations: table[observations - start]


def improve_table(table: np.ndarray, samples: Samples, actions_n: int) -> np.ndarray:
    """pi_{k+1}(o) = argmax of Q~(o, .) over the sampled actions; pi_k(o) where (o, pi_k(o)) has no sample."""
    q, counts = tabular_q(samples, len(table), actions_n)
    q[counts == 0] = -np.inf
    compared = counts[np.arange(len(table)), table] > 0
    return np.where(compared, q.argmax(axis=1), table)


class RadialBasis:
    """Gaussian bumps on a grid of `features` centres per dimension over [low, high], and a constant."""

    def __init__(self, low: np.ndarray, high: np.ndarray, features: int):
        axes = [np.linspace(lo, hi, features) for lo, hi in zip(low, high)]
        self.centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(low))
        self.width = np.maximum(high - low, 1e-9) / max(features - 1, 1)

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        z = (observations.reshape(len(observations), 1, -1) - self.centres) / self.width
        return np.hstack([np.exp(-0.5 * (z**2).sum(axis=-1)), np.ones((len(observations), 1))])


def fit_linear_q(samples: Samples, space: rlbench.Box, actions_n: int, features: int, ridge: float) -> Policy:
    """Ridge regression of the returns on radial-basis features, per action: the greedy policy of Q~.

    Unbounded sides of the box are cut at the range of the observations sampled. The targets are
    centred on their mean, so the penalty pulls every action's Q~ toward the same value.
    """
    seen = samples.observations.reshape(len(samples.observations), -1)
    low, high = space.low.reshape(-1).astype(float), space.high.reshape(-1).astype(float)
    basis = RadialBasis(
        np.where(np.isfinite(low), low, seen.min(axis=0)), np.where(np.isfinite(high), high, seen.max(axis=0)), features
    )
    phi, targets = basis(samples.observations), samples.returns - samples.returns.mean()
    weights = np.zeros((phi.shape[1], actions_n))
    for a in range(actions_n):
        x, y = phi[samples.actions == a], targets[samples.actions == a]
        weights[:, a] = np.linalg.solve(x.T @ x + ridge * np.eye(phi.shape[1]), x.T @ y)
    return lambda observations: (basis(observations) @ weights).argmax(axis=1)


def epsilon_greedy(policy: Policy, epsilon: float, actions_n: int, rng: np.random.Generator) -> Policy:
    def act(observations: np.ndarray) -> np.ndarray:
        actions = policy(observations)
        random = rng.random(len(actions)) < epsilon
        actions[random] = rng.integers(actions_n, size=int(random.sum()))
        return actions

    return act if epsilon > 0 else policy


def main(settings: Settings) -> None:
    rng = np.random.default_rng(settings.seed)
    with rlbench.connect(instances=settings.instances) as session:
        space = session.observation_space
        action_space = session.action_space
        if not isinstance(action_space, rlbench.Discrete):
            raise ValueError(f"approximate policy iteration needs Discrete actions, not {action_space}")
        actions_n, actions_start = action_space.n, action_space.start
        if isinstance(space, rlbench.Discrete):
            table = np.zeros(space.n, dtype=np.int64)  # pi_0: the first action everywhere
            policy: Policy = table_policy(table, space.start)
        elif isinstance(space, rlbench.Box):
            policy = lambda observations: np.zeros(len(observations), dtype=np.int64)
        else:
            raise ValueError(f"approximate policy iteration needs Discrete or Box observations, not {space}")
        best, best_score, iteration = policy, -np.inf, 0
        for _ in range(settings.iterations):
            acting = epsilon_greedy(policy, settings.epsilon, actions_n, rng)
            try:
                samples = collect(session, acting, settings.episodes_per_iteration, settings.every_step, rng)
            except rlbench.BudgetExhausted:
                break  # the episodes cut short are dropped, and so is the unfinished iteration
            if samples.scores.mean() > best_score:
                best, best_score = policy, samples.scores.mean()
            if not len(samples.returns):
                break
            if isinstance(space, rlbench.Discrete):
                indexed = replace(samples, observations=samples.observations - space.start)
                table = improve_table(table, indexed, actions_n)
                improved = table_policy(table, space.start)
            else:
                improved = fit_linear_q(samples, space, actions_n, settings.features, settings.ridge)
            if np.array_equal(improved(samples.observations), policy(samples.observations)):
                break  # the policy stopped changing
            policy = improved
        final = epsilon_greedy(best, settings.epsilon, actions_n, rng)
        record = session.evaluate_batch(lambda observations, episodes, step: final(observations) + actions_start)
    print(
        f"approximate policy iteration ({iteration} iterations, best on-policy score {best_score:.4f}): "
        f"server score {record['score']:.4f} on {record['problem']}"
    )
