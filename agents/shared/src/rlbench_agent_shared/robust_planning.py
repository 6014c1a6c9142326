"""Robust dynamic programming over factored-convex uncertainty sets (thesis ch. 9): the inner
problems, the model and its sets as padded rows, and robust backward induction. Robust value
iteration (agents/robust-value-iteration) plans with them, and guaranteed-performance plans in
its KL confidence sets with them.

The true transition model is only known to lie in a set whose (s, a) rows vary independently
(SPEC.md 7.2, `uncertainty`; thesis Definition 9.2.1). A disturber ("Nature") picks each row
from its set to hurt the controller, one step at a time, and the controller maximises against
it (`disturber="max"` turns Nature into an ally: MBIE's optimism, 9.6.1):

    Q_t(s, a) = R(s, a) + min_{p in P_sa} sum_s' p(s') * gamma * [s' not terminal] * V_{t+1}(s')

The inner minimisation is a convex program with a fast solution for each set kind (the functions
`*_worst_case` below, each working on many rows at once):

- interval sets (low <= p <= high): sort the next-state values and pour the free mass greedily;
- KL balls (thesis 9.4.1): a one-dimensional monotone root search in the dual multiplier;
- the H-infinity game (eq. 9.4): the disturber also pays lambda * S(i, j) for each transition;
- the whole simplex over each row's next states (Heger's minimax), the thesis's over-cautious foil.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import elementwise

import rlbench

# ---- the inner problems: each solves one convex program per row, for many rows at once ----------
#
# Rows are padded arrays of shape (R, K): entry k of row r is one possible next state, with its
# value values[r, k]. Each function returns the minimum of E_p[values] over its set, shape (R,),
# and the minimising distribution p, shape (R, K).


def interval_worst_case(values: np.ndarray, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """min_p E_p[values] subject to low <= p <= high and sum_k p_k = 1 (a linear program).

    The optimum is greedy: every entry starts at its lower bound, and the mass left over is
    poured into the entries in order of increasing value, each filled up to its upper bound
    before the next gets any. Padding entries have low = high = 0.
    """
    order = np.argsort(values, axis=1, kind="stable")
    room = np.take_along_axis(high - low, order, axis=1)
    left = 1.0 - low.sum(axis=1, keepdims=True)
    poured_before = np.cumsum(room, axis=1) - room
    distribution = np.empty_like(values)
    np.put_along_axis(
        distribution, order, np.take_along_axis(low, order, axis=1) + np.clip(left - poured_before, 0.0, room), axis=1
    )
    return (distribution * values).sum(axis=1), distribution


KL_DIRECTIONS = ("nominal_to_model", "model_to_nominal")
_LOG_X_RANGE = 700.0
"""The dual multiplier is searched as log x in [-700, 700], within float64's range."""
_ROOT_TOLERANCES = {"xatol": 1e-12, "xrtol": 0.0, "fatol": 1e-14, "frtol": 0.0}
"""log x to 1e-12, or the divergence within 1e-14 of the radius: the value is then exact to ~1e-12 of its span."""


def _tilted(u: np.ndarray, nominal: np.ndarray, x: np.ndarray, direction: str) -> tuple[np.ndarray, np.ndarray]:
    """The dual's candidate worst case p_x for the multiplier x >= 0, and its divergence from the nominal.

    model_to_nominal: p_x ~ q exp(-u x), the Gibbs tilt of min_p E_p[u] + KL(p||q) / x;
    nominal_to_model: p_x ~ q / (1 + u x), the stationary point p* = lambda q / (v + mu) of (9.6)
    with the shift mu = 1 / x. Both divergences grow from 0 (x = 0, p = q) as x grows.
    """
    x = x[:, None]
    if direction == "model_to_nominal":
        weight = nominal * np.exp(-u * x)  # u >= 0 and u = 0 somewhere on the support: no overflow, no zero sum
        normaliser = weight.sum(axis=1, keepdims=True)
        p = weight / normaliser
        divergence = -(p * u * x).sum(axis=1) - np.log(normaliser[:, 0])
    else:
        shrink = 1.0 + u * x
        normaliser = (nominal / shrink).sum(axis=1, keepdims=True)
        p = nominal / shrink / normaliser
        divergence = (nominal * np.log(shrink)).sum(axis=1) + np.log(normaliser[:, 0])
    return p, divergence


