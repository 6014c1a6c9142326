"""Covariant kernel policy search (thesis 5.5.2, Algorithm 4): fit Q by kernel least squares,
then step the exponential-family policy along the fit.

The policy is the exponential family of (4.6), pi_f(a | o) = exp f(o, a) / Z, f in the RKHS of
the kernel k(<o, a>, <o', b>) = k(o, o') [a = b], k Gaussian (kernel REINFORCE's
KernelFunction, KD-tree and policy, rlbench_agent_shared.kernel_reinforce: the logistic when there are two actions, f then being
f(o, second) - f(o, first)). The natural gradient is the least-squares fit of Q on the policy's
score functions in the policy's own norm (5.11); with a kernel dense in all functions the fit
may range over the whole RKHS (5.12):

    (5.12)  g = argmin_{g in H} ||g - Q_pi||_pi,   ||h||_pi^2 = sum_{o,a} d_pi(o) pi(a | o) h(o, a)^2

and Algorithm 4 moves to pi_new ∝ exp(f(o, a) + eps g(o, a)). Each iteration here:

  1. runs `episodes_per_iteration` episodes of pi_f (reset model, side by side);
  2. takes the Monte-Carlo return-to-go Q_t = sum_{t' >= t} gamma^(t'-t) r_t' as the estimate of
     Q_pi(o_t, a_t); a visit at time t has weight gamma^t (d_pi of Theorem 5.3.2, the discounted
     start-state distribution), so the weighted sample is a draw from d_pi x pi;
  3. fits g by kernel ridge regression in the span of kernels at `centres` visited observations
     z_j (each paired with every action), g(o, a) = sum_j alpha_ja k(z_j, o):
         alpha = argmin sum_t w_t (g(o_t, a_t) - y_t)^2 + ridge * ||g||_H^2;
  4. sets f <- f + eps g (then the sparse projection of 4.4.2 if `basis_size` > 0).

Departures from the thesis, and why:
  * Centring (the advantage). The targets are y_t = Q_t - V(o_t), V fitted first by the same
    ridge regression of Q_t on o_t alone (under on-policy sampling that regression estimates
    V_pi(o) = E_pi Q(o, a)). 5.5 itself fits the advantage, and a function of o alone changes no
    policy (it cancels in Z), so 5.12 with or without V gives the same pi_new when the fit is
    exact. With a ridge it is not: each action's function is fitted from that action's visits
    only (the kernel is zero across actions) and shrunk towards 0, which would make a rarely
    tried action look worth 0 instead of about V. Shrinking the advantage towards 0 is neutral.
  * Regularisation. The ridge term breaks the exact equivalence with the natural gradient, as
    the thesis notes at the end of 5.5.2; it is what makes the fit well posed with few visits.
  * Step size. "fixed" is eps g as printed. "metric" takes eps g / max(1, |g|_F), |g|_F the
    length of g in the policy's Fisher metric, sqrt(sum_t w_t Var_{pi(.|o_t)} g(o_t, .)): a step
    of metric length at most eps, so a large fit cannot throw the policy far (the
    natural-policy-gradient agent's trust-region rule); a fit shorter than 1 is stepped as
    eps g. The thesis leaves eps to "the step size heuristic" (5.6).
  * No extra rollouts. Algorithm 4 asks for Q of the current policy; here it is the return of
    the visits the policy makes (one sample per visited (o_t, a_t)), on the reset model only.

    rlbench run --problem kakade-two-state-v1 --access reset --budget 20000 -- \\
        python -m rlbench_agent_covariant_kernel_policy_search
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import numpy as np

import rlbench
from rlbench.protocol.access import includes
from rlbench_agent_shared import kernel_reinforce
from rlbench_agent_shared.kernel_reinforce import credits, kernel_matrix, probabilities

STEP_RULES = ("fixed", "metric")


@dataclass
class Settings:
    width: float = 0.05
    """sigma of the Gaussian kernel k(o, o') = exp(-|o - o'|^2 / (2 sigma^2)), Box observations scaled to [0, 1]."""
    step_size: float = 1.0
    """eps of Algorithm 4: pi_new ∝ exp(f + eps g)."""
    step_rule: str = "metric"
    """"fixed": f += eps g; "metric": f += eps g / max(1, |g|_F), at most eps in the Fisher metric."""
    ridge: float = 1e-3
    """lambda of the kernel least squares, sum_t w_t (g - y_t)^2 + lambda ||g||_H^2 with sum_t w_t = 1."""
    centres: int = 300
    """Kernels of the fit: this many distinct visited observations, drawn at random (all if fewer)."""
    episodes_per_iteration: int = 20
    """Episodes of the current policy per fit, run side by side."""
    iterations: int = 0
    """Iterations of Algorithm 4; 0 runs until the budget refuses a call."""
    tolerance: float = 1e-3
    """KD-tree cut-off of f's evaluation (4.4.1): error at most tolerance * sum |c|; 0 is exact."""
    basis_size: int = 0
    """Sparse projection of f (4.4.2) onto this many of its centres after each step; 0 keeps all."""
    actions: str = ""
    """Comma-separated action ids the policy chooses among; empty: all."""
    checkpoint_every: int = 0
    """Ask the server for a checkpoint score before learning and after every this many iterations, while
    the budget can pay for one (its episodes' resets and steps, taken from training; 0: none)."""
    seed: int = int(os.environ.get("RLBENCH_SEED", "0"))
    """Seed of the agent's own generator (the runner passes its --seed as RLBENCH_SEED)."""


