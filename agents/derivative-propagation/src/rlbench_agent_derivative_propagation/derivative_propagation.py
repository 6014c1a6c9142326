"""Derivative Propagation on a factored MDP (thesis chapter 6): policy gradients by deterministic inference.

The explicit access model gives the problem as a DBN (SysAdmin: machine k's next state depends
on its own state, its parent's and its own reboot action). Each action variable k is chosen by a
log-linear local policy, one logit per configuration of the state variables it reads,

    pi_theta(a_k | s) = exp(theta[sigma_k(s), a_k]) / sum_b exp(theta[sigma_k(s), b]),  theta[., 0] = 0,

where sigma_k(s) is the state of machine k alone ("local") or of machine k and its neighbours in
the DBN ("neighbour"; on the ring: k, its parent k-1 and its child k+1). theta is shared by all
machines. Summing a_k out of machine k's transition and reward factors leaves a Bayes net over
the states alone, unrolled for T steps: variables x[t, k], factors
t_{t,k}(x[t, k] | x[t-1, pa_k]) and the start marginals. Its value is

    V(theta) = sum_{t<T} gamma^t sum_k E[r_k(x[t, pa_k])],

each expectation taken under the belief of the factor t_{t+1,k}, which reads exactly the state
variables r_k and pi_k read.

Loopy belief propagation (Algorithm 7, EP with the fully factored family q = prod_k q_k (6.9)).
A message t~_{ik} runs from factor i to each variable k it touches. The cavity of k is the
product of its other messages (q_k^{\\i}), and (6.10) sets t~_{ik}(x_k) = sum_{x \\ x_k} t_i(x)
prod_{j != k} q_j^{\\i}(x_j), normalised. Messages are refreshed one time slice at a time, every
factor of the slice at once, in forward then backward sweeps, until they stop changing.

Belief Derivative Propagation (Algorithm 8). Every message carries its derivatives with respect
to theta: (6.11) differentiates the cavity products and (6.12) the message update, both by the
product rule, with the d_theta t_i term from the policy inside the factor. Here each quantity
is an array whose channel 0 is the value and channels 1..P its P partial derivatives, and one
product rule (`times`) serves (6.11), (6.12) and the derivative of the normalisers (6.13). The
derivatives are refreshed in the same sweeps as the messages ("we interweave the steps",
6.3). The value and its gradient are read from the factor beliefs at the fixed point.

The linear fixed point, solved directly ("derivative": "solve"). At the LBP fixed point m* the
derivatives satisfy dm = J dm + b, J the Jacobian of one flooding update G (all messages from
the old ones) with respect to the messages and b its derivative with respect to theta. We solve
(I - J) dm = b by GMRES, one right-hand side per parameter, with J dm evaluated by the same
update with the policy's derivative switched off.

Gradient ascent on V / n (the value per machine, so that one step size fits every ring size),
or conjugate gradient or L-BFGS (scipy): the DP gradient is deterministic.

Departures from the thesis, and why:
  * Objective. The thesis maximises average reward over a roll-out of about 20 steps. The server
    scores the discounted return (gamma = 0.95) over 100 steps, so by default the agent unrolls
    the server's horizon and discounts with the server's gamma; its V is then an approximation
    of the server's score itself. `--average` optimises the thesis's mean reward per step instead.
  * With no evidence in the net, the messages from a factor to its parents are uniform at the
    fixed point (each child sums its CPT to 1), so LBP is the fully factored forward filter and
    converges in one forward sweep; the agent still runs the general algorithm, and checks it.
  * theta is tied across machines (the ring is symmetric); the thesis does not say.

    rlbench run --problem sysadmin-ring-v1 --access explicit --budget 0 -- \\
        python -m rlbench_agent_derivative_propagation --policy neighbour
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from typing import NoReturn

import numpy as np
import scipy.optimize
import scipy.sparse.linalg

import rlbench


@dataclass
class Settings:
    policy: str = "neighbour"
    """"local" (a machine's reboot depends on its own state) or "neighbour" (on its own and its neighbours')."""
    horizon: int = 0
    """T, the number of unrolled steps (0: the server's horizon)."""
    discount: float = -1.0
    """gamma of the approximate value (negative: the server's)."""
    average: bool = False
    """Optimise the thesis's criterion, the mean reward per step over T undiscounted steps."""
    derivative: str = "iterate"
    """"iterate" (Algorithm 8, interleaved with LBP) or "solve" (GMRES on the linear fixed-point equations)."""
    optimiser: str = "ascent"
    """"ascent" (the thesis's fixed-step gradient ascent), "cg" (conjugate gradient) or "lbfgs"."""
    step_size: float = 1.0
    """alpha of the ascent theta <- theta + alpha grad(V / n)."""
    iterations: int = 30
    """Gradient steps (ascent) or the optimiser's iteration limit (cg, lbfgs)."""
    initial_logit: float = 0.0
    """theta at the start, every logit of rebooting (0: reboot with probability 1/2)."""
    tolerance: float = 1e-10
    """LBP and DP stop when no message or derivative moves by more than this in a sweep."""
    max_sweeps: int = 50
    """Most forward-backward sweeps of LBP and DP."""
    checkpoint_every: int = 0
    """Ask the server for a checkpoint score every this many iterations while the budget can pay for one
    (its episodes' starts and steps: under explicit access the budget is for checkpoints alone; 0: none)."""
    seed: int = int(os.environ.get("RLBENCH_SEED", "0"))
    """Seed of the generator the stochastic policy samples its actions from."""


def fail(message: str) -> NoReturn:
    raise SystemExit(f"derivative-propagation: {message}")


def check(settings: Settings) -> None:
    if settings.policy not in ("local", "neighbour"):
        fail(f"--policy is local or neighbour, not {settings.policy!r}")
    if settings.derivative not in ("iterate", "solve"):
        fail(f"--derivative is iterate or solve, not {settings.derivative!r}")
    if settings.optimiser not in ("ascent", "cg", "lbfgs"):
        fail(f"--optimiser is ascent, cg or lbfgs, not {settings.optimiser!r}")
    if settings.horizon < 0 or settings.iterations < 0 or settings.checkpoint_every < 0 or settings.max_sweeps < 1:
        fail("--horizon, --iterations and --checkpoint-every must be at least 0, --max-sweeps at least 1")
    if settings.discount > 1:
        fail(f"--discount must be at most 1, not {settings.discount}")


# ---- duals: channel 0 the value, channels 1.. its partial derivatives ---------------------------


def times(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The product rule; an operand with one channel is a constant."""
    if len(x) == 1 or len(y) == 1:
        return x * y
    return np.concatenate([x[:1] * y[:1], x[:1] * y[1:] + x[1:] * y[:1]])


def normalised(x: np.ndarray) -> np.ndarray:
    """x / sum(x) over the last axis, with the quotient rule for the derivatives."""
    total = x.sum(-1, keepdims=True)
    value = x[:1] / total[:1]
    return np.concatenate([value, (x[1:] - value * total[1:]) / total[:1]])


def product(factors: list[np.ndarray]) -> np.ndarray:
    result = factors[0]
    for factor in factors[1:]:
        result = times(result, factor)
    return result


def leave_one_out(factors: list[np.ndarray]) -> list[np.ndarray]:
    """[prod_{j != i} factors_j for each i], by prefix and suffix products (no division by zeros)."""
    ones = np.ones_like(factors[0][:1])
    prefix, suffix = [ones], [ones]
    for factor in factors[:-1]:
        prefix.append(times(prefix[-1], factor))
    for factor in factors[:0:-1]:
        suffix.append(times(suffix[-1], factor))
    return [times(p, s) for p, s in zip(prefix, suffix[::-1])]


# ---- the model: the DBN with the actions summed out ---------------------------------------------


class Model:
    """The factored description, each transition factor rewritten over pa_k = its state parents
    and the state variables its action's policy reads, and each reward factor moved onto the
    transition factor whose pa_k covers it."""

    def __init__(self, factored, policy: str):
        n = len(factored.state_values)
        self.n, self.d = n, int(factored.state_values[0])
        self.actions = int(factored.action_values[0])
        if np.any(np.asarray(factored.state_values) != self.d) or np.any(
            np.asarray(factored.action_values) != self.actions
        ):
            fail("every state variable must have the same number of values, and every action variable too")
        if len(factored.action_values) != n:
            fail("needs one action variable per state variable (a machine each)")
        state_parents = [[int(v) for v in f["state_parents"]] for f in factored.transition]
        for k, f in enumerate(factored.transition):
            if list(f["action_parents"]) != [k]:
                fail(f"transition factor {k} must read action {k} alone (one agent per machine)")
        children = [[j for j in range(n) if j != k and k in state_parents[j]] for k in range(n)]
        neighbours = [[v for v in state_parents[k] if v != k] + children[k] for k in range(n)]
        sigma = [[k] + (neighbours[k] if policy == "neighbour" else []) for k in range(n)]
        parents = [state_parents[k] + [v for v in sigma[k] if v not in state_parents[k]] for k in range(n)]
        if len({len(s) for s in sigma}) != 1 or len({len(p) for p in parents}) != 1:
            fail("every machine must have as many neighbours and parents as every other (the parameters are shared)")
        self.parents = np.array(parents)  # (n, m)
        m = self.parents.shape[1]
        # digits[c, s]: the value of slot s in configuration c of pa_k (row-major).
        self.digits = np.indices((self.d,) * m).reshape(m, -1).T  # (C, m)
        configurations = len(self.digits)
        self.transition = np.stack(
            [  # (n, C, A, d)
                np.asarray(f["table"])[tuple(self.digits[:, parents[k].index(v)] for v in state_parents[k])]
                for k, f in enumerate(factored.transition)
            ]
        )
        self.reward = np.zeros((n, configurations, self.actions))  # (n, C, A)
        for f in factored.reward:
            reads, acts = [int(v) for v in f["state_parents"]], [int(a) for a in f["action_parents"]]
            if len(acts) > 1:
                fail("a reward factor may read one action variable at most")
            host = acts[0] if acts else next((k for k in range(n) if set(reads) <= set(parents[k])), None)
            if host is None or not set(reads) <= set(parents[host]):
                fail(f"reward factor over {reads} fits no transition factor's parents")
            table = np.asarray(f["table"])[tuple(self.digits[:, parents[host].index(v)] for v in reads)]
            self.reward[host] += table if acts else table[:, None]
        # sigma_index[k, c]: the row of theta that configuration c of pa_k selects.
        radix = self.d ** np.arange(len(sigma[0]) - 1, -1, -1)
        self.sigma_index = np.stack(
            [self.digits[:, [parents[k].index(v) for v in sigma[k]]] @ radix for k in range(n)]
        )  # (n, C)
        self.sigma = np.array(sigma)  # (n, |sigma|), for acting
        self.radix = radix
        self.shape = (self.d ** len(sigma[0]), self.actions - 1)  # theta's shape
        self.start = np.stack([np.asarray(p, dtype=float) for p in factored.start])
        # incoming[v]: the (k, s) slots with pa_k[s] = v, flat as k * m + s; slot_rank[k, s]: its place there.
        flat = self.parents.ravel()
        incoming = [np.flatnonzero(flat == v) for v in range(n)]
        if len({len(i) for i in incoming}) != 1:
            fail("every state variable must be read by as many factors as every other")
        self.incoming = np.array(incoming)
        rank = np.empty(n * m, dtype=int)
        for slots in incoming:
            rank[slots] = np.arange(len(slots))
        self.slot_rank = rank.reshape(n, m)

    def policy(self, theta: np.ndarray, derivatives: bool) -> np.ndarray:
        """pi(a | c) for every machine and configuration of pa_k, a dual (1 [+ P], n, C, A)."""
        logits = np.concatenate([np.zeros(self.shape[:1] + (1,)), theta.reshape(self.shape)], axis=1)
        pi = np.exp(logits - logits.max(1, keepdims=True))
        pi = (pi / pi.sum(1, keepdims=True))[self.sigma_index]  # (n, C, A)
        if not derivatives:
            return pi[None]
        # d pi(a) / d theta[r, b] = [row = r] pi(a) ([a = b] - pi(b)), b >= 1.
        rows, b = np.unravel_index(np.arange(theta.size), self.shape)
        selected = (self.sigma_index[None] == rows[:, None, None])[..., None]  # (P, n, C, 1)
        pi_b = np.moveaxis(pi[..., b + 1], -1, 0)[..., None]  # (P, n, C, 1)
        hot = (np.arange(self.actions)[None] == (b + 1)[:, None])[:, None, None]  # (P, 1, 1, A)
        return np.concatenate([pi[None], selected * pi[None] * (hot - pi_b)])

    def tables(self, theta: np.ndarray, derivatives: bool) -> tuple[np.ndarray, np.ndarray]:
        """The factors with the actions summed out: t(x' | c) (.., n, C, d) and E r(c) (.., n, C)."""
        pi = self.policy(theta, derivatives)
        return np.einsum("pkca,kcax->pkcx", pi, self.transition), np.einsum("pkca,kca->pkc", pi, self.reward)


# ---- loopy belief propagation and belief derivative propagation --------------------------------


@dataclass
class Messages:
    """down[:, t-1]: factor t_{t,k} to its child x[t, k]; up[:, t-1, k, s]: to its parent x[t-1, pa_k[s]]."""

    down: np.ndarray
    up: np.ndarray

    @classmethod
    def uniform(cls, model: Model, horizon: int, channels: int) -> Messages:
        """Algorithm 7's start, t~ = 1 (normalised), with zero derivatives in channels 1.."""
        shape = (horizon, model.n)
        down = np.concatenate([np.full((1, *shape, model.d), 1 / model.d), np.zeros((channels - 1, *shape, model.d))])
        return cls(down, np.repeat(down[:, :, :, None], model.parents.shape[1], axis=3))


def slice_update(model: Model, messages: Messages, tables, t: int):
    """One slice of (6.10) and (6.12): new messages of the factors t_{t,.} from the current
    cavities, and the expected reward of step t-1 under their beliefs."""
    transition, reward = tables
    horizon = messages.down.shape[1]
    prior = messages.down[:, t - 2] if t > 1 else model.start[None]
    # Cavities of the parents x[t-1, v] (6.11): the prior message and the other factors' up messages.
    into = messages.up[:, t - 1].reshape(len(messages.up), -1, model.d)[:, model.incoming]  # (., n, c, d)
    left_out = leave_one_out([into[:, :, r] for r in range(into.shape[2])])
    others = np.stack(left_out, axis=2)[:, model.parents, model.slot_rank]  # (., n, m, d)
    parents = normalised(times(prior[:, model.parents], others))
    if t < horizon:
        later = messages.up[:, t].reshape(len(messages.up), -1, model.d)[:, model.incoming]
        child = normalised(product([later[:, :, r] for r in range(later.shape[2])]))  # (., n, d)
    else:
        child = np.ones((1, model.n, model.d))
    slots = [parents[:, :, s, model.digits[:, s]] for s in range(model.parents.shape[1])]  # each (., n, C)
    child_sum = times(transition, child[:, :, None]).sum(-1)  # (., n, C)
    down = normalised(times(transition, product(slots)[..., None]).sum(-2))
    hot = [(model.digits[:, s, None] == np.arange(model.d)).astype(float) for s in range(len(slots))]  # (C, d)
    up = np.stack(
        [
            normalised(np.einsum("pkc,cx->pkx", times(child_sum, rest), hot[s]))
            for s, rest in enumerate(leave_one_out(slots))
        ],
        axis=2,
    )
    belief = normalised(times(child_sum, product(slots)))
    return down, up, times(belief, reward).sum((-1, -2))


def lbp_sweeps(model: Model, messages: Messages, tables, settings: Settings) -> int:
    """Algorithms 7 and 8 together: forward then backward sweeps until nothing moves by more than tolerance."""
    horizon = messages.down.shape[1]
    for sweep in range(1, settings.max_sweeps + 1):
        change = 0.0
        for t in [*range(1, horizon + 1), *range(horizon, 0, -1)]:
            down, up, _ = slice_update(model, messages, tables, t)
            change = max(change, np.abs(down - messages.down[:, t - 1]).max(), np.abs(up - messages.up[:, t - 1]).max())
            messages.down[:, t - 1], messages.up[:, t - 1] = down, up
        if change <= settings.tolerance:
            return sweep
    return settings.max_sweeps


def flood(model: Model, messages: Messages, tables, weights: np.ndarray):
    """G: every message updated from the old ones, and the weighted value sum_t w_t sum_k E r."""
    down, up, value = zip(*(slice_update(model, messages, tables, t) for t in range(1, len(weights) + 1)))
    return Messages(np.stack(down, 1), np.stack(up, 1)), np.stack(value, 1) @ weights


def solve_fixed_point(model: Model, messages: Messages, tables, weights: np.ndarray) -> Messages:
    """The derivatives of the LBP fixed point from (I - J) dm = b, by GMRES per parameter."""
    fixed = Messages(messages.down[:1], messages.up[:1])
    sizes = fixed.down[0].size, fixed.up[0].size
    b, _ = flood(model, fixed, tables, weights)
    frozen = tuple(table[:1] for table in tables)

    def minus_jacobian(vector):
        direction = Messages(
            np.stack([fixed.down[0], vector[: sizes[0]].reshape(fixed.down[0].shape)]),
            np.stack([fixed.up[0], vector[sizes[0] :].reshape(fixed.up[0].shape)]),
        )
        moved, _ = flood(model, direction, frozen, weights)
        return vector - np.concatenate([moved.down[1].ravel(), moved.up[1].ravel()])

    operator = scipy.sparse.linalg.LinearOperator((sum(sizes),) * 2, matvec=minus_jacobian)
    solutions = []
    for p in range(1, len(b.down)):
        rhs = np.concatenate([b.down[p].ravel(), b.up[p].ravel()])
        solution, info = scipy.sparse.linalg.gmres(operator, rhs, rtol=1e-12, atol=1e-14, restart=200, maxiter=50)
        if info:
            fail(f"GMRES did not converge on parameter {p - 1} (info {info})")
        solutions.append(solution)
    derivatives = np.array(solutions).reshape(len(solutions), -1)
    return Messages(
        np.concatenate([fixed.down, derivatives[:, : sizes[0]].reshape(-1, *fixed.down.shape[1:])]),
        np.concatenate([fixed.up, derivatives[:, sizes[0] :].reshape(-1, *fixed.up.shape[1:])]),
    )


def reward_weights(horizon: int, discount: float, average: bool) -> np.ndarray:
    """w_t of V = sum_{t<T} w_t sum_k E r_k(t): gamma^t, or 1/T for the average reward."""
    return np.full(horizon, 1 / horizon) if average else discount ** np.arange(horizon)


def value_and_gradient(
    model: Model, theta: np.ndarray, weights: np.ndarray, settings: Settings, gradient: bool = True
) -> tuple[float, np.ndarray, int]:
    """The LBP value V(theta) and its DP gradient (zeros if not asked for), and the sweeps LBP took."""
    tables = model.tables(theta, gradient)
    iterate = gradient and settings.derivative == "iterate"
    messages = Messages.uniform(model, len(weights), 1 + theta.size if iterate else 1)
    sweeps = lbp_sweeps(model, messages, tables if iterate else tuple(table[:1] for table in tables), settings)
    if gradient and settings.derivative == "solve":
        messages = solve_fixed_point(model, messages, tables, weights)
    _, value = flood(model, messages, tables, weights)
    return float(value[0]), (value[1:] if gradient else np.zeros(theta.size)), sweeps


# ---- acting ---------------------------------------------------------------------------------------


def act(model: Model, theta: np.ndarray, observations: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Sample every machine's action from pi_theta(. | sigma_k(s)) for a batch of states."""
    rows = np.asarray(observations, dtype=int)[:, model.sigma] @ model.radix  # (B, n)
    logits = np.concatenate([np.zeros(rows.shape + (1,)), theta.reshape(model.shape)[rows]], axis=-1)
    pi = np.exp(logits - logits.max(-1, keepdims=True))
    cumulative = np.cumsum(pi / pi.sum(-1, keepdims=True), axis=-1)
    return np.minimum((rng.random(rows.shape)[..., None] > cumulative).sum(-1), model.actions - 1)


# ---- learning -------------------------------------------------------------------------------------


def learn(
    session: rlbench.Session, settings: Settings, rng: np.random.Generator
) -> tuple[Model, np.ndarray, list[dict]]:
    """Optimise theta on the DP gradient; returns the model, theta and one history row per iteration."""
    model = Model(session.factored(), settings.policy)
    horizon = settings.horizon or session.horizon
    discount = session.discount if settings.discount < 0 else settings.discount
    weights = reward_weights(horizon, discount, settings.average)
    theta = np.full(int(np.prod(model.shape)), settings.initial_logit)
    history: list[dict] = []
    started = time.perf_counter()

    def record(theta, value, gradient):
        row = {
            "iteration": len(history),
            "seconds": time.perf_counter() - started,
            "approximate_value": value,
            "gradient_norm": float(np.linalg.norm(gradient)),
            "theta": theta.tolist(),
        }
        if (
            settings.checkpoint_every
            and row["iteration"] % settings.checkpoint_every == 0
            and session.checkpoint_cost <= session.remaining
        ):
            policy = lambda observations, episodes, step: act(model, theta, observations, rng)
            row["server_score"] = session.evaluate_batch(policy, checkpoint=True)["score"]
        history.append(row)
        print(
            f"iteration {row['iteration']}: V_LBP = {value:.4f}, |grad| = {row['gradient_norm']:.3g}"
            + (f", server {row['server_score']:.4f}" if "server_score" in row else ""),
            file=sys.stderr,
        )

    if settings.optimiser == "ascent":
        for _ in range(settings.iterations):
            value, gradient, _ = value_and_gradient(model, theta, weights, settings)
            record(theta.copy(), value, gradient)
            theta = theta + settings.step_size * gradient / model.n
        value, gradient, _ = value_and_gradient(model, theta, weights, settings)
        record(theta.copy(), value, gradient)
    else:

        def negative(x):
            value, gradient, _ = value_and_gradient(model, x, weights, settings)
            return -value / model.n, -gradient / model.n

        value, gradient, _ = value_and_gradient(model, theta, weights, settings)
        record(theta.copy(), value, gradient)
        theta = scipy.optimize.minimize(
            negative,
            theta,
            jac=True,
            method="CG" if settings.optimiser == "cg" else "L-BFGS-B",
            options={"maxiter": settings.iterations},
            callback=lambda x: record(x.copy(), *value_and_gradient(model, x, weights, settings)[:2]),
        ).x
    return model, theta, history


def main(settings: Settings) -> None:
    check(settings)
    rng = np.random.default_rng(settings.seed)
    with rlbench.connect() as session:
        if session.access != "explicit" or session.welcome.get("explicit_form") != "factored":
            fail(f"needs the explicit access model of a factored problem, not {session.access}")
        model, theta, history = learn(session, settings, rng)
        record = session.evaluate_batch(lambda observations, episodes, step: act(model, theta, observations, rng))
    print(
        f"derivative propagation, {settings.policy} policy: V_LBP = {history[-1]['approximate_value']:.4f} "
        f"after {len(history) - 1} iterations; server score {record['score']:.4f} on {record['problem']}"
    )
