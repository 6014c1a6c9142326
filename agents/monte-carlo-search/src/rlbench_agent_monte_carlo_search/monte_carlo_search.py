"""Crude Monte-Carlo policy search with a Hoeffding race and common random numbers (thesis 11.1.1).

The policy class is finite: stationary, deterministic, memoryless maps pi(o) = a from a
Discrete observation to a Discrete action. Crude Monte Carlo estimates each candidate's value
V(pi) = E[sum_t gamma^t r_t] from rollouts, which reduces policy search to an n-armed bandit:

  1. a probe (a few episodes of random actions) finds the observations a policy acts on; the
     others, such as a goal whose entry ends the episode, keep action 0;
  2. the candidates are all |A|^|O| maps of those observations, or `max_policies` drawn at random;
  3. in rounds, every surviving candidate plays `episodes_per_round` more episodes, all of them
     in one batch: one round trip per time step;
  4. a Hoeffding race [Maron and Moore 1993] drops a candidate once its upper bound falls below
     the best lower bound. Returns lie in a range of width R = (r_max - r_min) sum_{t<H} gamma^t,
     and with a union bound over the n candidates and K rounds, after m episodes each
         |mean - V| <= R sqrt(log(2 n K / delta) / (2 m));
  5. under the seeded-generative model episode j of every candidate uses the same seeds, its
     start and its step t alike (PEGASUS: common random numbers). The race then also compares
     each candidate with the leader on the paired differences D = G_leader - G, episode by
     episode, with the empirical-Bernstein bound (Audibert, Munos and Szepesvari 2009)
         |mean D - E D| <= sqrt(2 V log(3/delta') / m) + 3 R' log(3/delta') / m,
     V the empirical variance of D, R' = 2R its range, delta' = delta / (n K): small when the
     two candidates' returns move together, which is what common random numbers buy;
  6. the survivor with the best mean is scored by the server.

    rlbench run --problem hallway-maze-v1 --access seeded-generative --budget 3000000 \
        -- python -m rlbench_agent_monte_carlo_search
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass

import numpy as np

import rlbench
from rlbench.protocol.spaces import Discrete


@dataclass
class Settings:
    max_policies: int = 256
    """Enumerate all |A|^|O| maps when there are at most this many, else draw this many at random."""
    episodes_per_round: int = 10
    """Episodes each surviving candidate adds in one round of the race."""
    max_rounds: int = 20
    """The race ends after this many rounds, however many candidates survive (K above)."""
    delta: float = 0.05
    """Probability that the race drops the best candidate (split over the two tests under CRN)."""
    race: str = "hoeffding"
    """"hoeffding": drop non-contenders after every round; "none": every candidate plays every round."""
    probe_episodes: int = 20
    """Episodes of uniformly random actions played first, to find the observations a policy acts
    on (never more than a tenth of what the budget pays for)."""
    instances: int = 10
    """Parallel episodes under the reset model (one `step` advances them all); as many as
    `episodes_per_round`, so that a round's episodes fill the instances."""
    seed: int = int(os.environ.get("RLBENCH_SEED", "0"))
    """Seed of the probe, the candidates and the common random numbers (the runner's --seed)."""


@dataclass
class Outcome:
    policy: np.ndarray  # the chosen map: action per observation
    candidates: int
    survivors: int
    means: np.ndarray  # each candidate's mean return over the episodes it played
    played: np.ndarray  # episodes each candidate played
    spent: int  # samples used, probe included


def episode_seeds(seed: int, episodes: np.ndarray, horizon: int) -> np.ndarray:
    """Seeds [i, t] for episode numbers `episodes`: column 0 draws the start, column t + 1 step t.
    Equal episode numbers get equal seeds, whichever candidate plays them (common random numbers)."""
    table = {
        k: np.random.SeedSequence([seed, int(k)]).generate_state(horizon + 1, np.uint64) for k in np.unique(episodes)
    }
    return np.stack([table[k] for k in episodes])


