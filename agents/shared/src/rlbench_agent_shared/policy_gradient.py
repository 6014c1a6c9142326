"""REINFORCE's softmax policy linear in features of the observation, its episodes under the reset
model, and Algorithm 1's estimate of the gradient from them (thesis ch. 3; the derivation is in
rlbench_agent_reinforce.reinforce). The reinforce agent ascends the estimate; the natural policy
gradient inverts its Fisher metric on it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

import rlbench
from rlbench.protocol.spaces import Box, Discrete


class Features:
    """phi(o): one-hot for a Discrete observation; for a bounded Box, (2x - 1, 1) with x scaled
    to [0, 1], or Gaussian bumps on a grid over [0, 1]^d and a constant."""

    def __init__(self, space, centres_per_dimension: int = 0):
        self.space = space
        if isinstance(space, Discrete):
            self.size = space.n
            return
        if not (isinstance(space, Box) and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise SystemExit(
                f"reinforce: no features for the observation space {space} "
                "(a Discrete space or a bounded Box is needed)"
            )
        if centres_per_dimension < 0:
            raise SystemExit("reinforce: --centres-per-dimension must be 0 or more")
        low, high = space.low.ravel().astype(float), space.high.ravel().astype(float)
        self.low, self.width = low, np.where(high > low, high - low, 1.0)
        grid = np.linspace(0.0, 1.0, centres_per_dimension)
        self.centres = (
            np.stack(np.meshgrid(*[grid] * len(low), indexing="ij"), -1).reshape(-1, len(low))
            if centres_per_dimension
            else None
        )
        self.bump = 1.0 / max(centres_per_dimension - 1, 1)
        self.size = (len(low) if self.centres is None else len(self.centres)) + 1

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        if isinstance(self.space, Discrete):
            return np.eye(self.size)[np.asarray(observations) - self.space.start]
        x = (np.asarray(observations, dtype=float).reshape(len(observations), -1) - self.low) / self.width
        if self.centres is None:
            return np.hstack([2 * x - 1, np.ones((len(x), 1))])
        bumps = np.exp(-((x[:, None, :] - self.centres) ** 2).sum(-1) / (2 * self.bump**2))
        return np.hstack([bumps, np.ones((len(x), 1))])


def softmax(logits: np.ndarray) -> np.ndarray:
    shifted = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return shifted / shifted.sum(axis=-1, keepdims=True)


def scores(phi: np.ndarray, actions: np.ndarray, probabilities: np.ndarray) -> np.ndarray:
    """grad_W log pi(a_i | o_i) = phi_i (e_{a_i} - pi(. | o_i))^T for each row i: [N, F, A]."""
    chosen = np.eye(probabilities.shape[-1])[actions] - probabilities
    return phi[:, :, None] * chosen[:, None, :]


class Policy:
    """The softmax policy pi(a | o) = softmax(phi(o) W)_a, W of shape [features, actions]."""

    def __init__(self, features: Features, actions: int):
        self.features = features
        self.weights = np.zeros((features.size, actions))

    def probabilities(self, observations: np.ndarray) -> np.ndarray:
        return softmax(self.features(observations) @ self.weights)

    def act(self, observations: np.ndarray, rng: np.random.Generator, greedy: bool = False) -> np.ndarray:
        p = self.probabilities(observations)
        return p.argmax(axis=1) if greedy else draw(p, rng)


def draw(probabilities: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action index per row of action probabilities."""
    cumulative = probabilities.cumsum(axis=1)
    return np.minimum(
        (cumulative < rng.random((len(probabilities), 1)) * cumulative[:, -1:]).sum(axis=1), probabilities.shape[1] - 1
    )


@dataclass
class Episode:
    """One episode as the policy lived it: enough to compute every score term afterwards."""

    phi: np.ndarray  # phi(o_t), [T, F]
    actions: np.ndarray  # a_t as indices 0 .. A-1, [T]
    probabilities: np.ndarray  # pi(. | o_t) under the weights that acted, [T, A]
    rewards: np.ndarray  # r_t, [T]

    def scores(self) -> np.ndarray:
        return scores(self.phi, self.actions, self.probabilities)


class Scored(Protocol):
    """What Algorithm 1 reads of an episode: an Episode, or tetris_gradient's Game."""

    @property
    def rewards(self) -> np.ndarray: ...

    def scores(self) -> np.ndarray: ...


