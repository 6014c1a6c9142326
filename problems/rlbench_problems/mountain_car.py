"""The standard mountain car of Sutton & Barto, as used in thesis sections 4.5.1 and 9.5.2."""

from __future__ import annotations

import numpy as np

from rlbench.protocol.spaces import Box, Discrete
from rlbench_server.problem import GenerativeProblem, Transition, TransitionBatch, uniforms

MIN_POSITION, MAX_POSITION = -1.2, 0.5
MAX_SPEED = 0.07
GOAL_POSITION = 0.5
FORCE = 0.001
GRAVITY = 0.0025
START_LOW, START_HIGH = -0.6, -0.4


def step(position, velocity, action):
    """One step of the standard dynamics: (x, v) and an action in {0, 1, 2} give (x', v').

    Elementwise, so it serves one state (floats) and a batch (arrays) with the same arithmetic.
    """
    velocity = np.minimum(
        np.maximum(velocity + FORCE * (action - 1) - GRAVITY * np.cos(3 * position), -MAX_SPEED), MAX_SPEED
    )  # np.clip would do, at twice the cost on the small batches of single steps
    position = np.minimum(np.maximum(position + velocity, MIN_POSITION), MAX_POSITION)
    return position, np.where(position == MIN_POSITION, 0.0, velocity)


def pairs(positions: np.ndarray, velocities) -> np.ndarray:
    """A batch of states [x, v], shape (N, 2) (filled in place: np.stack costs more on small batches)."""
    states = np.empty((len(positions), 2))
    states[:, 0], states[:, 1] = positions, velocities
    return states


def start_positions(generators) -> np.ndarray:
    """x0 ~ Uniform[-0.6, -0.4] for each instance, exactly as `rng.uniform(-0.6, -0.4)` draws it."""
    return START_LOW + (START_HIGH - START_LOW) * uniforms(generators, 1)[:, 0]


class MountainCar(GenerativeProblem):
    """An under-powered car must rock back and forth to climb out of a valley.

    ## Spaces
    | space              | type                                         | units                 |
    |--------------------|----------------------------------------------|-----------------------|
    | state, observation | Box(low=[-1.2, -0.07], high=[0.5, 0.07]) f64 | [position, velocity]  |
    | action             | Discrete(3)                                  | 0 push left, 1 none, 2 push right |

    The problem is fully observed: the observation is the state.

    ## Dynamics (deterministic given the state and action)
        v' = clip(v + 0.001 * (a - 1) - 0.0025 * cos(3 x), -0.07, 0.07)
        x' = clip(x + v', -1.2, 0.5)
        if x' == -1.2: v' = 0        (an inelastic wall at the left)

    ## Reward
    -1 on every step, the last included.

    ## Start, termination, truncation
    x0 ~ Uniform[-0.6, -0.4], v0 = 0. The episode terminates when x' >= 0.5 and is truncated
    after `horizon` = 200 steps (as Gymnasium's MountainCar-v0). Discount gamma = 1, so the
    score is minus the number of steps taken.

    ## Source
    Sutton & Barto (2018), section 10.1; equations as in ShangtongZhang/
    reinforcement-learning-an-introduction, chapter10/mountain_car.py. Gymnasium's
    MountainCar-v0 differs in three details: it computes in float32 (this version in float64),
    clips the position at 0.6 rather than 0.5 (so its last observation of an episode may lie
    past 0.5), and zeroes the velocity at the left wall only when it is negative (here it is zero
    there anyway, since only a non-positive velocity reaches the wall). The episodes end at the
    same steps: both terminate when x' >= 0.5.

    ## Version history
    - v1: first version.
    """

    id = "mountain-car"
    version = 1
    state_space = Box(np.array([MIN_POSITION, -MAX_SPEED]), np.array([MAX_POSITION, MAX_SPEED]))
    observation_space = state_space
    action_space = Discrete(3)
    discount = 1.0
    horizon = 200
    reward_range = (-1.0, -1.0)

    def start(self, rng):
        state = np.array([rng.uniform(START_LOW, START_HIGH), 0.0])
        return state, state.copy()

    def sample(self, state, action, rng):
        position, velocity = step(float(state[0]), float(state[1]), action)
        next_state = np.array([position, velocity])
        return Transition(next_state, next_state.copy(), -1.0, bool(position >= GOAL_POSITION))

    def start_batch(self, generators):
        states = pairs(start_positions(generators), 0.0)
        return states, states.copy()

    def sample_batch(self, states, actions, generators):
        position, velocity = step(states[:, 0], states[:, 1], actions)
        next_states = pairs(position, velocity)
        return TransitionBatch(
            next_states, next_states.copy(), np.full(len(next_states), -1.0), position >= GOAL_POSITION
        )