def simulate(session, act, who, episodes, seed):
    """(Seeded) generative model: one episode of candidate who[i] for each i, all in lockstep;
    act(who, observations) -> actions. Returns the discounted returns, the observations acted
    on, and the samples spent."""
    seeded = session.access == "seeded-generative"
    seeds = episode_seeds(seed, episodes, session.horizon) if seeded else None
    states, observations = (
        session.start_batch(seeds=seeds[:, 0]) if seeds is not None else session.start_batch(len(who))
    )
    returns, acted, spent = np.zeros(len(who)), np.zeros(session.observation_space.n, bool), len(who)
    running = np.arange(len(who))
    for t in range(session.horizon):
        if len(running) == 0:
            break
        acted[observations] = True
        batch = session.sample_batch(
            states, act(who[running], observations), seeds[running, t + 1] if seeds is not None else None
        )
        spent += len(running)
        returns[running] += session.discount**t * batch.rewards
        going = ~batch.terminal
        running, states, observations = running[going], batch.states[going], batch.observations[going]
    return returns, acted, spent


def play(session, act, who):
    """Reset model: the same, on `session.instances` parallel instances. An instance whose episode
    ends takes the next i; once none is left it idles (action 0, paid for) until the last ends."""
    n = session.instances
    returns, acted = np.zeros(len(who)), np.zeros(session.observation_space.n, bool)
    queue = iter(range(len(who)))
    job = np.array([next(queue, -1) for _ in range(n)])  # the i each instance plays, -1 when idle
    clock = np.zeros(n, dtype=np.int64)
    observations = session.reset_batch()[1].copy()
    spent = n
    while (job >= 0).any():
        busy = job >= 0
        acted[observations[busy]] = True
        actions = np.zeros(n, dtype=np.int64)
        actions[busy] = act(who[job[busy]], observations[busy])
        step = session.step_batch(actions)
        spent += n
        returns[job[busy]] += session.discount ** clock[busy] * step.rewards[busy]
        clock += 1
        observations = step.observations.copy()
        ended = np.flatnonzero(step.terminated | step.truncated)
        job[ended] = [next(queue, -1) for _ in ended]
        clock[ended] = 0
        if len(ended) and (job >= 0).any():
            observations[ended] = session.reset_batch(ended)[1]
            spent += len(ended)
    return returns, acted, spent


def rollouts(session, policies, who, episodes, seed):
    """Episode episodes[i] of candidate who[i] for each i; `policies` is a table [candidate, o] or `act`."""
    act = policies if callable(policies) else lambda who, observations: policies[who, observations]
    if session.access == "reset":
        return play(session, act, who)
    return simulate(session, act, who, episodes, seed)


