"""Cart-pole balancing with the dynamics of Gymnasium's CartPole-v1, written for batches."""

from __future__ import annotations

import math

import numpy as np

from rlbench.protocol.spaces import Box, Discrete
from rlbench_server.problem import GenerativeProblem, Transition, TransitionBatch, uniforms

GRAVITY = 9.8
CART_MASS, POLE_MASS = 1.0, 0.1
TOTAL_MASS = CART_MASS + POLE_MASS
HALF_LENGTH = 0.5
POLE_MASS_LENGTH = POLE_MASS * HALF_LENGTH
FORCE = 10.0
TAU = 0.02
X_THRESHOLD = 2.4
THETA_THRESHOLD = 12 * 2 * np.pi / 360
START_LOW, START_HIGH = -0.05, 0.05
BOUNDS = np.array([2 * X_THRESHOLD, np.inf, 2 * THETA_THRESHOLD, np.inf])


def dynamics(x, x_dot, theta, theta_dot, force, cos, sin):
    """One Euler step of the equations of the spec sheet, elementwise: on floats with math's
    cos and sin (one instance), or on a batch's arrays with numpy's, by the same arithmetic."""
    c, s = cos(theta), sin(theta)
    temp = (force + POLE_MASS_LENGTH * (theta_dot * theta_dot) * s) / TOTAL_MASS
    theta_acc = (GRAVITY * s - c * temp) / (HALF_LENGTH * (4.0 / 3.0 - POLE_MASS * (c * c) / TOTAL_MASS))
    x_acc = temp - POLE_MASS_LENGTH * theta_acc * c / TOTAL_MASS
    return x + TAU * x_dot, x_dot + TAU * x_acc, theta + TAU * theta_dot, theta_dot + TAU * theta_acc


def step(states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One Euler step for a batch: states (N, 4) = [x, x_dot, theta, theta_dot] and actions (N,)
    in {0, 1} give the next states and whether each episode terminated."""
    x, x_dot, theta, theta_dot = states.T
    next_states = np.empty((len(states), 4))  # filled in place: np.stack costs more on small batches
    next_states[:, 0], next_states[:, 1], next_states[:, 2], next_states[:, 3] = dynamics(
        x, x_dot, theta, theta_dot, FORCE * (2.0 * actions - 1.0), np.cos, np.sin
    )
    terminated = (np.abs(next_states[:, 0]) > X_THRESHOLD) | (np.abs(next_states[:, 2]) > THETA_THRESHOLD)
    return next_states, terminated


class CartPole(GenerativeProblem):
    """Balance a pole on a cart by pushing the cart left or right: Gymnasium's CartPole-v1.

    ## Spaces
    | space       | type                                               | units                           |
    |-------------|----------------------------------------------------|---------------------------------|
    | state       | Box(-B, B) f64, B = [4.8, inf, 0.4189, inf]        | [x (m), x_dot (m/s), theta (rad), theta_dot (rad/s)] |
    | observation | Box(-B, B) f32                                     | the state, rounded to float32   |
    | action      | Discrete(2)                                        | 0 push left, 1 push right       |

    ## Dynamics (deterministic given the state and action; explicit Euler, tau = 0.02 s)
        F = +10 N if a = 1 else -10 N;  m_c = 1, m_p = 0.1, l = 0.5 (half the pole), g = 9.8
        temp     = (F + m_p l theta_dot^2 sin theta) / (m_c + m_p)
        theta_dd = (g sin theta - cos theta temp) / (l (4/3 - m_p cos^2 theta / (m_c + m_p)))
        x_dd     = temp - m_p l theta_dd cos theta / (m_c + m_p)
        x' = x + tau x_dot,  x_dot' = x_dot + tau x_dd,  theta' = theta + tau theta_dot,
        theta_dot' = theta_dot + tau theta_dd
    `step` computes them for a whole batch with numpy, so that batched calls cost one call.

    ## Reward
    +1 on every step, the last (terminating) one included.

    ## Start, termination, truncation
    Each state variable starts Uniform[-0.05, 0.05]. The episode terminates when |x'| > 2.4 or
    |theta'| > 12 degrees, and is truncated after `horizon` = 500 steps. Discount 1. Every
    termination (the pole fell or the cart left the track) is a failure (`terminal_is_failure`).

    ## Source
    Barto, Sutton & Anderson (1983); the equations, constants, start and termination of
    Gymnasium's CartPole-v1 (classic_control/cartpole.py), which `tests/test_cart_pole.py` checks
    step by step against the installed Gymnasium. Gymnasium keeps the state as Python floats
    and returns float32 observations; here the state is float64 and observations are float32.

    ## Version history
    - v1: first version. Its failures (every termination) were declared later without a version bump:
      it is metadata for the result record and changes no dynamics.
    """

    id = "cart-pole"
    version = 1
    terminal_is_failure = True
    state_space = Box(-BOUNDS, BOUNDS)
    observation_space = Box(-BOUNDS.astype(np.float32), BOUNDS.astype(np.float32))
    action_space = Discrete(2)
    discount = 1.0
    horizon = 500
    reward_range = (1.0, 1.0)

    def start(self, rng):
        state = rng.uniform(START_LOW, START_HIGH, size=4)
        return state, state.astype(np.float32)

    def sample(self, state, action, rng):
        x, x_dot, theta, theta_dot = state.tolist()  # Python floats: math is faster than numpy on scalars
        x, x_dot, theta, theta_dot = dynamics(
            x, x_dot, theta, theta_dot, FORCE if action == 1 else -FORCE, math.cos, math.sin
        )
        next_state = np.array([x, x_dot, theta, theta_dot])
        return Transition(
            next_state, next_state.astype(np.float32), 1.0, abs(x) > X_THRESHOLD or abs(theta) > THETA_THRESHOLD
        )

    def start_batch(self, generators):
        states = START_LOW + (START_HIGH - START_LOW) * uniforms(generators, 4)  # as rng.uniform draws
        return states, states.astype(np.float32)

    def sample_batch(self, states, actions, generators):
        next_states, terminated = step(states, actions)
        return TransitionBatch(next_states, next_states.astype(np.float32), np.ones(len(next_states)), terminated)
