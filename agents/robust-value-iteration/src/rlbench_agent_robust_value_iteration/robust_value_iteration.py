"""Robust value iteration (thesis Algorithm 13) over factored-convex uncertainty sets.

The true transition model is only known to lie in a set whose (s, a) rows vary independently
(SPEC.md 7.2, `uncertainty`; thesis Definition 9.2.1). A disturber ("Nature") picks each row
from its set to hurt the controller, one step at a time, and the controller maximises against
it. Backward induction over the horizon H the server scores:

    V_H(s) = 0
    Q_t(s, a) = R(s, a) + min_{p in P_sa} sum_s' p(s') * gamma * [s' not terminal] * V_{t+1}(s')
    V_t(s) = max_a Q_t(s, a),    pi_t(s) = argmax_a Q_t(s, a)

With `--infinite` the same backup is iterated to its fixed point (discount < 1), as Algorithm 13
writes it, for a stationary policy. The inner minimisation has a fast solution for each set kind
(interval sets, KL balls, the H-infinity game and, with `--minimax`, the whole simplex over each
row's next states): those, the padded model and the backward induction are
rlbench_agent_shared.robust_planning, which guaranteed-performance plans with too.

For factored-convex sets the dynamic game's value is also the static game's (Theorem 9.4.1):
the robust policy's value is guaranteed against every model in the set. `--disturber max`
turns Nature into an ally (the optimism of MBIE, thesis 9.6.1). The agent plans the robust and
the nominal policy, prints what each is worth on the nominal model and in the worst case, and
lets the server score one of them (`--plan`) on its nominal model:

    rlbench run --problem robust-path-planning-v1 --access explicit -- \\
        python -m rlbench_agent_robust_value_iteration --plan robust
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

import rlbench
from rlbench_agent_shared.robust_planning import (
    KL_DIRECTIONS,
    Model,
    UncertaintySet,
    act,
    backup,
    backward_induction,
    kl_set,
    nominal_set,
)


@dataclass
class Settings:
    plan: str = "robust"
    """The policy the server scores: "robust" (against the set) or "nominal" (value iteration on the nominal model)."""
    kl: float | None = None
    """Replace the problem's set by a KL ball of this radius around every nominal row (for problems without one)."""
    kl_direction: str = "nominal_to_model"
    """The --kl ball: KL(N || P) <= radius ("nominal_to_model", the thesis's KL-divergence ball) or KL(P || N)."""
    minimax: bool = False
    """Replace the problem's set by the whole simplex over each row's listed next states (Heger's minimax)."""
    energy: float = 0.0
    """lambda of the H-infinity game (9.4): the disturber pays lambda * S(i, j), S = 1 - N(j|i,a) / max_j' N(j'|i,a)."""
    disturber: str = "min"
    """"min": Nature hurts the controller (robust); "max": Nature helps it (optimistic, as in MBIE)."""
    horizon: int | None = None
    """Plan over this many steps instead of the server's horizon; past it the agent acts with pi_0."""
    infinite: bool = False
    """Iterate the discounted backup to its fixed point for a stationary policy (needs discount < 1)."""
    tolerance: float = 1e-10
    """--infinite stops when no state's value changes by more than this in one sweep."""


def uncertainty_set(model: Model, tables: rlbench.Tables, settings: Settings) -> UncertaintySet:
    """The set to plan against: the problem's own (default), or the one the settings ask for."""
    if settings.energy < 0 or not np.isfinite(settings.energy):
        raise SystemExit(f"robust value iteration: --energy must be a finite lambda >= 0, got {settings.energy}")
    if settings.energy and settings.disturber != "min":
        raise SystemExit("robust value iteration: --energy is a cost the disturber pays; it needs --disturber min")
    rows = len(model.nominal)
    if settings.kl is not None:
        if not settings.kl >= 0 or not np.isfinite(settings.kl):
            raise SystemExit(f"robust value iteration: --kl needs a finite radius >= 0, got {settings.kl}")
        chosen = kl_set(model, np.full(rows, float(settings.kl)), settings.kl_direction)
    elif settings.minimax:
        chosen = UncertaintySet("simplex", model.nominal, model.listed)
    elif tables.uncertainty is None:
        raise SystemExit(
            "robust value iteration: the problem describes no uncertainty set; pass --kl EPSILON "
            "(a KL ball around the nominal rows) or --minimax"
        )
    elif tables.uncertainty["kind"] == "interval":
        low, high = model.column(tables.uncertainty["low"]), model.column(tables.uncertainty["high"])
        if np.any(low.sum(axis=1) > 1 + 1e-9) or np.any(high.sum(axis=1) < 1 - 1e-9):
            raise SystemExit(
                "robust value iteration: the problem's interval set has an empty row "
                "(its lows sum above 1 or its highs below 1)"
            )
        chosen = UncertaintySet("interval", model.nominal, model.listed & (high > 0), low=low, high=high)
    elif tables.uncertainty["kind"] == "kl":
        chosen = kl_set(model, np.asarray(tables.uncertainty["radius"], dtype=float), tables.uncertainty["direction"])
    else:
        raise SystemExit(f"robust value iteration: unknown uncertainty kind {tables.uncertainty['kind']!r}")
    if settings.energy:
        most_likely = model.nominal.max(axis=1, keepdims=True)
        chosen.energy = np.where(model.listed, 1.0 - model.nominal / most_likely, 0.0)
        chosen.coefficient = float(settings.energy)
        if chosen.anywhere:
            chosen.energy = np.hstack([chosen.energy, np.ones((rows, 1))])
    return chosen


