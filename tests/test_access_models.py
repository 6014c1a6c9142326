"""Every access model on both problems, and enforcement of the session's model."""

import numpy as np
import pytest
import scipy.stats

import rlbench
from rlbench.protocol.wire import encode
from rlbench_server.testing import in_process

# ---- explicit ----------------------------------------------------------------------------


def test_explicit_tables_of_the_two_state_mdp(spawn):
    tables = spawn("kakade-two-state-v1", "explicit").tables()
    assert (tables.num_states, tables.num_actions, tables.num_observations) == (2, 2, 2)
    t = tables.transition
    assert dict(zip(zip(t["state"].tolist(), t["action"].tolist()), t["next_state"].tolist())) == {
        (0, 0): 0,
        (0, 1): 1,
        (1, 0): 1,
        (1, 1): 0,
    }
    sums = np.bincount(t["state"] * 2 + t["action"], weights=t["probability"])
    assert sums.tolist() == [1.0, 1.0, 1.0, 1.0]
    assert tables.reward.tolist() == [[1.0, 0.0], [2.0, 0.0]]
    assert tables.start["state"].tolist() == [0] and tables.start["probability"].tolist() == [1.0]
    assert tables.terminal.tolist() == [False, False]
    assert tables.observation["observation"].tolist() == tables.observation["state"].tolist()


@pytest.mark.parametrize("access", ["seeded-generative", "generative", "reset", "trace"])
def test_tables_need_the_explicit_model(spawn, access):
    session = spawn("kakade-two-state-v1", access)
    with pytest.raises(rlbench.AccessDenied, match="explicit"):
        session.tables()
    session.ping()  # the session goes on


def test_an_explicit_session_may_also_sample(spawn):
    session = spawn("kakade-two-state-v1", "explicit")
    assert session.sample(0, 1, seed=3) == (1, 1, 0.0, False)


# ---- seeded generative --------------------------------------------------------------------


@pytest.mark.parametrize(
    "problem,state,action", [("kakade-two-state-v1", 1, 0), ("mountain-car-v1", np.array([-0.5, 0.01]), 2)]
)
def test_a_repeated_seeded_call_gives_identical_bytes(problem, state, action):
    session = in_process(problem)
    session.handle({"type": "hello", "protocol": [1], "access": "seeded-generative"})
    space = session.problem.state_space
    request = {
        "type": "sample",
        "states": space.stack([state]),
        "actions": np.array([action]),
        "seeds": np.array([12345], dtype=np.uint64),
    }
    first, second = encode(session.handle(request)), encode(session.handle(request))
    assert first == second
    start = {"type": "start", "seeds": np.array([7, 7, 8], dtype=np.uint64)}
    assert encode(session.handle(start)) == encode(session.handle(start))


def test_seeded_mountain_car_follows_the_dynamics(spawn):
    session = spawn("mountain-car-v1", "seeded-generative")
    state, observation = session.start(seed=5)
    assert -0.6 <= state[0] <= -0.4 and state[1] == 0.0
    np.testing.assert_array_equal(state, observation)
    x, v = state
    transition = session.sample(state, 2, seed=0)
    v_next = v + 0.001 - 0.0025 * np.cos(3 * x)
    np.testing.assert_allclose(transition.state, [x + v_next, v_next], rtol=0, atol=1e-15)
    assert transition.reward == -1.0 and transition.terminal is False


def test_the_start_example_of_the_spec_holds(spawn):
    state, _ = spawn("mountain-car-v1", "seeded-generative").start(seed=7)
    assert state.tolist() == [-0.4749809066790666, 0.0]  # SPEC.md 7.3


def test_mountain_car_wall_and_goal(spawn):
    session = spawn("mountain-car-v1", "seeded-generative")
    at_wall = session.sample(np.array([-1.2, -0.07]), 0, seed=0)
    assert at_wall.state.tolist() == [-1.2, 0.0]
    at_goal = session.sample(np.array([0.49, 0.07]), 2, seed=0)
    assert at_goal.state[0] == 0.5 and at_goal.terminal


def test_seeds_need_the_seeded_model(spawn):
    session = spawn("mountain-car-v1", "generative")
    with pytest.raises(rlbench.AccessDenied, match="seeded-generative"):
        session.sample(np.array([-0.5, 0.0]), 1, seed=1)
    with pytest.raises(rlbench.AccessDenied):
        session.start(seed=1)
    state, _ = session.start()
    assert session.sample(state, 1).reward == -1.0


# ---- reset ---------------------------------------------------------------------------------


def test_reset_model_runs_episodes_to_the_horizon(spawn):
    session = spawn("kakade-two-state-v1", "reset")
    assert session.reset() == 0
    rewards = []
    for t in range(100):
        step = session.step(1 if t == 0 else 0)
        rewards.append(step.reward)
        assert step.terminated is False and step.truncated is (t == 99)
    assert rewards == [0.0] + [2.0] * 99
    with pytest.raises(rlbench.OutOfSequence, match="reset"):
        session.step(0)
    assert session.reset() == 0


def test_step_before_reset_is_out_of_sequence(spawn):
    session = spawn("kakade-two-state-v1", "reset")
    with pytest.raises(rlbench.OutOfSequence):
        session.step(0)


@pytest.mark.parametrize("call", ["sample", "start", "tables"])
def test_a_reset_session_cannot_set_or_see_a_state(spawn, call):
    session = spawn("mountain-car-v1", "reset")
    request = {
        "sample": {"type": "sample", "states": np.zeros((1, 2)), "actions": np.zeros(1, dtype=np.int64)},
        "start": {"type": "start", "count": 1},
        "tables": {"type": "tables"},
    }[call]
    with pytest.raises(rlbench.AccessDenied):
        session._call(request, call + "_reply")
    session.reset()  # still usable


