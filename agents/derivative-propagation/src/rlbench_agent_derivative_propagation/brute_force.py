"""The exact value of a log-linear policy on a small SysAdmin ring, by brute force over the joint.

A reference for the tests and for reproduce_accuracy, written from the factored description
and the policy's definition in the README (not from the agent's Model): forward propagation of
the distribution over all 2^n joint states, with the actions summed out, and central
differences of that value for the gradient.
"""

from __future__ import annotations

import itertools

import numpy as np

from rlbench.client import Factored


def policy_table(factored: Factored, theta: np.ndarray, policy: str) -> np.ndarray:
    """P(reboot_k | s) for every joint state s (rows) and machine k, written from the README's definition:
    the logit is theta[own] (local) or theta[own, parent, child] (neighbour), row-major."""
    n = len(factored.state_values)
    states = np.array(list(itertools.product(range(2), repeat=n)))
    if policy == "local":
        rows = states
    else:
        rows = 4 * states + 2 * np.roll(states, 1, axis=1) + np.roll(states, -1, axis=1)
    return 1 / (1 + np.exp(-theta[rows]))


def exact_value(factored: Factored, theta: np.ndarray, policy: str, horizon: int, discount: float) -> float:
    """sum_{t<T} gamma^t E[r(s_t, a_t)] by forward propagation of the joint distribution over 2^n states."""
    n = len(factored.state_values)
    states = np.array(list(itertools.product(range(2), repeat=n)))
    reboot = policy_table(factored, theta, policy)
    p_working = np.zeros((len(states), n))  # P(machine k working next | s), the action summed out
    reward = np.zeros(len(states))
    for k, f in enumerate(factored.transition):
        own, parent = states[:, f["state_parents"][0]], states[:, f["state_parents"][1]]
        p_working[:, k] = (1 - reboot[:, k]) * f["table"][own, parent, 0, 1] + reboot[:, k] * f["table"][
            own, parent, 1, 1
        ]
    for k, f in enumerate(factored.reward):
        own = states[:, f["state_parents"][0]]
        reward += (1 - reboot[:, k]) * f["table"][own, 0] + reboot[:, k] * f["table"][own, 1]
    transition = np.prod(np.where(states[None, :, :] == 1, p_working[:, None, :], 1 - p_working[:, None, :]), axis=2)
    distribution = np.prod(
        [np.where(states[:, k] == 1, factored.start[k][1], factored.start[k][0]) for k in range(n)], axis=0
    )
    value = 0.0
    for t in range(horizon):
        value += discount**t * distribution @ reward
        distribution = distribution @ transition
    return value


def exact_gradient(factored, theta, policy, horizon, discount, h=1e-5) -> np.ndarray:
    """Central differences of the exact value (its error, O(h^2), is far below the tolerances used)."""
    return np.array(
        [
            (
                exact_value(factored, theta + h * e, policy, horizon, discount)
                - exact_value(factored, theta - h * e, policy, horizon, discount)
            )
            / (2 * h)
            for e in np.eye(theta.size)
        ]
    )