def fail(message: str):
    raise SystemExit(f"covariant-kernel-policy-search: {message}")


def check(settings: Settings) -> None:
    if not (settings.width > 0 and settings.step_size > 0 and settings.ridge >= 0 and settings.tolerance >= 0):
        fail("--width and --step-size must be positive, --ridge and --tolerance non-negative")
    if settings.step_rule not in STEP_RULES:
        fail(f"--step-rule is one of {STEP_RULES}, not {settings.step_rule!r}")
    if settings.centres < 1 or settings.episodes_per_iteration < 1:
        fail("--centres and --episodes-per-iteration must be at least 1")
    if min(settings.iterations, settings.basis_size, settings.checkpoint_every) < 0:
        fail("--iterations, --basis-size and --checkpoint-every must be non-negative")


# ---- (5.12): kernel least squares ---------------------------------------------------------


def orthonormal_basis(gram: np.ndarray) -> np.ndarray:
    """B with B' K(z, z) B = I: the functions sum_j B_ji k(z_j, .) are orthonormal in H and span
    the kernels at z (the eigen-directions of K(z, z) below 1e-10 of the largest are dropped: a
    Gaussian kernel matrix of nearby centres is numerically singular, and solving in those
    directions would amplify rounding into huge, cancelling coefficients)."""
    eigenvalues, vectors = np.linalg.eigh(gram)
    keep = eigenvalues > 1e-10 * eigenvalues[-1]
    return vectors[:, keep] / np.sqrt(eigenvalues[keep])


def kernel_least_squares(
    design: np.ndarray, basis: np.ndarray, targets: np.ndarray, weights: np.ndarray, ridge: float
) -> np.ndarray:
    """alpha minimising sum_t w_t (g(o_t) - y_t)^2 + ridge ||g||_H^2 over g = sum_j alpha_j k(z_j, .),
    design_tj = k(z_j, o_t). In the orthonormal basis, alpha = B theta and ||g||_H = |theta|, so
    theta is an ordinary ridge regression on the features design B. Without a ridge the normal
    equations are singular when an action is never taken: lstsq then gives theta = 0 (and is
    exact whenever the targets lie in the span); it is much slower than solve, so only a fallback."""
    features = design @ basis
    normal = features.T @ (weights[:, None] * features) + ridge * np.eye(basis.shape[1])
    right = features.T @ (weights * targets)
    try:
        theta = np.linalg.solve(normal, right)
    except np.linalg.LinAlgError:
        theta = np.linalg.lstsq(normal, right, rcond=None)[0]
    return basis @ theta


@dataclass
class Fit:
    centres: np.ndarray  # z_j, (m, d)
    advantage: np.ndarray  # alpha_ja: g(o, a) = sum_j alpha_ja k(z_j, o), (m, actions)
    value: np.ndarray  # V(o) = sum_j beta_j k(z_j, o), (m,)

    def __call__(self, points: np.ndarray, width: float) -> np.ndarray:
        """g(o, a) at the points, (n, actions)."""
        return kernel_matrix(points, self.centres, width) @ self.advantage


def fit_advantage(
    points: np.ndarray,
    actions: np.ndarray,
    returns: np.ndarray,
    weights: np.ndarray,
    centres: np.ndarray,
    actions_count: int,
    width: float,
    ridge: float,
) -> Fit:
    """V by kernel least squares of the returns on o, then g on (o, a) from the residuals
    y_t = Q_t - V(o_t): with the kernel k(o, o')[a = b], one fit per action over its own visits."""
    design, basis = kernel_matrix(points, centres, width), orthonormal_basis(kernel_matrix(centres, centres, width))
    value = kernel_least_squares(design, basis, returns, weights, ridge)
    residuals = returns - design @ value
    advantage = np.zeros((len(centres), actions_count))
    for a in range(actions_count):
        taken = actions == a
        advantage[:, a] = kernel_least_squares(design[taken], basis, residuals[taken], weights[taken], ridge)
    return Fit(centres, advantage, value)