def kl_worst_case(
    values: np.ndarray, nominal: np.ndarray, radius: np.ndarray, direction: str, allowed: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """min_p E_p[values] over a KL ball: KL(q || p) <= radius ("nominal_to_model") or KL(p || q) <= radius.

    Lagrange duality (thesis 9.4.1) leaves one multiplier per row, found by a bracketing root
    search (scipy's elementwise Chandrupatla) on the monotone curve "divergence of p_x = radius".
    KL(p || q) keeps p on q's support; KL(q || p) does not see mass where q = 0, so p may also
    use the `allowed` entries (default: none) of nominal probability 0. Where such an entry is
    the lowest, the dual constraint mu >= -v of that entry can bind (the thesis's derivation
    leaves those entries out): then p_k = lambda q_k / u_k, u = v - min v, and the rest of the
    mass sits on that entry. Radius 0 gives the nominal expectation; a huge radius the minimum.
    """
    values, nominal, radius = np.asarray(values, float), np.asarray(nominal, float), np.asarray(radius, float)
    support = nominal > 0
    candidates = support | (allowed if allowed is not None and direction == "nominal_to_model" else False)
    lowest = np.where(candidates, values, np.inf).min(axis=1)
    span = np.where(candidates, values, -np.inf).max(axis=1) - lowest
    u = np.where(candidates, values - lowest[:, None], 0.0) / np.where(span > 0, span, 1.0)[:, None]  # in [0, 1]
    distribution = nominal.copy()
    free = (radius > 0) & (support & (u > 0)).any(axis=1)  # elsewhere the nominal row is already the minimum
    if direction == "model_to_nominal":
        at_lowest = support & (u == 0)
        mass = (nominal * at_lowest).sum(axis=1)
        boundary = free & (-np.log(np.maximum(mass, 1e-300)) <= radius)  # q conditioned on the argmin fits
        distribution[boundary] = (nominal * at_lowest)[boundary] / mass[boundary, None]
    else:
        outside = candidates & ~support & (u == 0)
        off = free & outside.any(axis=1) & ~(support & (u == 0)).any(axis=1)  # the minimum lies off the support
        safe_u = np.where(support, u, 1.0)  # > 0 on the support of the rows `off`
        limit = np.full(len(u), np.inf)
        limit[off] = (nominal[off] * np.log(safe_u[off])).sum(axis=1) + np.log((nominal[off] / safe_u[off]).sum(axis=1))
        boundary = off & (limit <= radius)  # the divergence as x -> infinity still fits in the ball
        rows = np.flatnonzero(boundary)
        scale = np.exp((nominal[rows] * np.log(safe_u[rows])).sum(axis=1) - radius[rows])
        inside = np.where(support[rows], scale[:, None] * nominal[rows] / safe_u[rows], 0.0)
        first_outside = outside[rows].argmax(axis=1)
        inside[np.arange(len(rows)), first_outside] = 1.0 - inside.sum(axis=1)
        distribution[rows] = inside
    interior = np.flatnonzero(free & ~boundary)
    if len(interior):

        def excess(log_x, row):
            return _tilted(u[row], nominal[row], np.exp(log_x), direction)[1] - radius[row]

        root = np.full(len(interior), _LOG_X_RANGE)
        solving = excess(root, interior) > 0  # elsewhere (a huge radius) p_x at the cap is within e^-700 of the minimum
        rows = interior[solving]
        # Both divergences are x^2 Var_q(u) / 2 + O(x^3): start the bracket where that equals the radius.
        mean = (nominal[rows] * u[rows]).sum(axis=1, keepdims=True)
        variance = (nominal[rows] * (u[rows] - mean) ** 2).sum(axis=1)
        guess = np.clip(
            0.5 * np.log(2 * radius[rows] / np.maximum(variance, 1e-300)), -_LOG_X_RANGE + 2, _LOG_X_RANGE - 2
        )
        bracket = elementwise.bracket_root(
            excess, guess - 1, guess + 1, xmin=-_LOG_X_RANGE, xmax=_LOG_X_RANGE, args=(rows,)
        )
        root[solving] = elementwise.find_root(excess, bracket.bracket, args=(rows,), tolerances=_ROOT_TOLERANCES).x
        distribution[interior] = _tilted(u[interior], nominal[interior], np.exp(root), direction)[0]
    return (distribution * values).sum(axis=1), distribution


def energy_worst_case(
    values: np.ndarray, energy: np.ndarray, coefficient: float, worst_case
) -> tuple[np.ndarray, np.ndarray]:
    """The H-infinity backup (9.4): min_{p in the set} E_p[values + coefficient * S], S >= 0 the energy
    the disturber spends on each transition. `worst_case(values)` minimises E_p[values] over the set."""
    return worst_case(values + coefficient * energy)


# ---- the model and its set, as padded rows ------------------------------------------------------


@dataclass
class Model:
    """A fully observed explicit MDP, its rows padded to (S*A, K) (row s*A + a is (s, a))."""

    reward: np.ndarray  # R[s, a]
    continues: np.ndarray  # 1 where entering s' does not end the episode
    start: np.ndarray  # start distribution over s
    next_state: np.ndarray  # (S*A, K); -1 pads, and marks the "any state" column of a KL(N||P) ball
    nominal: np.ndarray  # (S*A, K), the transition table
    listed: np.ndarray  # (S*A, K) bool, the entries of the transition table
    entry: np.ndarray  # (S*A, K), which coordinate-list entry each cell holds (-1: none)

    @classmethod
    def from_tables(cls, tables: rlbench.Tables) -> Model:
        S, A = tables.num_states, tables.num_actions
        o = tables.observation
        if (
            tables.num_observations != S
            or not np.array_equal(np.sort(o["state"]), np.arange(S))
            or not np.all((o["state"] == o["observation"]) & (o["probability"] == 1.0))
        ):
            raise SystemExit(
                "robust value iteration: the problem is not fully observed (SPEC.md 7.2 asks for the "
                "identity observation table); this agent plans on states"
            )
        t = tables.transition
        keys = t["state"] * A + t["action"]
        order = np.argsort(keys, kind="stable")
        counts = np.bincount(keys, minlength=S * A)
        slot = np.arange(len(keys)) - np.repeat(np.cumsum(counts) - counts, counts)
        entry = np.full((S * A, counts.max()), -1)
        entry[keys[order], slot] = order
        listed = entry >= 0
        start = np.zeros(S)
        np.add.at(start, tables.start["state"], tables.start["probability"])
        return cls(
            np.asarray(tables.reward, dtype=float),
            (~np.asarray(tables.terminal)).astype(float),
            start,
            np.where(listed, t["next_state"][entry], -1),
            np.where(listed, t["probability"][entry], 0.0),
            listed,
            entry,
        )

    def column(self, values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """A per-entry column of the tables (aligned with `transition`), padded like the rows."""
        return np.where(self.listed, np.asarray(values, dtype=float)[self.entry], fill)


@dataclass
class UncertaintySet:
    """One convex set per (s, a) row (factored-convex); `worst_case` solves the inner problem."""

    kind: str  # "nominal", "interval", "kl" or "simplex"
    nominal: np.ndarray
    allowed: np.ndarray  # entries that may carry mass
    low: np.ndarray | None = None
    high: np.ndarray | None = None
    radius: np.ndarray | None = None
    direction: str = "nominal_to_model"
    energy: np.ndarray | None = None
    coefficient: float = 0.0

    @property
    def anywhere(self) -> bool:
        """KL(N || P) lets the disturber send mass to any state: the rows carry one extra column for it."""
        return self.kind == "kl" and self.direction == "nominal_to_model"

    def worst_case(self, values: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """min over each row's set of E_p[values (+ coefficient * energy)], for the rows `rows`."""

        def plain(shifted):
            if self.kind == "nominal":
                return (self.nominal[rows] * shifted).sum(axis=1), self.nominal[rows]
            if self.kind == "kl":
                assert self.radius is not None  # the fields a kind uses are set with it
                return kl_worst_case(shifted, self.nominal[rows], self.radius[rows], self.direction, self.allowed[rows])
            if self.kind == "simplex":
                return interval_worst_case(shifted, np.zeros_like(shifted), self.allowed[rows].astype(float))
            assert self.low is not None and self.high is not None
            return interval_worst_case(shifted, self.low[rows], self.high[rows])

        if self.coefficient == 0:
            return plain(values)
        assert self.energy is not None  # given with a nonzero coefficient
        return energy_worst_case(values, self.energy[rows], self.coefficient, plain)


def nominal_set(model: Model) -> UncertaintySet:
    return UncertaintySet("nominal", model.nominal, model.listed)


def kl_set(model: Model, radius: np.ndarray, direction: str) -> UncertaintySet:
    """A KL ball of the given radius (one per row) around the nominal rows."""
    if direction not in KL_DIRECTIONS:
        raise SystemExit(f"robust value iteration: the KL direction must be one of {KL_DIRECTIONS}, got {direction!r}")
    if direction == "model_to_nominal":
        return UncertaintySet("kl", model.nominal, model.listed, radius=radius, direction=direction)
    extra = np.ones((len(radius), 1), dtype=bool)  # the last column stands for "any state at all"
    return UncertaintySet(
        "kl",
        np.hstack([model.nominal, np.zeros((len(radius), 1))]),
        np.hstack([model.listed, extra]),
        radius=radius,
        direction=direction,
    )


# ---- dynamic programming --------------------------------------------------------------------------


def backup(
    model: Model, chosen: UncertaintySet, continuation: np.ndarray, rows: np.ndarray, disturber: str = "min"
) -> np.ndarray:
    """For each row (s*A + a) in `rows`: min (or max, for an optimistic disturber) over its set of
    E_p[continuation(s')], continuation(s') = gamma * [s' not terminal] * V(s')."""
    sign = 1.0 if disturber == "min" else -1.0
    signed = sign * continuation
    values = signed[model.next_state[rows]]
    if chosen.anywhere:
        values = np.hstack([values, np.full((len(rows), 1), signed.min())])
    return sign * chosen.worst_case(values, rows)[0]


def act(policy: np.ndarray, step: int) -> np.ndarray:
    """pi_t for t < T; past the planned horizon (and for a stationary policy) the T-step look-ahead pi_0."""
    return policy[step] if step < len(policy) else policy[0]


def backward_induction(
    model: Model,
    chosen: UncertaintySet,
    discount: float,
    horizon: int,
    disturber: str = "min",
    policy: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Finite-horizon robust dynamic programming: the policy pi[t, s] and V_0(s).

    Without `policy`, the controller maximises (Algorithm 13 over H steps). With one, it follows
    that policy and the result is the policy's value against the disturber (its worst case over
    the set, or its exact value under the nominal set).
    """
    S, A = model.reward.shape
    every_state = np.arange(S)
    plan = np.zeros((horizon, S), dtype=np.int64)
    value = np.zeros(S)
    for t in reversed(range(horizon)):
        continuation = discount * model.continues * value
        if policy is None:
            q = model.reward + backup(model, chosen, continuation, np.arange(S * A), disturber).reshape(S, A)
            plan[t] = q.argmax(axis=1)
            value = q[every_state, plan[t]]
        else:
            plan[t] = act(policy, t)
            value = model.reward[every_state, plan[t]] + backup(
                model, chosen, continuation, every_state * A + plan[t], disturber
            )
    return plan, value
