"""Budgets and accounting, and scoring by the server (SPEC.md, "Budget", "Evaluation")."""

import hashlib
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rlbench
import rlbench_server
from rlbench_server.config import SessionConfig
from rlbench_server.testing import TEST_SECRET, in_process

GAMMA, HORIZON = 0.9, 100
OPTIMAL_TWO_STATE = 2 * (GAMMA - GAMMA**HORIZON) / (1 - GAMMA)  # switch once, then stay in 1
ALWAYS_STAY_TWO_STATE = (1 - GAMMA**HORIZON) / (1 - GAMMA)


def test_every_call_costs_what_the_spec_says(spawn):
    session = spawn("mountain-car-v1", "seeded-generative", "--budget", "20", instances=2)
    session.start_batch(seeds=[1, 2, 3])  # 3
    states, _ = session.start_batch(count=2)  # 2
    session.sample_batch(states, [0, 2], seeds=[4, 5])  # 2
    session.reset_batch()  # 2 (two instances)
    session.step_batch([1, 1])  # 2
    record = session.evaluate(lambda observation: 1)
    assert record["counts"] == {"start": 5, "sample": 2, "reset": 2, "step": 2, "checkpoint": 0}
    assert record["samples_used"] == 11 and record["budget"] == 20


def test_explicit_tables_cost_nothing(spawn):
    session = spawn("kakade-two-state-v1", "explicit", "--budget", "0")
    session.tables()
    assert session.evaluate(lambda o: 0)["samples_used"] == 0


def test_past_the_budget_calls_are_refused_and_nothing_is_done(spawn):
    session = spawn("kakade-two-state-v1", "seeded-generative", "--budget", "5")
    session.sample_batch([0, 0, 0], [0, 0, 0], seeds=[1, 2, 3])
    with pytest.raises(rlbench.BudgetExhausted, match="3 of 5"):
        session.sample_batch([0, 0, 0], [0, 0, 0], seeds=[1, 2, 3])  # no silent truncation to 2
    session.sample_batch([0, 1], [0, 0], seeds=[1, 2])  # exactly fills the budget
    with pytest.raises(rlbench.BudgetExhausted):
        session.start(seed=0)
    record = session.evaluate(lambda o: 0)
    assert record["samples_used"] == 5 and record["counts"]["sample"] == 5
    assert record["budget_refusals"] == 2


def test_budget_covers_reset_and_step(spawn):
    session = spawn("kakade-two-state-v1", "reset", "--budget", "3")
    session.reset()
    session.step(0)
    session.step(0)
    with pytest.raises(rlbench.BudgetExhausted):
        session.step(0)
    with pytest.raises(rlbench.BudgetExhausted):
        session.reset()


def test_the_optimal_policy_scores_exactly_the_optimal_value(spawn):
    session = spawn("kakade-two-state-v1", "explicit", "--episodes", "5")
    record = session.evaluate_batch(lambda observations, episodes, step: np.where(observations == 0, 1, 0))
    assert record["returns"] == pytest.approx([OPTIMAL_TWO_STATE] * 5, rel=1e-12)
    assert record["score"] == pytest.approx(OPTIMAL_TWO_STATE, rel=1e-12)
    assert record["ci95"] == pytest.approx([OPTIMAL_TWO_STATE] * 2, rel=1e-12)
    assert record["criterion"] == "discounted_return" and record["episodes"] == 5


