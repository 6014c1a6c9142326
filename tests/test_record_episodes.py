"""How the scored episodes ended (SPEC.md 10): `episode_lengths` and their mean, `terminated`, `truncated` and
`failures` in every record and checkpoint, and the problems' failure declarations behind them."""

import numpy as np
import pytest

from rlbench.protocol.spaces import Discrete
from rlbench.protocol.wire import decode, encode
from rlbench_server.check import CheckFailed, check_metadata
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.problem import GenerativeProblem, Transition
from rlbench_server.session import Session
from rlbench_server.testing import in_process

ENDINGS = ("episode_lengths", "mean_episode_length", "terminated", "truncated", "failures")


def welcome(session: Session, access: str, instances: int = 1) -> dict:
    reply = session.handle({"type": "hello", "protocol": [1], "access": access, "instances": instances})
    assert reply["type"] == "welcome", reply
    return reply


def opened(session: Session, access: str, instances: int = 1) -> Session:
    welcome(session, access, instances)
    return session


def evaluate(session: Session, policy, checkpoint: bool = False) -> dict:
    """Run an evaluation to its result, answering every observe with `policy(observations)`."""
    reply = session.handle({"type": "evaluate", "checkpoint": checkpoint})
    while reply["type"] == "observe":
        reply = session.handle({"type": "act", "actions": policy(reply["observations"])})
    assert reply["type"] == "result", reply
    return reply["record"]


def endings(record: dict) -> dict:
    return {key: record[key] for key in ENDINGS}


def push_right(observations):
    return np.full(len(observations), 2)


def pump(observations):
    """Push the way the car moves (right from rest): builds energy until the car leaves the valley."""
    return np.where(observations[:, 1] >= 0, 2, 0)


def back_into_the_wall(observations):
    """Pump, but never climb past x = -0.4 to the right: the swings grow until the car hits the wall."""
    return np.where((observations[:, 1] > 0) & (observations[:, 0] < -0.4), 2, 0)


def test_episodes_that_never_terminate_are_all_truncated_at_the_horizon_and_declare_no_failures():
    session = opened(in_process("kakade-two-state-v1", evaluation_episodes=5), "explicit")
    record = evaluate(session, lambda observations: np.zeros(len(observations), dtype=np.int64))
    assert endings(record) == {
        "episode_lengths": [100] * 5,
        "mean_episode_length": 100.0,
        "terminated": 0,
        "truncated": 5,
        "failures": None,
    }


def test_mountain_car_pushing_right_never_climbs_out_and_pumping_always_does():
    session = opened(in_process("mountain-car-v1", evaluation_episodes=6), "seeded-generative")
    assert endings(evaluate(session, push_right)) == {
        "episode_lengths": [200] * 6,
        "mean_episode_length": 200.0,
        "terminated": 0,
        "truncated": 6,
        "failures": None,
    }
    session = opened(in_process("mountain-car-v1", evaluation_episodes=6), "seeded-generative")
    record = evaluate(session, pump)
    lengths = record["episode_lengths"]
    assert record["mean_episode_length"] == pytest.approx(np.mean(lengths), rel=1e-12)
    assert all(length < 200 for length in lengths) and (record["terminated"], record["truncated"]) == (6, 0)
    assert record["returns"] == [-float(length) for length in lengths]  # -1 a step, undiscounted
    assert record["failures"] is None  # reaching the top is no failure, and mountain-car-v1 declares none


def test_backing_into_the_wall_is_a_failure_of_every_episode():
    session = opened(in_process("mountain-car-thesis-v1", evaluation_episodes=8), "seeded-generative")
    record = evaluate(session, back_into_the_wall)
    assert (record["terminated"], record["truncated"], record["failures"]) == (8, 0, 8)
    assert record["returns"] == pytest.approx([-(0.99 ** (length - 1)) for length in record["episode_lengths"]])