def fisher_length(g: np.ndarray, pi: np.ndarray, weights: np.ndarray) -> float:
    """|g|_F: sqrt(sum_t w_t Var_{pi(.|o_t)} g(o_t, .)), the length of the change eps g makes in
    log pi (the Fisher metric of Theorem 5.3.2 in function space)."""
    centred = g - (pi * g).sum(axis=1, keepdims=True)
    return float(np.sqrt((weights * (pi * centred**2).sum(axis=1)).sum()))


# ---- the agent ------------------------------------------------------------------------------


class Agent(kernel_reinforce.Agent):
    """Kernel REINFORCE's policy pi_f, episode runner and checkpoints, with Algorithm 4's step.
    Its episodes keep a per-step vector where REINFORCE keeps the score; here it is the one-hot
    action taken, which is what the fit needs."""

    def __init__(self, session: rlbench.Session, settings: Settings):
        super().__init__(
            session,
            kernel_reinforce.Settings(
                width=settings.width,
                tolerance=settings.tolerance,
                basis_size=settings.basis_size,
                actions=settings.actions,
                episodes_per_step=settings.episodes_per_iteration,
                checkpoint_every=settings.checkpoint_every,
                seed=settings.seed,
            ),
        )
        self.covariant = settings

    def act(self, observations) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        points, chosen, _ = super().act(observations)
        return points, chosen, np.eye(len(self.action_ids))[chosen]

    def iterate(self) -> dict:
        """One pass of Algorithm 4: episodes, Monte-Carlo Q, the fit g, and f <- f + eps g."""
        settings, gamma = self.covariant, self.session.discount
        episodes = self.run_episodes(settings.episodes_per_iteration)
        points = np.vstack([e.points for e in episodes])
        actions = np.concatenate([e.scores.argmax(axis=1) for e in episodes])
        returns = np.concatenate([credits(e.rewards, 1.0, gamma) for e in episodes])  # sum_{t'>=t} gamma^(t'-t) r_t'
        weights = np.concatenate([gamma ** np.arange(len(e.rewards)) for e in episodes])
        weights /= weights.sum()
        distinct = np.unique(points, axis=0)
        centres = distinct[np.sort(self.rng.choice(len(distinct), min(settings.centres, len(distinct)), replace=False))]
        g = fit_advantage(
            points, actions, returns, weights, centres, len(self.action_ids), settings.width, settings.ridge
        )
        pi = probabilities(self.values(points), len(self.action_ids))
        length = fisher_length(g(points, settings.width), pi, weights)
        eps = settings.step_size / max(1.0, length) if settings.step_rule == "metric" else settings.step_size
        # The logistic policy's one function is f(o, second) - f(o, first).
        step = g.advantage[:, 1:] - g.advantage[:, :1] if len(self.action_ids) == 2 else g.advantage
        self.f.add(centres, eps * step)
        self.end_of_step()
        return {
            "mean_return": float(np.mean([credits(e.rewards, gamma, 1.0)[0] for e in episodes])),
            "fisher_length": length,
            "step": eps,
            "centres": len(self.f),
        }


def learn(session: rlbench.Session, settings: Settings) -> tuple[Agent, dict]:
    """Iterations until `iterations` or the budget runs out, then the server's evaluation."""
    if not includes(session.access, "reset"):
        fail(f"needs episodes (the reset access model or a richer one), not {session.access}")
    agent = Agent(session, settings)
    agent.checkpoint(0)
    while not settings.iterations or agent.steps < settings.iterations:
        try:
            entry = agent.iterate()
        except rlbench.BudgetExhausted:
            break  # an unfinished batch of episodes is dropped
        agent.steps += 1
        agent.log.append({"iteration": agent.steps, **entry})
        print(f"covariant-kernel-policy-search: {agent.log[-1]}", file=sys.stderr)
        agent.checkpoint(agent.steps)
    return agent, session.evaluate_batch(agent.policy)


def main(settings: Settings) -> None:
    check(settings)
    with rlbench.connect(instances=settings.episodes_per_iteration) as session:
        agent, record = learn(session, settings)
    print(
        f"covariant-kernel-policy-search: {agent.steps} iterations, {len(agent.f)} centres, "
        f"server score {record['score']:.4f} on {record['problem']}"
    )