def test_the_record_names_everything_a_leaderboard_needs(spawn):
    session = spawn("kakade-two-state-v1", "reset", "--budget", "10", "--episodes", "3")
    record = session.evaluate(lambda o: 0)
    assert record["returns"] == pytest.approx([ALWAYS_STAY_TWO_STATE] * 3)
    for field, value in {
        "status": "complete",
        "problem": "kakade-two-state-v1",
        "problem_id": "kakade-two-state",
        "problem_version": 1,
        "access": "reset",
        "protocol_version": 1,
        "budget": 10,
        "samples_used": 0,
        "episodes": 3,
        "instances": 1,
    }.items():
        assert record[field] == value, field
    assert record["wall_time_s"] > 0
    assert record["server_version"] == rlbench_server.__version__ and record["rlbench_version"] == rlbench.__version__
    assert record["numpy_version"] == np.__version__ and record["python_version"] == platform.python_version()
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"],
        capture_output=True,
        text=True,
        check=False,
        cwd=Path(rlbench_server.__file__).parent,
    ).stdout.strip()
    assert record["git_commit"] is None if not head else record["git_commit"].removesuffix("-dirty") == head
    material = bytes.fromhex(TEST_SECRET) + bytes.fromhex(record["session"])
    assert record["eval_seed_commitment"] == "sha256:" + hashlib.sha256(material).hexdigest()


def test_the_result_file_reveals_the_secret_behind_the_commitment(tmp_path):
    """The agent's record keeps the secret; the pipe server's file record reveals it, and it checks out."""
    from rlbench_server import runner

    agent = [sys.executable, "-c", "import rlbench; s = rlbench.connect(); print(sorted(s.evaluate(lambda o: 0)))"]
    outcome = runner.run("kakade-two-state-v1", "reset", agent, SessionConfig(budget=10, evaluation_episodes=2))
    record = outcome.record
    secret = bytes.fromhex(record["eval_secret"])
    assert len(secret) == 32 and record["eval_seed_commitment"] == (
        "sha256:" + hashlib.sha256(secret + bytes.fromhex(record["session"])).hexdigest()
    )


def test_the_agent_never_sees_the_secret(spawn):
    session = spawn("kakade-two-state-v1", "reset", "--episodes", "2")
    assert "eval_secret" not in session.evaluate(lambda o: 0)


def test_evaluation_returns_come_with_a_t_interval(spawn):
    session = spawn("mountain-car-v1", "reset", "--episodes", "10")
    record = session.evaluate_batch(lambda obs, episodes, step: np.where(obs[:, 1] >= 0, 2, 0))
    returns = np.array(record["returns"])
    assert len(set(returns.tolist())) > 1  # evaluation starts differ
    half = 2.2621571627982 * returns.std(ddof=1) / np.sqrt(10)  # t(0.975, 9)
    assert record["ci95"] == pytest.approx([returns.mean() - half, returns.mean() + half])


def test_evaluation_is_lockstep_and_observations_carry_no_seeds():
    session = in_process("mountain-car-v1", evaluation_episodes=4)
    session.handle({"type": "hello", "protocol": [1], "access": "reset"})
    observe = session.handle({"type": "evaluate"})
    assert set(observe) == {"type", "episodes", "step", "observations"}
    assert observe["episodes"].tolist() == [0, 1, 2, 3] and observe["step"] == 0
    observe = session.handle({"type": "act", "actions": np.array([0, 1, 2, 1])})
    assert observe["type"] == "observe" and observe["step"] == 1


def test_evaluation_depends_on_the_secret_and_not_on_training():
    def returns(secret: bytes, training_steps: int):
        session = in_process("mountain-car-v1", evaluation_episodes=3, eval_secret=secret)
        session.handle({"type": "hello", "protocol": [1], "access": "reset"})
        session.handle({"type": "reset"})
        for _ in range(training_steps):
            session.handle({"type": "step", "actions": np.array([1])})
        reply = session.handle({"type": "evaluate"})
        return reply["observations"].tolist()

    assert returns(bytes(32), 0) == returns(bytes(32), 17)
    assert returns(bytes(32), 0) != returns(b"\x01" * 32, 0)