class EpisodeSampler:
    """Episodes of a Policy on all the session's instances under the reset model.

    An instance whose episode ends (terminated, truncated, or cut at `horizon`) is reset and
    starts its next episode at once, with the policy's weights at that moment; each episode
    keeps the weights it began with, so its score terms are those of the policy that drew it
    (the episodes in flight at an update finish with older weights). It never asks for more
    samples than the session has left (`Session.remaining`, which checkpoints spend too).
    """

    def __init__(self, session: rlbench.Session, policy: Policy, horizon: int, rng: np.random.Generator):
        self.session, self.policy, self.rng = session, policy, rng
        self.horizon = horizon
        self.exhausted = False
        self.acting: np.ndarray | None = None  # weights of each instance's running episode [N, F, A]
        self.observations: np.ndarray | None = None
        self.paths: list[list] = [[] for _ in range(session.instances)]

    def _start(self, instances: np.ndarray) -> bool:
        if len(instances) + self.session.instances > self.session.remaining:
            self.exhausted = True  # no budget for the resets and one step more
            return False
        _, observations = self.session.reset_batch(instances)
        if self.observations is None or self.acting is None:  # both are set on the first start
            self.observations = np.array(observations)
            self.acting = np.repeat(self.policy.weights[None], len(instances), axis=0)
        else:
            self.observations[instances] = observations
            self.acting[instances] = self.policy.weights
        for i in instances:
            self.paths[i] = []
        return True

    def collect(self, count: int) -> list[Episode]:
        """At least `count` finished episodes, or fewer once the budget runs out (`exhausted`)."""
        n = self.session.instances
        done: list[Episode] = []
        if self.observations is None and not self._start(np.arange(n)):
            return done
        assert self.observations is not None and self.acting is not None  # _start set them
        space = self.session.action_space
        assert isinstance(space, Discrete)  # a softmax over actions: the agents refuse other spaces
        while len(done) < count:
            if n > self.session.remaining:
                self.exhausted = True
                break
            phi = self.policy.features(self.observations)
            p = softmax(np.einsum("nf,nfa->na", phi, self.acting))
            a = draw(p, self.rng)
            step = self.session.step_batch(a + space.start)
            for i in range(n):
                self.paths[i].append((phi[i], a[i], p[i], step.rewards[i]))
            self.observations = np.array(step.observations)
            cut = np.array([len(path) >= self.horizon for path in self.paths])
            ended = np.flatnonzero(step.terminated | step.truncated | cut)
            for i in ended.tolist():
                phis, actions, probabilities, rewards = zip(*self.paths[i])
                done.append(Episode(np.array(phis), np.array(actions), np.array(probabilities), np.array(rewards)))
            if len(ended) and not self._start(ended):
                break
        return done


def weighted_rewards(episode: Scored, discount: float) -> np.ndarray:
    """gamma^t r_t: the terms of the discounted return the server scores."""
    return discount ** np.arange(len(episode.rewards)) * episode.rewards


def reinforce_delta(
    episode: Scored, discount: float, trace_decay: float, baseline: np.ndarray | None = None
) -> np.ndarray:
    """Algorithm 1 on one episode: Delta = sum_t gamma^t r_t z_t with z_t = beta z_{t-1} + score_t,
    minus sum_t B_t score_t for a baseline B (indexed by t, at least as long as the episode)."""
    psi = episode.scores()
    z, delta = np.zeros(psi.shape[1:]), np.zeros(psi.shape[1:])
    for t, reward in enumerate(weighted_rewards(episode, discount)):
        z = trace_decay * z + psi[t]
        delta += reward * z
    if baseline is not None:
        delta -= np.tensordot(baseline[: len(psi)], psi, axes=1)
    return delta


def step_baseline(episodes: Sequence[Scored], discount: float, trace_decay: float, horizon: int) -> np.ndarray:
    """B_t = sum_{t' >= t} beta^(t'-t) b_t', b_t the mean of gamma^t r_t at step t over `episodes`
    (0 after an episode's end): the expected credit of a score term at step t."""
    b = np.zeros(horizon)
    for episode in episodes:
        w = weighted_rewards(episode, discount)
        b[: len(w)] += w
    b /= max(len(episodes), 1)
    credit = np.zeros(horizon + 1)
    for t in reversed(range(horizon)):
        credit[t] = b[t] + trace_decay * credit[t + 1]
    return credit[:horizon]