def affordable(session, remaining: int) -> int:
    """How many episodes `remaining` samples surely pay for, each running to the horizon."""
    idle = 2 * session.instances if session.access == "reset" else 0  # play()'s idle instances
    return max(0, remaining // (session.horizon + 1) - idle)


def candidate_policies(acted, num_actions, max_policies, rng) -> np.ndarray:
    """Maps [candidate, o] over the observations acted on (action 0 elsewhere): all, or a random few."""
    free = np.flatnonzero(acted)
    if num_actions ** len(free) <= max_policies:
        maps = np.array(list(itertools.product(range(num_actions), repeat=len(free))), dtype=np.int64)
    else:  # distinct maps in the order first drawn: a uniform sample without replacement
        draws = rng.integers(num_actions, size=(2 * max_policies, len(free)))
        maps = draws[np.sort(np.unique(draws, axis=0, return_index=True)[1])[:max_policies]]
    policies = np.zeros((len(maps), len(acted)), dtype=np.int64)
    policies[:, free] = maps.reshape(len(maps), len(free))
    return policies


def contenders(returns, width, n, rounds, delta, paired) -> np.ndarray:
    """Which rows of returns[candidate, episode] stay in the race; `width` is R."""
    m = returns.shape[1]
    means = returns.mean(axis=1)
    half = width * np.sqrt(np.log(2 * n * rounds / delta) / (2 * m))
    keep = means + half >= (means - half).max()
    if paired:
        log = np.log(3 * n * rounds / delta)
        d = returns[means.argmax()] - returns  # the leader minus each candidate, on the same episodes
        keep &= d.mean(axis=1) <= np.sqrt(2 * d.var(axis=1) * log / m) + 3 * (2 * width) * log / m
    return keep


def race(session, policies, settings: Settings, spent: int = 0) -> Outcome:
    """Rounds of rollouts over the surviving candidates, until one is left, the budget runs low,
    or `max_rounds`; then the survivor with the best mean."""
    if settings.race not in ("hoeffding", "none"):
        raise ValueError(f"race must be 'hoeffding' or 'none', not {settings.race!r}")
    n, rounds, crn = len(policies), settings.max_rounds, session.access == "seeded-generative"
    width = (session.reward_range[1] - session.reward_range[0]) * sum(
        session.discount**t for t in range(session.horizon)
    )
    returns = np.zeros((n, settings.episodes_per_round * rounds))
    alive, m = np.arange(n), 0  # survivors all played episodes 0 .. m-1
    played = np.zeros(n, dtype=np.int64)
    for _ in range(rounds):
        k = min(settings.episodes_per_round, affordable(session, session.budget - spent) // len(alive))
        if len(alive) == 1 or k == 0:
            break
        who, episodes = np.repeat(alive, k), np.tile(np.arange(m, m + k), len(alive))
        returns[who, episodes], _, cost = rollouts(session, policies, who, episodes, settings.seed)
        spent, m = spent + cost, m + k
        played[alive] = m
        if settings.race == "hoeffding":
            alive = alive[contenders(returns[alive, :m], width, n, rounds, settings.delta / (1 + crn), crn)]
    means = returns.sum(axis=1) / np.maximum(played, 1)
    best = alive[means[alive].argmax()]
    return Outcome(policies[best], n, len(alive), means, played, spent)


def search(session, settings: Settings) -> Outcome:
    """Probe, draw the candidates, keep as many as the budget can race, race them."""
    if not (
        isinstance(session.observation_space, Discrete)
        and isinstance(session.action_space, Discrete)
        and session.observation_space.start == session.action_space.start == 0
    ):
        raise SystemExit("monte-carlo-search needs Discrete observations and actions numbered from 0")
    # Two streams, so that the candidates are the same under every access model, whatever the probe drew.
    probing, drawing = (np.random.default_rng([settings.seed, stream]) for stream in (0, 1))
    observations, actions = session.observation_space.n, session.action_space.n
    k = min(settings.probe_episodes, affordable(session, session.budget) // 10)
    acted, spent = np.ones(observations, bool), 0
    if k:  # a random walk sees more observations than any one map would

        def uniform(who, seen):
            return probing.integers(actions, size=len(seen))

        _, acted, spent = rollouts(session, uniform, np.zeros(k, np.int64), 2**32 + np.arange(k), settings.seed)
    policies = candidate_policies(acted, actions, settings.max_policies, drawing)
    # As many as one full round pays for; on a tight budget, sqrt(episodes) of them balances
    # the number of candidates against the episodes each one gets.
    episodes = affordable(session, session.budget - spent)
    fits = max(1, episodes // settings.episodes_per_round, math.isqrt(episodes))
    if len(policies) > fits:
        policies = policies[np.sort(drawing.permutation(len(policies))[:fits])]
    return race(session, policies, settings, spent)


def main(settings: Settings) -> None:
    access = os.environ.get("RLBENCH_ACCESS")
    with rlbench.connect(instances=settings.instances if access == "reset" else 1) as session:
        outcome = search(session, settings)
        record = session.evaluate_batch(lambda observations, episodes, step: outcome.policy[observations])
    print(
        f"monte-carlo-search ({session.access}, race {settings.race}): server score {record['score']:.4f} "
        f"on {record['problem']}; {outcome.candidates} candidates, {outcome.survivors} survivors, "
        f"{record['samples_used']} samples used; policy {outcome.policy.tolist()}"
    )