def test_evaluation_sequence_is_enforced(spawn):
    session = spawn("kakade-two-state-v1", "reset", "--episodes", "2")
    with pytest.raises(rlbench.OutOfSequence, match="evaluation"):
        session._call({"type": "act", "actions": [0]}, "observe")
    session._call({"type": "evaluate"}, "observe")
    with pytest.raises(rlbench.OutOfSequence, match="already"):
        session._call({"type": "evaluate"}, "observe")
    with pytest.raises(rlbench.InvalidArgument, match="2 values"):
        session._call({"type": "act", "actions": [0]}, "observe")
    with pytest.raises(rlbench.OutOfRange):
        session._call({"type": "act", "actions": [0, 5]}, "observe")
    for _ in range(99):
        session._call({"type": "act", "actions": [0, 0]}, "observe")
    result = session._call({"type": "act", "actions": [0, 0]}, "result")
    assert result["record"]["score"] == pytest.approx(ALWAYS_STAY_TWO_STATE)
    with pytest.raises(rlbench.OutOfSequence, match="evaluated"):
        session.reset()
    session.ping()


def test_a_planner_may_sample_during_evaluation(spawn):
    session = spawn("kakade-two-state-v1", "seeded-generative", "--episodes", "2")

    def planner(observations, episodes, step):
        # one-step lookahead through the model: pick the action with the larger sampled reward + next state value
        values = [
            [session.sample(int(o), a, seed=0).reward + 10 * session.sample(int(o), a, seed=0).state for a in (0, 1)]
            for o in observations
        ]
        return np.argmax(values, axis=1)

    record = session.evaluate_batch(planner)
    assert record["score"] == pytest.approx(OPTIMAL_TWO_STATE)
    assert record["counts"]["sample"] == 100 * 2 * 2 * 2


CHECKPOINT_COST = 10 * (1 + HORIZON)  # ten two-state episodes, which never end before the horizon


def test_a_checkpoint_is_paid_for_and_the_session_goes_on(spawn):
    session = spawn("kakade-two-state-v1", "reset", "--budget", str(2 + 2 * CHECKPOINT_COST + 5), "--episodes", "3")
    assert session.welcome["checkpoint_episodes"] == 10 and session.welcome["limits"]["max_checkpoints"] == 20
    assert session.checkpoint_cost == CHECKPOINT_COST
    session.reset(), session.step(1)
    checkpoint = session.evaluate(lambda o: 0, checkpoint=True)
    assert checkpoint["status"] == "checkpoint" and checkpoint["checkpoint"] == 0
    assert checkpoint["samples_used"] == 2 + CHECKPOINT_COST and checkpoint["episodes"] == 10
    assert session.used == 2 + CHECKPOINT_COST  # the client counts it as the server does
    assert checkpoint["score"] == pytest.approx(ALWAYS_STAY_TWO_STATE, rel=1e-12)
    assert session.step(0).observation == 1  # the training episode resumes in state 1
    second = session.evaluate(lambda o: 1 if o == 0 else 0, checkpoint=True)  # switch once, then stay
    assert second["checkpoint"] == 1 and second["score"] == pytest.approx(OPTIMAL_TWO_STATE, rel=1e-12)
    with pytest.raises(rlbench.BudgetExhausted):  # 4 samples left cannot pay for a third
        session.evaluate(lambda o: 0, checkpoint=True)
    record = session.evaluate(lambda o: 0)
    assert record["samples_used"] == 3 + 2 * CHECKPOINT_COST and record["episodes"] == 3
    assert record["counts"] == {"start": 0, "sample": 0, "reset": 1, "step": 2, "checkpoint": 2 * CHECKPOINT_COST}
    assert [(c["samples_used"], c["episodes"]) for c in record["checkpoints"]] == [
        (2 + CHECKPOINT_COST, 10),
        (3 + 2 * CHECKPOINT_COST, 10),
    ]


def test_a_checkpoint_costs_the_steps_its_episodes_took_and_holds_back_the_horizon_while_it_runs():
    session = in_process("mountain-car-v1", budget=5000, checkpoint_episodes=4, seed=0)
    session.handle({"type": "hello", "protocol": [1], "access": "generative"})
    reply = session.handle({"type": "evaluate", "checkpoint": True})
    assert session.budget.reserved == 4 * 201  # four episodes of a start and up to 200 steps
    states = session.handle({"type": "start", "count": 1})["states"]  # a planner may sample meanwhile
    assert session.handle({"type": "sample", "states": states, "actions": np.array([0])})["type"] == "sample_reply"
    assert session.handle({"type": "start", "count": 5000 - 2 - 4 * 201 + 1})["code"] == "budget_exhausted"
    while reply["type"] == "observe":  # push with the velocity: every episode reaches the goal early
        velocity = reply["observations"][:, 1]
        reply = session.handle({"type": "act", "actions": np.where(velocity >= 0, 2, 0)})
    steps = -np.array(reply["record"]["returns"])  # -1 a step
    assert steps.max() < 200 and session.budget.reserved == 0
    assert session.budget.counts["checkpoint"] == 4 + steps.sum() and session.budget.used == 2 + 4 + steps.sum()
    assert session.budget.refusals == 1