def test_the_failures_are_exactly_the_episodes_that_ended_at_the_wall():
    session = opened(in_process("mountain-car-thesis-v1", evaluation_episodes=20), "seeded-generative")
    record = evaluate(session, pump)
    returns, lengths = np.array(record["returns"]), np.array(record["episode_lengths"])
    assert (record["terminated"], record["truncated"]) == (20, 0)
    np.testing.assert_allclose(np.abs(returns), 0.99 ** (lengths - 1), rtol=1e-12)  # +1 at the top, -1 at the wall
    assert 0 < record["failures"] == int((returns < 0).sum()) < 20  # these seeds give both endings


def test_a_helicopter_left_without_controls_crashes_in_every_episode():
    session = opened(in_process("helicopter-hover-v1", evaluation_episodes=3), "seeded-generative")
    record = evaluate(session, lambda observations: np.zeros((len(observations), 4)))
    assert (record["terminated"], record["truncated"], record["failures"]) == (3, 0, 3)
    assert all(length < 6000 for length in record["episode_lengths"])


def test_an_explicit_problem_declares_failures_through_the_derived_simulator():
    """Robust path planning: walking east into the obstacle collides; the static block stops the robot short
    of the goal otherwise. A collision costs -20 on the step into the after-collision state."""
    session = opened(in_process("robust-path-planning-v1", evaluation_episodes=20), "explicit")
    record = evaluate(session, lambda observations: np.full(len(observations), 2))
    lengths, returns = np.array(record["episode_lengths"]), np.array(record["returns"])
    collided = lengths < 100
    assert record["failures"] == record["terminated"] == int(collided.sum()) > 0
    assert record["truncated"] == int((~collided).sum()) > 0
    assert returns[collided].tolist() == (-(lengths[collided] - 1) - 20.0).tolist()  # -1 a move, then -20


def test_checkpoints_carry_their_endings_and_the_final_record_their_counts():
    session = opened(
        in_process("mountain-car-thesis-v1", evaluation_episodes=4, checkpoint_episodes=5), "seeded-generative"
    )
    checkpoint = evaluate(session, back_into_the_wall, checkpoint=True)
    assert checkpoint["status"] == "checkpoint"
    assert (checkpoint["terminated"], checkpoint["truncated"], checkpoint["failures"]) == (5, 0, 5)
    assert len(checkpoint["episode_lengths"]) == 5
    record = evaluate(session, push_right)
    (entry,) = record["checkpoints"]
    assert {key: entry[key] for key in ("terminated", "truncated", "failures")} == {
        "terminated": 5,
        "truncated": 0,
        "failures": 5,
    }
    assert "episode_lengths" not in entry  # per-episode lists stay in the checkpoint's own record
    assert (record["terminated"], record["truncated"], record["failures"]) == (0, 4, 0)  # declared, none happened


def test_under_trace_the_record_counts_the_episodes_that_ended_during_the_life():
    """450 steps over 2 instances: each lives 225 steps, ends two 100-step episodes and is 25 steps into a third."""
    session = opened(in_process("kakade-two-state-v1", budget=450, evaluation_episodes=3), "trace", instances=2)
    for _ in range(225):
        assert session.handle({"type": "step", "actions": np.zeros(2, dtype=np.int64)})["type"] == "step_reply"
    record = session.handle({"type": "evaluate"})["record"]
    assert endings(record) == {
        "episode_lengths": None,
        "mean_episode_length": 100.0,
        "terminated": 0,
        "truncated": 4,
        "failures": None,
    }
    assert record["episodes"] == 3  # the blocks of the life, not its episodes