def test_mountain_car_episode_terminates_at_the_goal(spawn):
    session = spawn("mountain-car-v1", "reset")
    observation = session.reset()
    for t in range(200):  # noqa: B007 - a bang-bang policy on the velocity sign climbs out within 200 steps
        step = session.step(2 if observation[1] >= 0 else 0)
        observation = step.observation
        if step.terminated:
            break
    assert step.terminated and not step.truncated and observation[0] == 0.5
    assert t < 199


def test_several_instances_step_together(spawn):
    session = spawn("mountain-car-v1", "reset", instances=3)
    instances, observations = session.reset_batch()
    assert instances.tolist() == [0, 1, 2] and observations.shape == (3, 2)
    batch = session.step_batch([0, 1, 2])
    assert batch.observations.shape == (3, 2) and batch.rewards.tolist() == [-1.0] * 3
    instances, observations = session.reset_batch([1])
    assert instances.tolist() == [1] and observations.shape == (1, 2)
    with pytest.raises(rlbench.InvalidArgument, match="3 values"):
        session.step_batch([0, 1])


# ---- trace -----------------------------------------------------------------------------------


def test_a_trace_session_cannot_reset(spawn):
    session = spawn("kakade-two-state-v1", "trace")
    with pytest.raises(rlbench.AccessDenied, match="reset"):
        session.reset()
    assert session.step(0).reward == 1.0


def test_trace_life_goes_on_after_an_episode_ends(spawn):
    session = spawn("kakade-two-state-v1", "trace", "--budget", "250")
    observations, truncated = [], []
    for t in range(150):
        step = session.step(1 if t in (0, 100) else 0)  # switch to 1 at the start of each episode
        observations.append(step.observation)
        truncated.append(step.truncated)
    assert [t for t, flag in enumerate(truncated) if flag] == [99]
    assert observations[98] == 1 and observations[99] == 0 and observations[100] == 1


def test_trace_score_is_the_average_reward_of_the_whole_life(spawn):
    session = spawn("kakade-two-state-v1", "trace", "--budget", "300", "--episodes", "10")
    for _ in range(299):
        session.step(0)
    with pytest.raises(rlbench.OutOfSequence, match="299 of 300"):
        session.evaluate(lambda o: 0)
    session.step(0)
    record = session.evaluate(lambda o: pytest.fail("no episodes under trace"))
    assert record["criterion"] == "average_reward"
    assert record["score"] == 1.0 and record["ci95"] == [1.0, 1.0]
    assert record["returns"] == [1.0] * 10 and record["samples_used"] == 300


def test_a_trace_score_is_the_life_average_even_when_the_blocks_differ_in_length(spawn):
    """SPEC 10: L = 10 steps in B = 3 blocks of 4, 3 and 3 steps; the score is the 10 rewards' mean,
    not the mean of the 3 block averages; the interval is the block averages' about that score."""
    session = spawn("kakade-two-state-v1", "trace", "--budget", "10", "--episodes", "3")
    rewards = [session.step(action).reward for action in [1] + [0] * 9]
    record = session.evaluate(lambda o: 0)
    blocks = [sum(rewards[0:4]) / 4, sum(rewards[4:7]) / 3, sum(rewards[7:10]) / 3]
    assert record["returns"] == pytest.approx(blocks, abs=1e-15)
    assert record["score"] == pytest.approx(sum(rewards) / 10, abs=1e-15) != pytest.approx(sum(blocks) / 3)
    half_width = scipy.stats.t.ppf(0.975, 2) * np.std(blocks, ddof=1) / np.sqrt(3)
    assert record["ci95"] == pytest.approx([record["score"] - half_width, record["score"] + half_width], abs=1e-12)


def test_a_trace_life_is_a_whole_number_of_steps_of_every_instance(spawn):
    session = spawn("kakade-two-state-v1", "trace", "--budget", "10", "--episodes", "2", instances=3)
    for _ in range(3):
        session.step_batch([0, 0, 0])
    with pytest.raises(rlbench.BudgetExhausted):
        session.step_batch([0, 0, 0])
    record = session.evaluate(lambda o: 0)
    assert record["samples_used"] == 9 and record["returns"] == [1.0, 1.0]


def test_a_trace_session_needs_a_budget_for_one_step(spawn):
    with pytest.raises(rlbench.AccessUnavailable, match="at least 2 steps"):
        spawn("kakade-two-state-v1", "trace", "--budget", "1", instances=2)


# ---- every model on both problems, end to end -------------------------------------------------


def exercise(session: rlbench.Session) -> None:
    """Make the calls that characterise the session's model; each must answer in kind."""
    access = session.access
    if access == "explicit":
        assert session.tables().num_states == session.state_space.n
    if access in ("explicit", "seeded-generative"):
        state, _ = session.start(seed=1)
        np.testing.assert_equal(session.sample(state, 0, seed=2), session.sample(state, 0, seed=2))
    if access in ("explicit", "seeded-generative", "generative"):
        state, _ = session.start()
        assert isinstance(session.sample(state, 1).reward, float)
    if access != "trace":
        session.reset()
    for _ in range(3):
        assert isinstance(session.step(1).reward, float)


@pytest.mark.parametrize(
    "problem,access",
    [("kakade-two-state-v1", access) for access in rlbench.ACCESS_MODELS]
    + [("mountain-car-v1", access) for access in rlbench.ACCESS_MODELS[1:]],
)
def test_every_model_on_both_problems(spawn, problem, access):
    budget = "3" if access == "trace" else "100"
    session = spawn(problem, access, "--budget", budget, "--episodes", "3")
    exercise(session)
    record = session.evaluate(lambda observation: 1)
    assert (record["problem"], record["access"], record["status"]) == (problem, access, "complete")