def test_a_checkpoint_the_budget_cannot_pay_for_is_refused():
    session = in_process("kakade-two-state-v1", budget=CHECKPOINT_COST - 1)
    session.handle({"type": "hello", "protocol": [1], "access": "explicit"})
    reply = session.handle({"type": "evaluate", "checkpoint": True})
    assert reply["code"] == "budget_exhausted" and session.phase == "open" and session.budget.refusals == 1
    assert session.handle({"type": "evaluate"})["type"] == "observe"  # the final evaluation is free


def test_checkpoints_have_seeds_of_their_own():
    session = in_process("mountain-car-v1", evaluation_episodes=4, checkpoint_episodes=4)
    session.handle({"type": "hello", "protocol": [1], "access": "reset"})
    first_checkpoint = session.handle({"type": "evaluate", "checkpoint": True})["observations"]
    expected = [session.hosted.simulator.start(session.scoring.seeds.generator(2**63 + j))[1] for j in range(4)]
    assert np.array_equal(first_checkpoint, np.stack(expected))
    while session.handle({"type": "act", "actions": np.ones(4, dtype=np.int64)})["type"] == "observe":
        pass
    final = session.handle({"type": "evaluate"})["observations"]
    assert not np.array_equal(final, first_checkpoint)
    assert np.array_equal(
        final, np.stack([session.hosted.simulator.start(session.scoring.seeds.generator(j))[1] for j in range(4)])
    )


def test_checkpoints_are_limited_and_need_episodes(spawn):
    limited = in_process("kakade-two-state-v1", budget=10_000, max_checkpoints=1, checkpoint_episodes=1)
    limited.handle({"type": "hello", "protocol": [1], "access": "reset"})
    assert limited.handle({"type": "evaluate", "checkpoint": True})["type"] == "observe"
    for _ in range(100):  # the horizon
        reply = limited.handle({"type": "act", "actions": np.zeros(1, dtype=np.int64)})
    assert reply["type"] == "result" and reply["record"]["status"] == "checkpoint"
    assert limited.handle({"type": "evaluate", "checkpoint": True})["code"] == "limit_exceeded"
    assert limited.handle({"type": "evaluate", "checkpoint": 1})["code"] == "invalid_argument"
    trace = spawn("kakade-two-state-v1", "trace", "--budget", "4")
    with pytest.raises(rlbench.InvalidArgument, match="trace"):
        trace.evaluate(lambda o: 0, checkpoint=True)


@pytest.mark.parametrize("access", ["seeded-generative", "reset"])
def test_the_client_counts_the_samples_as_the_server_does(spawn, access):
    session = spawn("mountain-car-v1", access, "--budget", "50", instances=4)
    if access == "seeded-generative":
        states, _ = session.start_batch(count=3)
        session.start_batch(seeds=[1, 2])
        session.sample_batch(states, [0, 1, 2])
        expected = 3 + 2 + 3
    else:
        session.reset_batch()
        session.step_batch([1, 1, 1, 1])
        session.reset_batch([0, 2])
        expected = 4 + 4 + 2
    assert session.used == expected and session.remaining == 50 - expected
    session.afford(50 - expected)
    with pytest.raises(rlbench.BudgetExhausted, match="would pass the budget"):
        session.afford(51 - expected)
    record = session.evaluate_batch(lambda observations, episodes, step: np.ones(len(observations), dtype=np.int64))
    assert record["samples_used"] == expected