def robust_value_iteration(
    model: Model,
    chosen: UncertaintySet,
    discount: float,
    tolerance: float,
    disturber: str = "min",
    max_sweeps: int = 100_000,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Algorithm 13 as written: the discounted backup until V converges. A stationary policy (1, S), V, sweeps."""
    if not 0 <= discount < 1:
        raise SystemExit(f"robust value iteration: --infinite needs a discount below 1 (the problem's is {discount})")
    S, A = model.reward.shape
    value = np.zeros(S)
    for sweep in range(1, max_sweeps + 1):
        q = model.reward + backup(
            model, chosen, discount * model.continues * value, np.arange(S * A), disturber
        ).reshape(S, A)
        new_value = q.max(axis=1)
        if np.max(np.abs(new_value - value)) <= tolerance:
            return q.argmax(axis=1)[None, :], new_value, sweep
        value = new_value
    raise SystemExit(f"robust value iteration: no convergence to {tolerance} in {max_sweeps} sweeps")


def plan(model: Model, chosen: UncertaintySet, discount: float, horizon: int, settings: Settings):
    """The policy and its planned values under `chosen`, finite-horizon or (with --infinite) stationary."""
    if settings.infinite:
        policy, value, _ = robust_value_iteration(model, chosen, discount, settings.tolerance, settings.disturber)
        return policy, value
    return backward_induction(model, chosen, discount, horizon, settings.disturber)


def main(settings: Settings) -> None:
    if settings.horizon is not None and settings.horizon < 1:
        raise SystemExit(f"robust value iteration: --horizon must be at least 1, got {settings.horizon}")
    if not settings.tolerance > 0:
        raise SystemExit(f"robust value iteration: --tolerance must be positive, got {settings.tolerance}")
    with rlbench.connect(access="explicit") as session:
        tables = session.tables()
        model = Model.from_tables(tables)
        chosen = uncertainty_set(model, tables, settings)
        nominal = nominal_set(model)
        gamma, horizon = session.discount, settings.horizon or session.horizon
        robust_policy, robust_planned = plan(model, chosen, gamma, horizon, settings)
        nominal_policy, nominal_planned = plan(model, nominal, gamma, horizon, settings)
        values = {}  # what each policy is worth over the server's horizon, in the worst case and on the nominal model
        for name, policy in (("robust", robust_policy), ("nominal", nominal_policy)):
            for model_name, which in (("worst case", chosen), ("nominal", nominal)):
                _, value = backward_induction(model, which, gamma, session.horizon, settings.disturber, policy)
                values[name, model_name] = float(model.start @ value)
        scored = robust_policy if settings.plan == "robust" else nominal_policy
        record = session.evaluate_batch(lambda observations, episodes, step: act(scored, step)[observations])
    print(
        f"robust value iteration ({chosen.kind} set, disturber {settings.disturber}): planned values "
        f"robust {model.start @ robust_planned:.6f}, nominal {model.start @ nominal_planned:.6f}"
    )
    against = "worst-case" if settings.disturber == "min" else "best-case"
    for name in ("robust", "nominal"):
        print(
            f"  {name} policy: {against} value {values[name, 'worst case']:.6f}, "
            f"nominal value {values[name, 'nominal']:.6f}"
        )
    print(f"  server score of the {settings.plan} policy: {record['score']:.6f} on {record['problem']}")


def parse(arguments: list[str] | None = None) -> Settings:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plan", choices=["robust", "nominal"], default=Settings.plan)
    sets = parser.add_mutually_exclusive_group()
    sets.add_argument("--kl", type=float, metavar="EPSILON", help="a KL ball of this radius around the nominal rows")
    sets.add_argument("--minimax", action="store_true", help="the whole simplex over each row's next states")
    parser.add_argument("--kl-direction", choices=KL_DIRECTIONS, default=Settings.kl_direction)
    parser.add_argument("--energy", type=float, default=Settings.energy, metavar="LAMBDA")
    parser.add_argument("--disturber", choices=["min", "max"], default=Settings.disturber)
    parser.add_argument("--horizon", type=int)
    parser.add_argument("--infinite", action="store_true")
    parser.add_argument("--tolerance", type=float, default=Settings.tolerance)
    a = parser.parse_args(arguments)
    return Settings(a.plan, a.kl, a.kl_direction, a.minimax, a.energy, a.disturber, a.horizon, a.infinite, a.tolerance)
