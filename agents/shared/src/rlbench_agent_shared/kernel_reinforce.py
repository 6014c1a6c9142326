"""Kernel REINFORCE: policy search by functional gradient ascent in an RKHS (thesis chapter 4).

The policy is a stochastic function of the observation o, defined by f in the RKHS of a
Gaussian kernel k (Example 4.1.1), f = sum_i c_i k(x_i, .) over stored centres x_i. With two
actions it is the logistic policy of 4.3, pi(second | o) = 1 / (1 + exp(-f(o))) (the sign
chosen so that f > 0 favours the second action); with more, the softmax pi(a | o) ∝ exp f_a(o),
one function per action (4.3, and (4.6) with the kernel k(<o, a>, <o', b>) = k(o, o') [a = b]).

The functional gradient of log pi(a_t | o_t) is a kernel at the visited observation (4.3):

    (4.5)  grad_f log pi(a_t | o_t) = ([a_t = second] - pi(second | o_t)) k(o_t, .)
    (4.6)  grad_{f_b} log pi(a_t | o_t) = ([a_t = b] - pi(b | o_t)) k(o_t, .)

(4.5) is the thesis's -sign(a_t)(1 - pi(a_t | o_t)) k(o_t, .) in this sign convention. (4.6)
as printed has the coefficient f(o_t, a_t) - E f(o_t, a'); differentiating log pi gives
k(<o_t,a_t>, .) - E_{pi(a'|o_t)} k(<o_t,a'>, .), which is what is used (the tests check it by
finite differences). A likelihood-ratio step (4.7) with Tikhonov regularisation -lambda/2 <f, f>,

    f <- f + alpha (-lambda f + sum_t A_t grad_f log pi(a_t | o_t)),

shrinks every old coefficient by (1 - alpha lambda) and adds a kernel at each visited o_t with
coefficient alpha A_t ([a_t = b] - pi(b | o_t)). A_t, the credit of step t, is the discounted
reward that follows it, sum_{t' >= t} beta^(t'-t) gamma^t' r_t' (4.3.2: only the future counts;
beta < 1 is Algorithm 2's eligibility discount), minus a baseline.

Two schedules:
  * "batch" (4.4): run episodes_per_step episodes under a fixed f, then take one step along
    their average functional gradient;
  * "online" (Algorithm 2, in the OLPOMDP form that moves f at every step): each step adds a
    kernel at o_t to an eligibility list, every eligibility decays by beta, and the reward
    r_t moves the coefficient of every kernel in the list by alpha gamma^t r_t e_i.

Two variants:
  * "functional": the steps above;
  * "naive" (4.3.1, the control the thesis says fails): add kernels at the visited points with
    coefficient 0 and take the Euclidean gradient in the coefficients of all centres,
    dc_j = alpha sum_t A_t g_t k(x_j, o_t). The step in f is then the functional one multiplied
    by the kernel matrix K_ij = k(o_i, o_j) (footnote 2), so it grows with the number of centres.

Evaluating f is the main cost (4.4.1). A balanced KD-tree over the centres caches each node's
coefficient sums and bounding box; a node whose kernel values at the query lie within
[k_min, k_max] with (k_max - k_min) / 2 <= tolerance is replaced by the average kernel value
times its coefficient sum, so |f_tree(o) - f(o)| <= tolerance * sum_i |c_i| (per action).
With basis_size > 0 each step ends with the sparse projection of 4.4.2: f is replaced by its
RKHS least-squares projection onto basis_size centres drawn at random from its own, with
coefficients (K^{basis,basis})^{-1} f(basis).

The kernel-reinforce agent (rlbench_agent_kernel_reinforce) runs `learn`; covariant kernel
policy search builds on its Agent, and its portfolio study compares the two.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NoReturn, Protocol

import numpy as np

import rlbench
from rlbench.protocol.access import includes
from rlbench.protocol.spaces import Space

LEAF_SIZE = 32
"""Centres per KD-tree leaf (at most); leaves are summed exactly unless the whole leaf is within tolerance."""


@dataclass
class Settings:
    variant: str = "functional"
    """"functional" (the RKHS gradient, 4.3) or "naive" (coefficient gradients over growing kernels, 4.3.1)."""
    mode: str = "batch"
    """"batch" (one step per episodes_per_step episodes, 4.4) or "online" (a step after every action, Algorithm 2)."""
    width: float = 0.05
    """sigma of the Gaussian kernel exp(-|x - y|^2 / (2 sigma^2)), with each Box dimension scaled to [0, 1]."""
    step_size: float = 1.0
    """alpha, the learning rate of (4.7)."""
    regularisation: float = 0.1
    """lambda of the Tikhonov term -lambda/2 <f, f>: each step shrinks f by (1 - alpha lambda) (4.7)."""
    episodes_per_step: int = 20
    """Batch: episodes per gradient step, run side by side. Online: episodes the baseline averages over."""
    gradient_steps: int = 0
    """Gradient steps (batch) or episodes (online) to take; 0 runs until the budget refuses a call."""
    eligibility_decay: float = 1.0
    """beta: credit of step t for the reward at t' >= t is beta^(t'-t); 1 is the unbiased gradient."""
    baseline: bool = True
    """Subtract from each step's credit the mean credit at the same time step, over the batch
    (batch) or over the last episodes_per_step episodes (online). No bias: it does not depend on a_t."""
    tolerance: float = 1e-3
    """KD-tree cut-off (4.4.1): the error of f at any point is at most tolerance * sum |c|; 0 is exact."""
    basis_size: int = 0
    """Sparse projection (4.4.2) onto this many random centres after each step (online: each episode);
    0 keeps every centre. Functional variant only."""
    prior: str = ""
    """A fixed parametric part added to f (4.6's semi-parametric policy): comma-separated weights W,
    dimension by function (row-major), of f_0(o) = (2 x(o) - 1) W with x(o) in [0, 1]^d. For
    mountain car with --actions 0,2, "0,5" pushes in the direction of the velocity. Empty: none."""
    actions: str = ""
    """Comma-separated action ids the policy chooses among ("0,2": push left or right); empty: all."""
    checkpoint_every: int = 0
    """Ask the server for a checkpoint score before learning and after every this many steps, while the
    budget can pay for one (its episodes' resets and steps, taken from training; 0: none)."""
    seed: int = int(os.environ.get("RLBENCH_SEED", "0"))
    """Seed of the agent's own generator (the runner passes its --seed as RLBENCH_SEED)."""


def fail(message: str) -> NoReturn:
    raise SystemExit(f"kernel-reinforce: {message}")


# ---- the kernel and the observations ----------------------------------------------------------


def gaussian(squared_distance: np.ndarray, width: float) -> np.ndarray:
    return np.exp(-squared_distance / (2 * width**2))


def kernel_matrix(a: np.ndarray, b: np.ndarray, width: float) -> np.ndarray:
    """K_ij = k(a_i, b_j)."""
    return gaussian(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1), width)


class Embedding:
    """Observations as points of R^d: a bounded Box scaled to [0, 1] per dimension (one kernel width
    then fits every axis), a Discrete observation one-hot."""

    def __init__(self, space):
        self.space = space
        if isinstance(space, rlbench.Discrete):
            self.dimension = space.n
        elif isinstance(space, rlbench.Box) and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high)):
            self.low = space.low.ravel().astype(float)
            self.range = np.where(space.high.ravel() > self.low, space.high.ravel() - self.low, 1.0)
            self.dimension = len(self.low)
        else:
            fail(f"needs Discrete or bounded Box observations, not {space}")

    def __call__(self, observations) -> np.ndarray:
        if isinstance(self.space, rlbench.Discrete):
            return np.eye(self.dimension)[np.asarray(observations) - self.space.start]
        return (np.asarray(observations, dtype=float).reshape(len(observations), -1) - self.low) / self.range


