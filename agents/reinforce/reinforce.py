"""REINFORCE (thesis Algorithm 1, ch. 3) under the reset model and GPOMDP (Baxter & Bartlett)
under the trace model, for a softmax policy linear in features of the observation.

The policy (thesis ch. 3, "exponential family distributions on controls conditioned on the
observations") is pi(a | o) = exp(phi(o) . W[:, a]) / sum_b exp(phi(o) . W[:, b]). Its score
is grad_W log pi(a | o) = phi(o) (e_a - pi(. | o))^T. phi is one-hot for a Discrete
observation, and for a bounded Box either the scaled observation (2x - 1, 1) or a grid of
Gaussian bumps plus a constant.

REINFORCE (reset). Batches of episodes run on all instances at once; for each episode
Algorithm 1 keeps the eligibility trace and the update vector

    z_t = beta z_{t-1} + grad log pi(a_t | o_t),      Delta = sum_t (gamma^t r_t) z_t,

and W moves by learning_rate times the batch's mean Delta. The server scores discounted
returns, so each reward is weighted by gamma^t; with beta = 1 (the default) Delta is then an
unbiased estimate of the gradient of E[sum_{t<T} gamma^t r_t] (3.2: rewards before a_t do
not depend on it); beta < 1 trades bias for variance as Algorithm 1's gamma does. Algorithm
1 averages r_t e_t over t (1/(t+1)); we sum, which only rescales the step. A step's reward
follows its action, so r_t pairs with the trace that already holds a_t's term. With
`--baseline`, Delta subtracts sum_t B_t grad log pi(a_t | o_t), where B_t = sum_{t' >= t}
beta^(t'-t) b_t' and b_t is the mean of gamma^t r_t at step t over the previous batch: B_t
depends on t only, so the estimate stays unbiased (3.2's argument with E[grad log pi] = 0).

GPOMDP (trace). One life per instance, never reset. Each step keeps z_{t+1} = beta z_t +
grad log pi(a_t | o_t) and accumulates (r_t - b) z_{t+1}, b being the life's running average
reward (a baseline); every `steps_per_update` steps W moves by learning_rate times the mean
(OLPOMDP for 1). The server's trace score is the life's average reward, so learning while
living is the whole point. A trace is cleared when the server starts a new episode: the new
start does not depend on earlier actions.

    rlbench run --problem kakade-two-state-v1 --access reset --budget 20000 -- python agents/reinforce/reinforce.py
    rlbench run --problem kakade-two-state-v1 --access trace --budget 20000 -- python agents/reinforce/reinforce.py
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

import rlbench
from rlbench.settings import parse_settings
from rlbench.spaces import Box, Discrete


@dataclass
class Settings:
    learning_rate: float = 0.5
    """alpha: W <- W + alpha * Delta, Delta the batch's mean (the trace model: the window's)."""
    clip: bool = True
    """Divide Delta by max(1, |Delta|): a step of Euclidean length at most alpha, whatever the
    scale of the problem's returns (the tracks' range from -200 to 18)."""
    episodes_per_update: int = 16
    """Reset model: episodes whose Delta are averaged into one step of W."""
    instances: int = 16
    """Episodes (reset) or lives (trace) run side by side, one round trip per step for all."""
    horizon: int = 0
    """Reset model: the agent cuts each episode after this many steps (0: the problem's H). With
    gamma < 1 later rewards hardly count, and a shorter episode costs fewer samples."""
    trace_decay: float = -1.0
    """beta of the eligibility trace; negative: 1 under reset (unbiased), the problem's discount
    under trace (GPOMDP's bias-variance knob; 1 when the discount is 1)."""
    baseline: bool = True
    """Subtract the baseline: B_t from the previous batch (reset), the running average reward (trace)."""
    steps_per_update: int = 1
    """Trace model: steps per instance averaged into one step of W (1: OLPOMDP)."""
    centres_per_dimension: int = 0
    """Box observations: Gaussian bumps on a grid with this many centres per dimension; 0 uses
    the scaled observation (2x - 1) and a constant."""
    greedy_evaluation: bool = False
    """Let the server score the most probable action instead of the learned stochastic policy
    (on a POMDP the stochastic one can be far better)."""
    checkpoints: int = 5
    """Reset model: checkpoint evaluations (SPEC.md 7.7) spread over the budget, the server's
    learning curve of the run; each costs its episodes' resets and steps, taken from training."""
    seed: int = int(os.environ.get("RLBENCH_SEED", "0"))
    """Seed of the agent's own generator (the runner passes its --seed as RLBENCH_SEED)."""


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
        if self.observations is None:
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
        n, done = self.session.instances, []
        if self.observations is None and not self._start(np.arange(n)):
            return done
        while len(done) < count:
            if n > self.session.remaining:
                self.exhausted = True
                break
            phi = self.policy.features(self.observations)
            p = softmax(np.einsum("nf,nfa->na", phi, self.acting))
            a = draw(p, self.rng)
            step = self.session.step_batch(a + self.session.action_space.start)
            for i in range(n):
                self.paths[i].append((phi[i], a[i], p[i], step.rewards[i]))
            self.observations = np.array(step.observations)
            cut = np.array([len(path) >= self.horizon for path in self.paths])
            ended = np.flatnonzero(step.terminated | step.truncated | cut)
            for i in ended:
                phis, actions, probabilities, rewards = zip(*self.paths[i])
                done.append(Episode(np.array(phis), np.array(actions), np.array(probabilities), np.array(rewards)))
            if len(ended) and not self._start(ended):
                break
        return done


def weighted_rewards(episode: Episode, discount: float) -> np.ndarray:
    """gamma^t r_t: the terms of the discounted return the server scores."""
    return discount ** np.arange(len(episode.rewards)) * episode.rewards


def reinforce_delta(episode: Episode, discount: float, trace_decay: float, baseline: np.ndarray | None = None):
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


def step_baseline(episodes: list[Episode], discount: float, trace_decay: float, horizon: int) -> np.ndarray:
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


def ascend(policy: Policy, direction: np.ndarray, settings: Settings) -> None:
    if settings.clip:
        direction = direction / max(1.0, np.linalg.norm(direction))
    policy.weights += settings.learning_rate * direction


def reinforce(session: rlbench.Session, policy: Policy, settings: Settings, rng: np.random.Generator) -> str:
    """Episodic REINFORCE under the reset model, until the budget cannot pay for a batch."""
    horizon = min(settings.horizon or session.horizon, session.horizon)
    beta = 1.0 if settings.trace_decay < 0 else settings.trace_decay
    sampler = EpisodeSampler(session, policy, horizon, rng)
    baseline, updates, taken = None, 0, 0
    while not sampler.exhausted:
        episodes = sampler.collect(settings.episodes_per_update)
        if not episodes:
            break
        delta = np.mean([reinforce_delta(e, session.discount, beta, baseline) for e in episodes], axis=0)
        ascend(policy, delta, settings)
        updates += 1
        if settings.baseline:
            baseline = step_baseline(episodes, session.discount, beta, horizon)
        taken += take_checkpoint(session, policy, settings, rng, taken)
    return f"REINFORCE: {updates} updates, {session.used} samples"


def take_checkpoint(session, policy: Policy, settings: Settings, rng, taken: int) -> int:
    """A checkpoint evaluation once the samples used pass the next of `checkpoints` even marks, if
    the budget can still pay for one; 1 if taken."""
    if (
        taken >= settings.checkpoints
        or session.used < (taken + 1) * session.budget // (settings.checkpoints + 1)
        or session.checkpoint_cost > session.remaining
    ):
        return 0
    try:
        session.evaluate_batch(
            lambda observations, *_: evaluation_actions(session, policy, settings, rng, observations), checkpoint=True
        )
    except rlbench.LimitExceeded:
        settings.checkpoints = taken  # the server allows no more; train on
        return 0
    return 1


def gpomdp(session: rlbench.Session, policy: Policy, settings: Settings, rng: np.random.Generator) -> str:
    """GPOMDP / OLPOMDP along each instance's single life, for the life's whole length."""
    n = session.instances
    beta = session.discount if settings.trace_decay < 0 else settings.trace_decay
    observations = np.array(session.initial_observations)
    z = np.zeros((n, *policy.weights.shape))
    delta = np.zeros(policy.weights.shape)
    average, steps = 0.0, 0
    life = session.budget // n
    for t in range(life):
        phi = policy.features(observations)
        p = softmax(phi @ policy.weights)
        a = draw(p, rng)
        step = session.step_batch(a + session.action_space.start)
        z = beta * z + scores(phi, a, p)
        b = average if settings.baseline else 0.0
        delta += np.tensordot(step.rewards - b, z, axes=1) / n
        steps += 1
        average += (step.rewards.mean() - average) / (t + 1)
        z[step.terminated | step.truncated] = 0.0
        observations = np.array(step.observations)
        if steps == settings.steps_per_update or t == life - 1:
            ascend(policy, delta / steps, settings)
            delta, steps = np.zeros_like(delta), 0
    return f"GPOMDP: a life of {life} steps on {n} instances, average reward {average:.4f}"


def evaluation_actions(session, policy: Policy, settings: Settings, rng, observations) -> np.ndarray:
    return policy.act(observations, rng, settings.greedy_evaluation) + session.action_space.start


def check(settings: Settings) -> None:
    positive = ("episodes_per_update", "instances", "steps_per_update")
    bad = [name for name in positive if getattr(settings, name) < 1]
    bad += [name for name in ("learning_rate",) if settings.learning_rate <= 0]
    bad += [name for name in ("horizon", "checkpoints") if getattr(settings, name) < 0]
    if bad:
        raise SystemExit(
            f"reinforce: {', '.join('--' + n.replace('_', '-') for n in bad)} out of range: the learning "
            "rate and the counts must be positive, --horizon and --checkpoints at least 0"
        )
    if settings.trace_decay > 1:
        raise SystemExit("reinforce: --trace-decay (beta) must be at most 1")


def main(settings: Settings) -> None:
    check(settings)
    rng = np.random.default_rng(settings.seed)
    with rlbench.connect(instances=settings.instances) as session:
        if not isinstance(session.action_space, Discrete):
            raise SystemExit(f"reinforce: needs Discrete actions, not {session.action_space}")
        policy = Policy(Features(session.observation_space, settings.centres_per_dimension), session.action_space.n)
        if session.access == "trace":
            summary = gpomdp(session, policy, settings, rng)
        elif session.access == "reset":
            summary = reinforce(session, policy, settings, rng)
        else:
            raise SystemExit(f"reinforce: runs under the reset or trace access model, not {session.access}")
        record = session.evaluate_batch(
            lambda observations, episodes, step: evaluation_actions(session, policy, settings, rng, observations)
        )
    print(f"{summary}: server score {record['score']:.4f} on {record['problem']}")


if __name__ == "__main__":
    main(parse_settings(Settings, description=__doc__.splitlines()[0]))
