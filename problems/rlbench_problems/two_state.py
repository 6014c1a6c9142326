"""Kakade's two-state MDP, the covariant-gradient example of thesis sections 5.1.2 and 5.6."""

from __future__ import annotations

import numpy as np

from rlbench.protocol.spaces import Discrete
from rlbench_server.problem import ExplicitProblem, Tables

STAY, SWITCH = 0, 1


class KakadeTwoState(ExplicitProblem):
    """Two states, two actions: stay or switch. Staying in state 1 pays best.

    ## Description
    Kakade (2002) and Bagnell & Schneider (2003) use this MDP to show that the standard policy
    gradient crawls where the natural (covariant) gradient does not: a policy that mostly stays
    in state 0 sees state 1 too rarely to learn that it pays twice as much.

    ## Spaces
    | space       | type        | meaning                          |
    |-------------|-------------|----------------------------------|
    | state       | Discrete(2) | 0 or 1                           |
    | observation | Discrete(2) | the state itself (fully observed)|
    | action      | Discrete(2) | 0 = stay, 1 = switch             |

    ## Dynamics
    Deterministic: stay keeps the state, switch moves to the other state.

    ## Reward
    r(0, stay) = 1, r(1, stay) = 2, r(s, switch) = 0.

    ## Start, termination, truncation
    Every episode starts in state 0. No state is terminal; episodes are truncated after
    `horizon` = 100 steps. Discount gamma = 0.9, so the optimal discounted return (switch
    once, then stay) is 2 * (gamma - gamma^100) / (1 - gamma) = 17.99952..., and always
    staying in 0 earns (1 - gamma^100) / (1 - gamma) = 9.99973...

    ## Source
    Rewards and dynamics: the public Java library didmar/jrl, TwoStateMDP.java, citing
    Kakade 2002. The discount and horizon are our choice (the thesis reports average
    reward); they are fixed by the version.

    ## Version history
    - v1: first version.
    """

    id = "kakade-two-state"
    version = 1
    observation_space = Discrete(2)
    action_space = Discrete(2)
    state_space = Discrete(2)
    discount = 0.9
    horizon = 100
    reward_range = (0.0, 2.0)

    def tables(self) -> Tables:
        states = np.array([0, 0, 1, 1])
        actions = np.array([STAY, SWITCH, STAY, SWITCH])
        return Tables(
            num_states=2,
            num_actions=2,
            num_observations=2,
            transition={
                "state": states,
                "action": actions,
                "next_state": np.array([0, 1, 1, 0]),
                "probability": np.ones(4),
            },
            observation={"state": np.array([0, 1]), "observation": np.array([0, 1]), "probability": np.ones(2)},
            reward=np.array([[1.0, 0.0], [2.0, 0.0]]),
            start={"state": np.array([0]), "probability": np.array([1.0])},
            terminal=np.zeros(2, dtype=bool),
        )
