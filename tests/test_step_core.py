"""The prototype native core of `make bench` (benchmarks/native/step_core.c, issue 22).

Its figures only mean something if it does the work the Python server does: cart-pole-v1's
equations to the bit, the reset model's episode rule, the same welcome, and typed errors for what
the server refuses. Built by `make bench-native` (a dependency of `make test`).
"""

import math
from pathlib import Path

import numpy as np
import pytest

import rlbench
from rlbench.protocol.errors import InvalidArgument, OutOfRange, OutOfSequence, UnknownMessage
from rlbench.protocol.spaces import space_from_wire
from rlbench.protocol.wire import decode, encode
from rlbench_problems.cart_pole import FORCE, THETA_THRESHOLD, X_THRESHOLD, dynamics
from rlbench_server.testing import in_process

STEP_CORE = Path(__file__).resolve().parents[1] / "benchmarks/native/build/rlb-step-core"
MASK = 2**64 - 1


@pytest.fixture
def core():
    assert STEP_CORE.exists(), "build it with `make bench-native`"
    with rlbench.spawn([str(STEP_CORE)], access="reset") as session:
        yield session


def splitmix64_starts():
    """The core's start states: SplitMix64 from state 0, 53 bits a double, Uniform[-0.05, 0.05)."""
    state = 0
    while True:
        start = []
        for _ in range(4):
            state = (state + 0x9E3779B97F4A7C15) & MASK
            z = ((state ^ (state >> 30)) * 0xBF58476D1CE4E5B9) & MASK
            z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
            start.append(-0.05 + 0.1 * ((z ^ (z >> 31)) >> 11) * 2.0**-53)
        yield start


def test_the_core_welcomes_like_the_server(core):
    server = in_process("cart-pole-v1")
    welcome = decode(server.respond(encode({"type": "hello", "protocol": [1], "access": "reset"})))
    assert core.problem == welcome["problem"]["name"]
    assert core.observation_space == space_from_wire(welcome["spaces"]["observation"])
    assert core.action_space == space_from_wire(welcome["spaces"]["action"])
    assert (core.horizon, core.discount, list(core.reward_range)) == (
        welcome["horizon"],
        welcome["discount"],
        welcome["reward_range"],
    )


def test_the_core_steps_cart_pole_bit_for_bit_and_ends_episodes_by_the_rule(core):
    starts = splitmix64_starts()
    for episode in range(5):
        state = next(starts)
        first = core.reset()
        assert first.tobytes() == np.array(state, dtype=np.float32).tobytes()
        for steps in range(core.horizon):
            action = (episode + steps) % 2
            step = core.step(action)
            state = list(dynamics(*state, FORCE if action == 1 else -FORCE, math.cos, math.sin))
            terminated = abs(state[0]) > X_THRESHOLD or abs(state[2]) > THETA_THRESHOLD
            assert step.observation.tobytes() == np.array(state, dtype=np.float32).tobytes()
            assert (step.reward, step.terminated, step.truncated) == (1.0, terminated, False)
            if terminated:
                break
        else:
            pytest.fail("a policy alternating its pushes drops the pole within the horizon")


def test_the_core_refuses_what_the_server_refuses(core):
    with pytest.raises(OutOfSequence):
        core.step(1)  # no episode yet
    core.reset()
    with pytest.raises(OutOfRange):
        core.step_batch(np.array([2]))
    with pytest.raises(InvalidArgument):
        core.step_batch(np.array([1.0]))
    with pytest.raises(InvalidArgument):
        core.step_batch(np.array([1, 0]))
    with pytest.raises(UnknownMessage):
        core.evaluate(lambda observation: 0)
    assert core.step(1).reward == 1.0  # refusals change nothing