@pytest.mark.parametrize(
    ("problem", "policy", "instances", "budget"),
    [
        ("mountain-car-thesis-v1", back_into_the_wall, 3, 1500),
        ("mountain-car-v1", pump, 2, 900),
        ("helicopter-hover-v1", lambda observations: np.zeros((len(observations), 4)), 2, 100),
    ],
)
def test_under_trace_the_counts_are_those_the_step_replies_showed(problem, policy, instances, budget):
    session = in_process(problem, budget=budget)
    observations = welcome(session, "trace", instances)["observations"]
    steps, lengths, terminated, truncated = np.zeros(instances, dtype=np.int64), [], 0, 0
    for _ in range(budget // instances):
        reply = session.handle({"type": "step", "actions": policy(observations)})
        assert reply["type"] == "step_reply", reply
        steps += 1
        ended = np.flatnonzero(reply["terminated"] | reply["truncated"])
        lengths += steps[ended].tolist()
        steps[ended] = 0
        terminated += int(reply["terminated"].sum())
        truncated += int(reply["truncated"].sum())
        observations = reply["observations"]
    record = session.handle({"type": "evaluate"})["record"]
    assert record["episode_lengths"] is None and len(lengths) > 0
    assert record["mean_episode_length"] == pytest.approx(np.mean(lengths), rel=1e-12)
    assert (record["terminated"], record["truncated"]) == (terminated, truncated)
    expected_failures = None if problem == "mountain-car-v1" else terminated  # every trace ending here fails
    assert record["failures"] == expected_failures


class Dice(GenerativeProblem):
    """One roll of a three-sided die, 0 1 or 2: 1 and 2 end the episode, and 2 is a failure."""

    id, version = "dice", 1
    state_space = observation_space = Discrete(3)
    action_space = Discrete(1)
    discount, horizon, reward_range = 1.0, 1, (0.0, 2.0)

    def __init__(self):
        self.asked: list[int] = []

    def start(self, rng):
        return 0, 0

    def sample(self, state, action, rng):
        roll = int(rng.integers(3))
        return Transition(roll, roll, float(roll), roll != 0)

    def failed(self, states):
        self.asked += states.tolist()
        return states == 2


def test_the_hook_is_asked_about_the_terminal_next_states_only():
    problem = Dice()
    session = opened(Session(Hosted(problem), SessionConfig(eval_secret=bytes(32), evaluation_episodes=30)), "reset")
    record = evaluate(session, lambda observations: np.zeros(len(observations), dtype=np.int64))
    rolls = np.array(record["returns"])  # the return is the roll
    assert sorted(problem.asked) == sorted(rolls[rolls != 0].astype(int).tolist())
    assert record["terminated"] == int((rolls != 0).sum()) and record["truncated"] == int((rolls == 0).sum())
    assert record["failures"] == int((rolls == 2).sum()) > 0


def test_rlbench_check_refuses_failures_declared_twice():
    class Doubly(Dice):
        terminal_is_failure = True

    check_metadata(Dice())
    with pytest.raises(CheckFailed, match="declared twice"):
        check_metadata(Doubly())


def test_a_trace_record_does_not_grow_with_the_life():
    """Every step of a one-step-episode life ends an episode: 3000 of them, and (over 10 blocks either way)
    the record is as small as for 30."""
    sizes = []
    for budget in (30, 3000):
        session = opened(
            Session(Hosted(Dice()), SessionConfig(eval_secret=bytes(32), budget=budget, evaluation_episodes=10)),
            "trace",
        )
        for _ in range(budget):
            assert session.handle({"type": "step", "actions": np.zeros(1, dtype=np.int64)})["type"] == "step_reply"
        reply = decode(session.respond(encode({"type": "evaluate", "id": 1})))
        assert reply["type"] == "result" and reply["record"]["mean_episode_length"] == 1.0
        assert reply["record"]["terminated"] + reply["record"]["truncated"] == budget
        sizes.append(len(encode(reply)))
    assert sizes[1] - sizes[0] < 16  # only the counts' integers widen


def test_the_client_reads_the_new_fields_over_the_wire(spawn):
    session = spawn("mountain-car-thesis-v1", "seeded-generative", "--episodes", "3")
    record = session.evaluate_batch(lambda observations, episodes, step: back_into_the_wall(observations))
    assert (record["terminated"], record["truncated"], record["failures"]) == (3, 0, 3)
    assert len(record["episode_lengths"]) == 3
