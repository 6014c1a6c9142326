"""The handshake: what the welcome announces, and the refusals (SPEC.md, "hello")."""

import numpy as np
import pytest

import rlbench
from rlbench_server.testing import PROBLEMS, in_process


def test_welcome_announces_problem_spaces_and_limits(spawn):
    session = spawn("mountain-car-v1", "seeded-generative", "--budget", "500", "--episodes", "7")
    assert session.protocol == 1
    assert session.welcome["problem"] == {"id": "mountain-car", "version": 1, "name": "mountain-car-v1", "kwargs": {}}
    assert session.access == "seeded-generative"
    assert session.welcome["offered"] == ["seeded-generative", "generative", "reset", "trace"]
    assert session.budget == 500 and session.evaluation_episodes == 7
    assert session.discount == 1.0 and session.horizon == 200
    assert session.reward_range == (-1.0, -1.0)
    assert session.action_space == rlbench.Discrete(3)
    assert session.observation_space == rlbench.Box(np.array([-1.2, -0.07]), np.array([0.5, 0.07]))
    assert session.state_space == session.observation_space
    assert session.welcome["limits"]["max_frame"] == rlbench.protocol.wire.MAX_FRAME_BYTES


@pytest.mark.parametrize("access", ["reset", "trace"])
def test_states_stay_hidden_below_the_generative_model(spawn, access):
    session = spawn("kakade-two-state-v1", access)
    assert "state" not in session.welcome["spaces"]
    assert session.state_space is None


def test_trace_welcome_carries_the_first_observation(spawn):
    session = spawn("kakade-two-state-v1", "trace")
    assert session.initial_observations.tolist() == [0]


def test_a_protocol_version_nobody_speaks_is_refused(spawn):
    with pytest.raises(rlbench.ProtocolMismatch) as caught:
        spawn("kakade-two-state-v1", "reset", protocol=[99, 100])
    assert caught.value.fatal


def test_the_highest_common_version_is_chosen():
    session = in_process("kakade-two-state-v1")
    welcome = session.handle({"type": "hello", "protocol": [0, 1, 7], "access": "reset"})
    assert welcome["protocol"] == 1


def test_a_model_the_problem_cannot_offer_is_refused(spawn):
    with pytest.raises(rlbench.AccessUnavailable, match="seeded-generative"):
        spawn("mountain-car-v1", "explicit")


def test_a_server_restricted_to_reset_refuses_richer_sessions(spawn):
    with pytest.raises(rlbench.AccessUnavailable):
        spawn("kakade-two-state-v1", "explicit", "--access", "reset")
    assert spawn("kakade-two-state-v1", "trace", "--access", "reset").access == "trace"


@pytest.mark.parametrize("problem", PROBLEMS)
def test_every_offered_model_opens(spawn, problem):
    offered = spawn(problem, "trace").welcome["offered"]
    for access in offered:
        assert spawn(problem, access).access == access


def test_fatal_errors_close_the_session():
    session = in_process("kakade-two-state-v1")
    reply = session.handle({"type": "hello", "protocol": [1], "access": "nonsense"})
    assert reply["code"] == "access_unavailable" and reply["fatal"] is True
    assert session.closed


def test_unknown_fields_are_ignored():
    session = in_process("kakade-two-state-v1")
    welcome = session.handle({"type": "hello", "protocol": [1], "access": "reset", "colour": "blue", "x": [1, {}]})
    assert welcome["type"] == "welcome"
    assert session.handle({"type": "ping", "future_field": 3})["type"] == "pong"


def test_replies_echo_the_request_id():
    session = in_process("kakade-two-state-v1")
    assert session.handle({"type": "ping", "id": 41}) == {"type": "pong", "id": 41}
    reply = session.handle({"type": "nonsense", "id": "abc"})
    assert reply["id"] == "abc" and reply["code"] == "unknown_message" and reply["fatal"] is False
