"""Value iteration on the explicit model of a fully observed MDP: the fully observed reference.

The server scores the discounted return sum_{t<H} gamma^t r_t of episodes truncated at the
horizon H, so the optimal policy is non-stationary. Backward induction (Bellman 1957;
Puterman 1994, ch. 4) over the announced horizon computes it exactly:

    V_H(s) = 0
    Q_t(s, a) = R(s, a) + gamma * sum_s' P(s'|s, a) * [s' not terminal] * V_{t+1}(s')
    V_t(s) = max_a Q_t(s, a),    pi_t(s) = argmax_a Q_t(s, a)

Entering a terminal state ends the episode, hence the indicator. The agent acts with pi_t at
step t of each evaluation episode. Run with
`rlbench run --problem kakade-two-state-v1 --access explicit -- python -m rlbench_agent_value_iteration`.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

import rlbench


@dataclass
class Settings:
    access: str = "explicit"
    """Value iteration needs the full tables."""


def observation_to_state(tables: rlbench.Tables) -> np.ndarray:
    """The state behind each observation, if observations identify states; else raise ValueError."""
    o = tables.observation
    certain = o["probability"] > 0
    states, observations = o["state"][certain], o["observation"][certain]
    if len(np.unique(states)) != len(states) or len(np.unique(observations)) != len(observations):
        raise ValueError("the problem is partially observed; value iteration needs observations that identify states")
    mapping = np.full(tables.num_observations, -1, dtype=np.int64)
    mapping[observations] = states
    return mapping


def backward_induction(tables: rlbench.Tables, discount: float, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Policies pi[t, s] for t < horizon, and the values V_0(s)."""
    S, A = tables.num_states, tables.num_actions
    t = tables.transition
    row = t["state"] * A + t["action"]
    continues = ~tables.terminal[t["next_state"]]
    policy = np.zeros((horizon, S), dtype=np.int64)
    value = np.zeros(S)
    for step in reversed(range(horizon)):
        expected_next = np.bincount(row, weights=t["probability"] * continues * value[t["next_state"]], minlength=S * A)
        q = tables.reward + discount * expected_next.reshape(S, A)
        policy[step] = q.argmax(axis=1)
        value = q.max(axis=1)
    return policy, value


def main(settings: Settings) -> None:
    with rlbench.connect(access=settings.access) as session:
        tables = session.tables()
        try:
            state_of = observation_to_state(tables)
        except ValueError as error:
            sys.exit(f"value iteration: {error}")
        policy, value = backward_induction(tables, session.discount, session.horizon)
        start_value = float(tables.start["probability"] @ value[tables.start["state"]])
        record = session.evaluate_batch(lambda observations, episodes, step: policy[step, state_of[observations]])
    print(
        f"value iteration: planned value {start_value:.6f}, server score {record['score']:.6f} on {record['problem']}"
    )
