"""Dense tables of an explicit POMDP, and the exact value of a non-stationary memoryless policy on
them: PSDP's model and policy evaluation (agents/psdp), with which monte-carlo-search's study
evaluates the maps it chose."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import rlbench


@dataclass
class Model:
    """Dense tables of an explicit POMDP."""

    transition: np.ndarray  # P[s, a, s']
    observation: np.ndarray  # p[s, o]
    reward: np.ndarray  # R[s, a]
    start: np.ndarray  # start distribution over s
    continues: np.ndarray  # 1 where entering s' does not end the episode

    @classmethod
    def from_tables(cls, tables: rlbench.Tables) -> Model:
        S, A, O = tables.num_states, tables.num_actions, tables.num_observations
        transition = np.zeros((S, A, S))
        t = tables.transition
        np.add.at(transition, (t["state"], t["action"], t["next_state"]), t["probability"])
        observation = np.zeros((S, O))
        o = tables.observation
        np.add.at(observation, (o["state"], o["observation"]), o["probability"])
        start = np.zeros(S)
        np.add.at(start, tables.start["state"], tables.start["probability"])
        return cls(
            transition,
            observation,
            np.asarray(tables.reward, dtype=np.float64),
            start,
            (~np.asarray(tables.terminal)).astype(np.float64),
        )


def policy_values(model: Model, policy: np.ndarray, discount: float) -> np.ndarray:
    """V_0(s) of the non-stationary policy pi[t, o]."""
    value = np.zeros(len(model.start))
    for t in reversed(range(len(policy))):
        q = model.reward + discount * model.transition @ (model.continues * value)
        value = np.einsum("so,so->s", model.observation, q[:, policy[t]])
    return value