# ---- 4.4.1: KD-tree evaluation of sum_i c_i k(x_i, q) ---------------------------------------


class KernelTree:
    """A balanced KD-tree over the centres, built level by level: each node splits its points at
    the median of its widest dimension, and caches its bounding box and the sums of its
    coefficients and of their absolute values (thesis 4.4.1, Fig. 4.2). Every node of a level
    has the same number of points (padding repeats a centre with coefficient 0), so a level is a
    few array operations for all queries at once."""

    def __init__(self, centres: np.ndarray, coefficients: np.ndarray, width: float):
        n, self.width, self.outputs = len(centres), width, coefficients.shape[1]
        self.depth = math.ceil(math.log2(n / LEAF_SIZE)) if n > LEAF_SIZE else 0
        leaf = math.ceil(n / 2**self.depth) if n else 0
        index = np.arange(leaf * 2**self.depth) % max(n, 1)
        points = centres[index] if n else np.zeros((0, centres.shape[1]))
        weights = (
            np.where((np.arange(len(index)) < n)[:, None], coefficients[index], 0.0)
            if n
            else np.zeros((0, self.outputs))
        )
        self.low, self.high, self.sums, self.absolute = [], [], [], []
        for level in range(self.depth + 1):
            nodes = points.reshape(2**level, -1, points.shape[1])
            node_weights = weights.reshape(2**level, -1, self.outputs)
            self.low.append(nodes.min(axis=1) if leaf else np.zeros((1, points.shape[1])))
            self.high.append(nodes.max(axis=1) if leaf else np.zeros((1, points.shape[1])))
            self.sums.append(node_weights.sum(axis=1))
            self.absolute.append(np.abs(node_weights).sum(axis=1))
            if level < self.depth:  # sort each node along its widest dimension; halves are the children
                axis = (self.high[-1] - self.low[-1]).argmax(axis=1)
                order = np.take_along_axis(nodes, axis[:, None, None], axis=2)[:, :, 0].argsort(axis=1, kind="stable")
                points = np.take_along_axis(nodes, order[:, :, None], axis=1).reshape(points.shape)
                weights = np.take_along_axis(node_weights, order[:, :, None], axis=1).reshape(weights.shape)
        self.leaf_points = points.reshape(2**self.depth, leaf, points.shape[1])
        self.leaf_weights = weights.reshape(2**self.depth, leaf, self.outputs)

    def __call__(self, queries: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
        """f at each query, and a bound on each value's error (at most tolerance * sum |c|)."""
        values, bound = np.zeros((len(queries), self.outputs)), np.zeros((len(queries), self.outputs))
        which, node = np.arange(len(queries)), np.zeros(len(queries), dtype=np.int64)
        for level in range(self.depth + 1):
            q, low, high = queries[which], self.low[level][node], self.high[level][node]
            nearest = (np.maximum(np.maximum(low - q, q - high), 0) ** 2).sum(axis=1)
            farthest = (np.maximum(np.abs(q - low), np.abs(q - high)) ** 2).sum(axis=1)
            k_max, k_min = gaussian(nearest, self.width), gaussian(farthest, self.width)
            settled = (k_max - k_min) / 2 <= tolerance
            _scatter(values, which[settled], ((k_max + k_min) / 2)[settled, None] * self.sums[level][node[settled]])
            _scatter(bound, which[settled], ((k_max - k_min) / 2)[settled, None] * self.absolute[level][node[settled]])
            which, node = which[~settled], node[~settled]
            if level < self.depth:
                which, node = np.repeat(which, 2), (2 * node[:, None] + np.array([0, 1])).ravel()
        for start in range(0, len(which), 4096):  # the leaves left over are summed exactly
            w, n = which[start : start + 4096], node[start : start + 4096]
            k = gaussian(((self.leaf_points[n] - queries[w][:, None, :]) ** 2).sum(axis=2), self.width)
            _scatter(values, w, np.einsum("pl,plf->pf", k, self.leaf_weights[n]))
        return values, bound


def _scatter(out: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    for column in range(out.shape[1]):
        out[:, column] += np.bincount(rows, weights=values[:, column], minlength=len(out))


# ---- f = sum_i c_i k(x_i, .) -----------------------------------------------------------------


class KernelFunction:
    """f = scale * sum_i c_i k(x_i, .), with c (n, outputs): one column per function (1 for the
    logistic policy, one per action for the softmax).

    The common scale makes the Tikhonov shrink of (4.7) O(1). The first centres (`frozen`) are in
    a KD-tree; kernels added since are summed exactly, so an episode can add kernels and move
    their coefficients without rebuilding the tree. Changing a frozen coefficient drops the tree,
    and the next evaluation rebuilds it."""

    def __init__(self, dimension: int, outputs: int, width: float, tolerance: float):
        self.centres, self.coefficients = np.zeros((0, dimension)), np.zeros((0, outputs))
        self.width, self.tolerance, self.scale = width, tolerance, 1.0
        self.frozen = 0
        self.tree: KernelTree | None = None  # None until the next call rebuilds it

    def __len__(self) -> int:
        return len(self.centres)

    def __call__(self, points: np.ndarray, tolerance: float | None = None) -> np.ndarray:
        """f at the points, within (tolerance, default the function's) * sum |c| of the exact value."""
        tree = self.freeze() if self.tree is None else self.tree
        values, _ = tree(points, self.tolerance if tolerance is None else tolerance)
        pending = slice(self.frozen, None)
        if len(self.centres) > self.frozen:
            values += kernel_matrix(points, self.centres[pending], self.width) @ self.coefficients[pending]
        return self.scale * values

    def add(self, centres: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
        """Append kernels k(centres_i, .) with these coefficients (in units of f); their indices."""
        first = len(self.centres)
        self.centres = np.vstack([self.centres, centres])
        self.coefficients = np.vstack([self.coefficients, coefficients / self.scale])
        return np.arange(first, len(self.centres))

    def add_to(self, indices: np.ndarray, delta: np.ndarray) -> None:
        self.coefficients[indices] += delta / self.scale
        if len(indices) and indices.min() < self.frozen:
            self.tree = None

    def shrink(self, factor: float) -> None:
        self.scale *= factor

    def freeze(self) -> KernelTree:
        """Fold the scale into the coefficients and put every centre in the tree (returned)."""
        self.coefficients, self.scale = self.coefficients * self.scale, 1.0
        self.tree, self.frozen = KernelTree(self.centres, self.coefficients, self.width), len(self.centres)
        return self.tree

    def project(self, basis_size: int, rng: np.random.Generator) -> None:
        """4.4.2 with the thesis's simplest basis selection: basis_size of f's centres at random."""
        if len(self.centres) > basis_size:
            self.project_onto(self.centres[np.sort(rng.choice(len(self.centres), basis_size, replace=False))])

    def project_onto(self, basis: np.ndarray) -> None:
        """The RKHS least-squares approximation of f from the span of the kernels at `basis` (4.4.2):
        alpha = (K^{basis,basis})^{-1} f(basis). f(basis) is computed exactly, since K^{-1} would
        magnify the tree's error. K of nearby centres is near singular, so the inverse is the
        pseudo-inverse without the eigen-directions below 1e-8 of the largest; that keeps sum |c|
        (and with it the tree's error bound) small, and is exact when f lies in the basis's span."""
        targets = self(basis, tolerance=0.0)
        eigenvalues, vectors = np.linalg.eigh(kernel_matrix(basis, basis, self.width))
        keep = eigenvalues > 1e-8 * eigenvalues[-1]
        self.centres = basis
        self.coefficients = vectors[:, keep] @ ((vectors[:, keep].T @ targets) / eigenvalues[keep, None])
        self.scale, self.tree, self.frozen = 1.0, None, 0


# ---- the policy: (4.5) and (4.6) ------------------------------------------------------------


def probabilities(values: np.ndarray, actions: int) -> np.ndarray:
    """pi(. | o) from f(o): logistic for two actions (one function), softmax for more."""
    if actions == 2:
        second = 1 / (1 + np.exp(-values[:, 0]))
        return np.stack([1 - second, second], axis=1)
    exp = np.exp(values - values.max(axis=1, keepdims=True))
    return exp / exp.sum(axis=1, keepdims=True)


def score(values: np.ndarray, chosen: np.ndarray, actions: int) -> np.ndarray:
    """The coefficients g_t of grad_f log pi(a_t | o_t) = g_t k(o_t, .): ([a_t = b] - pi(b | o_t))_b,
    only b = second for the logistic policy (4.5), every b for the softmax (4.6)."""
    g = np.eye(actions)[chosen] - probabilities(values, actions)
    return g[:, 1:] if actions == 2 else g


def sample(values: np.ndarray, actions: int, rng: np.random.Generator) -> np.ndarray:
    cumulative = probabilities(values, actions).cumsum(axis=1)
    return np.minimum((cumulative < rng.random((len(values), 1))).sum(axis=1), actions - 1)


# ---- a step in function space -----------------------------------------------------------------


def move(f: KernelFunction, settings: Settings, indices: np.ndarray, gradient: np.ndarray) -> None:
    """f's step along the functional gradient sum_i gradient_i k(f.centres[indices]_i, .):
    added to those kernels' coefficients (functional), or, naively, the coefficient gradient of
    every centre j, sum_i gradient_i k(x_i, x_j) (4.3.1), added to all of them."""
    if settings.variant == "functional":
        f.add_to(indices, settings.step_size * gradient)
        return
    at_centres, _ = KernelTree(f.centres[indices], gradient, f.width)(f.centres, f.tolerance)
    f.add_to(np.arange(len(f)), settings.step_size * at_centres)


def credits(rewards: np.ndarray, discount: float, decay: float) -> np.ndarray:
    """sum_{t' >= t} decay^(t'-t) discount^t' r_t' for each t."""
    out, tail = np.zeros(len(rewards)), 0.0
    for t in reversed(range(len(rewards))):
        tail = discount**t * rewards[t] + decay * tail
        out[t] = tail
    return out


def mean_by_step(series: list[np.ndarray]) -> np.ndarray:
    """The mean of series[k][t] over the series that reach t."""
    length = max((len(s) for s in series), default=0)
    total, count = np.zeros(length), np.zeros(length)
    for s in series:
        total[: len(s)] += s
        count[: len(s)] += 1
    return total / np.maximum(count, 1)


@dataclass
class Episode:
    points: np.ndarray  # embedded observations o_t, (T, d)
    scores: np.ndarray  # g_t, (T, outputs)
    rewards: np.ndarray  # r_t, (T,)


class LearnerSession(Protocol):
    """What the learner uses of a session: an rlbench.Session, or a wrapper that budgets one (the
    mountain-car case study's TrainingBudget)."""

    @property
    def access(self) -> str: ...
    @property
    def action_space(self) -> Space: ...
    @property
    def observation_space(self) -> Space: ...
    @property
    def welcome(self) -> dict: ...
    @property
    def instances(self) -> int: ...
    @property
    def discount(self) -> float: ...
    @property
    def horizon(self) -> int: ...
    @property
    def remaining(self) -> int: ...
    @property
    def checkpoint_cost(self) -> int: ...
    def afford(self, samples: int) -> None: ...
    def reset_batch(self, instances=None) -> tuple[np.ndarray, np.ndarray]: ...
    def step_batch(self, actions) -> rlbench.StepBatch: ...
    def evaluate_batch(
        self, policy: Callable[[np.ndarray, np.ndarray, int], Any], *, checkpoint: bool = False
    ) -> dict: ...


class Agent:
    """The session, the policy pi_f and the bookkeeping shared by both schedules."""

    def __init__(self, session: LearnerSession, settings: Settings):
        self.session, self.settings = session, settings
        self.rng = np.random.default_rng(settings.seed)
        space = session.action_space
        if not isinstance(space, rlbench.Discrete):
            fail(f"needs Discrete actions, not {space}")
        try:
            ids = (
                [int(a) for a in settings.actions.split(",")]
                if settings.actions
                else list(range(space.start, space.start + space.n))
            )
        except ValueError:
            fail(f"--actions is a comma-separated list of action ids, not {settings.actions!r}")
        if len(set(ids)) != len(ids) or len(ids) < 2 or not all(space.start <= a < space.start + space.n for a in ids):
            fail(f"--actions needs at least two distinct ids of the action space {space}, got {settings.actions!r}")
        self.action_ids = np.array(ids)
        self.embed = Embedding(session.observation_space)
        outputs = 1 if len(ids) == 2 else len(ids)
        self.f = KernelFunction(self.embed.dimension, outputs, settings.width, settings.tolerance)
        self.prior = np.zeros((self.embed.dimension, outputs))
        if settings.prior:
            try:
                self.prior = np.array([float(w) for w in settings.prior.split(",")]).reshape(self.prior.shape)
            except ValueError:
                fail(
                    f"--prior needs {self.prior.size} comma-separated numbers (observation dimensions x "
                    f"functions), got {settings.prior!r}"
                )
        self.checkpoints, self.steps = 0, 0
        self.log: list[dict] = []  # per step: the episodes it learned from (their mean return and length)
        self.max_checkpoints = session.welcome["limits"].get("max_checkpoints", 0)

    def values(self, points: np.ndarray) -> np.ndarray:
        return self.f(points) + (2 * points - 1) @ self.prior

    def act(self, observations) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points, chosen action indices and scores g_t for a batch of observations."""
        points = self.embed(observations)
        values = self.values(points)
        chosen = sample(values, len(self.action_ids), self.rng)
        return points, chosen, score(values, chosen, len(self.action_ids))

    def policy(self, observations, episodes=None, step=None) -> np.ndarray:
        """The stochastic policy pi_f, as the server scores it."""
        return self.action_ids[self.act(observations)[1]]

    def checkpoint(self, step: int) -> None:
        every = self.settings.checkpoint_every
        if (
            every
            and step % every == 0
            and self.checkpoints < self.max_checkpoints
            and self.session.checkpoint_cost <= self.session.remaining
        ):
            record = self.session.evaluate_batch(self.policy, checkpoint=True)
            self.checkpoints += 1
            print(
                f"kernel-reinforce: step {step}, {len(self.f)} centres, checkpoint score {record['score']:.4f}",
                file=sys.stderr,
            )

    def end_of_step(self) -> None:
        if self.settings.basis_size:
            self.f.project(self.settings.basis_size, self.rng)
        self.f.freeze()

    # ---- batch (4.4) ------------------------------------------------------------------------

    def run_episodes(self, count: int) -> list[Episode]:
        """`count` episodes of pi_f on the instances side by side. An instance whose episode ends
        starts another while fewer than `count` have started, and a filler episode (stepped, not
        kept) after that, because every instance steps together; keeping the first `count` to end
        instead would favour short episodes."""
        session, n = self.session, self.session.instances
        session.afford(n)  # the leaderboard counts a refused call against the agent
        _, observations = session.reset_batch()
        kept = np.arange(n) < count
        started = int(kept.sum())
        paths: list[list] = [[] for _ in range(n)]
        done: list[Episode] = []
        while kept.any():
            points, chosen, g = self.act(observations)
            session.afford(n)
            step = session.step_batch(self.action_ids[chosen])
            for i in np.flatnonzero(kept):
                paths[i].append((points[i], g[i], step.rewards[i]))
            ended = np.flatnonzero(step.terminated | step.truncated)
            for i in ended[kept[ended]]:
                path_points, path_scores, rewards = zip(*paths[i])
                done.append(Episode(np.array(path_points), np.array(path_scores), np.array(rewards)))
            fresh = ended[: max(count - started, 0)]
            kept[ended], kept[fresh], started = False, True, started + len(fresh)
            observations = step.observations.copy()
            if ended.size and kept.any():
                session.afford(len(ended))
                _, observations[ended] = session.reset_batch(ended)
            for i in ended:
                paths[i] = []
        return done

    def batch_step(self) -> list[Episode]:
        """One step of (4.7) on the average gradient of a batch of episodes."""
        settings, f = self.settings, self.f
        episodes = self.run_episodes(settings.episodes_per_step)
        credit = [credits(e.rewards, self.session.discount, settings.eligibility_decay) for e in episodes]
        if settings.baseline:
            baseline = mean_by_step(credit)
            credit = [c - baseline[: len(c)] for c in credit]
        gradient = np.vstack([c[:, None] * e.scores for c, e in zip(credit, episodes)]) / len(episodes)
        f.shrink(1 - settings.step_size * settings.regularisation)
        indices = f.add(np.vstack([e.points for e in episodes]), np.zeros_like(gradient))
        move(f, settings, indices, gradient)
        self.end_of_step()
        return episodes

    # ---- online (Algorithm 2) --------------------------------------------------------------

    def online_episode(self, history: list[np.ndarray]) -> Episode:
        """One episode on one instance, moving f after every step. `history` holds the credits of
        past episodes, for the baseline."""
        settings, f, session = self.settings, self.f, self.session
        shrink = 1 - settings.step_size * settings.regularisation
        baseline = mean_by_step(history[-settings.episodes_per_step :]) if settings.baseline else np.zeros(0)
        session.afford(1)
        _, observations = session.reset_batch()
        indices, eligibility, points, scores, rewards = [], np.zeros((0, f.coefficients.shape[1])), [], [], []
        for t in range(session.horizon):
            point, chosen, g = self.act(observations)
            session.afford(1)
            step = session.step_batch(self.action_ids[chosen])
            indices.append(f.add(point, np.zeros_like(g))[0])
            eligibility = np.vstack([settings.eligibility_decay * eligibility, g])
            f.shrink(shrink)
            change = session.discount**t * step.rewards[0] * eligibility
            if t < len(baseline):  # the baseline's share of kernel t, known as soon as it is added
                change[-1] -= baseline[t] * g[0]
            if change.any():
                move(f, settings, np.array(indices), change)
            points.append(point[0])
            scores.append(g[0])
            rewards.append(step.rewards[0])
            observations = step.observations
            if step.terminated[0] or step.truncated[0]:
                break
        episode = Episode(np.array(points), np.array(scores), np.array(rewards))
        history.append(credits(episode.rewards, session.discount, settings.eligibility_decay))
        self.end_of_step()
        return episode


def learn(session: LearnerSession, settings: Settings) -> tuple[Agent, dict]:
    """Gradient steps until `gradient_steps` or the budget runs out, then the server's evaluation."""
    if not includes(session.access, "reset"):
        fail(f"needs episodes (the reset access model or a richer one), not {session.access}")
    agent = Agent(session, settings)
    history: list[np.ndarray] = []
    steps = 0
    agent.checkpoint(0)
    while not settings.gradient_steps or steps < settings.gradient_steps:
        try:
            episodes = agent.batch_step() if settings.mode == "batch" else [agent.online_episode(history)]
        except rlbench.BudgetExhausted:
            break  # an unfinished batch or episode is dropped
        steps += 1
        agent.log.append(
            {
                "step": steps,
                "centres": len(agent.f),
                "mean_return": float(np.mean([credits(e.rewards, session.discount, 1.0)[0] for e in episodes])),
                "mean_length": float(np.mean([len(e.rewards) for e in episodes])),
            }
        )
        print(f"kernel-reinforce: {agent.log[-1]}", file=sys.stderr)
        agent.checkpoint(steps)
    agent.steps = steps
    return agent, session.evaluate_batch(agent.policy)
