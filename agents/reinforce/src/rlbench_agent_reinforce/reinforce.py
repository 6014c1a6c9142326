"""REINFORCE (thesis Algorithm 1, ch. 3) under the reset model and GPOMDP (Baxter & Bartlett)
under the trace model, for a softmax policy linear in features of the observation.

The policy (thesis ch. 3, "exponential family distributions on controls conditioned on the
observations") is pi(a | o) = exp(phi(o) . W[:, a]) / sum_b exp(phi(o) . W[:, b]). Its score
is grad_W log pi(a | o) = phi(o) (e_a - pi(. | o))^T. phi is one-hot for a Discrete
observation, and for a bounded Box either the scaled observation (2x - 1, 1) or a grid of
Gaussian bumps plus a constant. The policy, its episodes and Delta below are
rlbench_agent_shared.policy_gradient's, which the natural policy gradient builds on too.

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

    rlbench run --problem kakade-two-state-v1 --access reset --budget 20000 -- python -m rlbench_agent_reinforce
    rlbench run --problem kakade-two-state-v1 --access trace --budget 20000 -- python -m rlbench_agent_reinforce
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

import rlbench
from rlbench.protocol.spaces import Discrete
from rlbench_agent_shared.policy_gradient import (
    EpisodeSampler,
    Features,
    Policy,
    draw,
    reinforce_delta,
    scores,
    softmax,
    step_baseline,
)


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
    n, actions = session.instances, session.action_space
    if not isinstance(actions, Discrete):
        raise SystemExit(f"reinforce: needs Discrete actions, not {actions}")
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
        step = session.step_batch(a + actions.start)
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
