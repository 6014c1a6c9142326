"""helicopter-hover-v1: the near-hover XCell Tempest model with per-trajectory model uncertainty."""

import math

import numpy as np
import pytest

from rlbench_problems import helicopter as heli
from rlbench_problems.helicopter import HOVER_COLLECTIVE, HelicopterHover
from rlbench_server.check import run_checks
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.session import Session

ZERO = np.zeros(4)
TRIM = np.array([0.0, 0.0, 0.0, HOVER_COLLECTIVE])


def nominal_calm():
    """The nominal model without gusts."""
    return HelicopterHover(noise_level=0.0, model_std=0.0)


def test_the_problem_passes_the_server_checks():
    failed = [outcome for outcome in run_checks(HelicopterHover()) if not outcome.passed]
    assert not failed, failed


def test_the_nominal_start_is_hover_at_the_target():
    problem = nominal_calm()
    state, observation = problem.start(np.random.default_rng(0))
    np.testing.assert_array_equal(state[heli.MODEL], heli.NOMINAL_MODEL)
    np.testing.assert_array_equal(state[heli.QUATERNION], [1, 0, 0, 0])
    assert not np.any(state[:9]) and not np.any(state[heli.GUST]) and state[heli.STEP] == 0
    assert observation.shape == (12,) and not np.any(observation)


def test_zero_controls_fall_freely_as_euler_with_drag_says():
    """Level, no gusts, no controls: w' = w + h (g - 0.49 w), v' = v + h (-0.54 - 0.43 v), no rotation."""
    problem, h = nominal_calm(), heli.SIM_DT
    state, _ = problem.start(np.random.default_rng(0))
    w = v = z = y = 0.0
    for step in range(5):
        state, observation, reward, terminal = problem.sample(state, ZERO, np.random.default_rng(step))
        for _ in range(heli.SUBSTEPS):  # position moves with the old velocity, then the velocity
            z, y = z + h * w, y + h * v
            w, v = w + h * (9.81 - 0.49 * w), v + h * (-0.54 - 0.43 * v)
        assert not terminal
        np.testing.assert_allclose(state[heli.POSITION], [0.0, y, z], atol=1e-12)
        np.testing.assert_allclose(state[heli.VELOCITY], [0.0, v, w], atol=1e-12)
        np.testing.assert_array_equal(state[heli.RATE], 0.0)
        np.testing.assert_array_equal(state[heli.QUATERNION], [1, 0, 0, 0])
        assert reward == pytest.approx(-(y * y + z * z + v * v + w * w), rel=1e-12)
        assert state[heli.STEP] == step + 1
    # After 0.5 s the fall is close to g t^2 / 2 (drag and Euler make it a little less).
    assert 0.9 * 9.81 * 0.5**2 / 2 < z < 9.81 * 0.5**2 / 2


def test_trim_collective_holds_altitude_and_only_the_tail_rotor_pushes_sideways():
    problem, h = nominal_calm(), heli.SIM_DT
    state, _ = problem.start(np.random.default_rng(0))
    v = y = 0.0
    for step in range(50):  # five seconds
        state, _, _, terminal = problem.sample(state, TRIM, np.random.default_rng(step))
        assert not terminal
        for _ in range(heli.SUBSTEPS):
            y, v = y + h * v, v + h * (-0.54 - 0.43 * v)
    np.testing.assert_allclose(state[heli.POSITION], [0.0, y, 0.0], atol=1e-9)
    np.testing.assert_allclose(state[heli.VELOCITY], [0.0, v, 0.0], atol=1e-9)
    assert -4.0 < y < -3.5 and v == pytest.approx(-0.54 / 0.43 * (1 - math.exp(-0.43 * 5)), rel=0.01)


def test_a_held_roll_tilts_the_thrust_sideways():
    """Roll right by a small angle with the trim collective: the thrust gains a +y world component."""
    problem = nominal_calm()
    state, _ = problem.start(np.random.default_rng(0))
    angle = math.radians(10)
    state[heli.QUATERNION] = [math.cos(angle / 2), math.sin(angle / 2), 0, 0]
    collective = HOVER_COLLECTIVE / math.cos(angle)
    next_state = problem.sample(state, np.array([0, 0, 0, collective]), np.random.default_rng(0)).state
    # World acceleration: 9.81 tan(10 deg) sideways, from the tilted thrust, minus the tail
    # rotor's 0.54 rotated by the roll; vertical forces cancel except the tail rotor's share.
    ay = 9.81 * math.tan(angle) - 0.54 * math.cos(angle)
    world_y = next_state[heli.POSITION][1]
    assert world_y == pytest.approx(ay * heli.SIM_DT**2 * sum(range(heli.SUBSTEPS)), rel=0.02)


def test_seeded_determinism_and_gust_noise():
    problem = HelicopterHover()
    first, second = problem.start(np.random.default_rng(4)), problem.start(np.random.default_rng(4))
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_array_equal(first[1], second[1])
    action = np.array([0.1, -0.2, 0.05, 0.3])
    a = problem.sample(first[0], action, np.random.default_rng(8))
    b = problem.sample(first[0], action, np.random.default_rng(8))
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a.observation, b.observation)
    assert a.reward == b.reward and a.terminal == b.terminal
    c = problem.sample(first[0], action, np.random.default_rng(9))
    assert not np.array_equal(a.state[heli.GUST], c.state[heli.GUST])
    # The gust is an AR(1) with memory 0.8 driven by N(0, GUST_STD^2) increments.
    z = np.random.default_rng(8).standard_normal(6)
    np.testing.assert_allclose(a.state[heli.GUST], 0.2 * heli.GUST_STD * z, rtol=1e-12)


def test_the_model_is_drawn_once_per_trajectory():
    problem = HelicopterHover()
    state, _ = problem.start(np.random.default_rng(1))
    model = state[heli.MODEL].copy()
    assert not np.allclose(model, heli.NOMINAL_MODEL)
    assert np.all(np.sign(model) == np.sign(heli.NOMINAL_MODEL))
    # Two transitions from the same state (different noise) carry the same coefficients.
    one = problem.sample(state, TRIM, np.random.default_rng(100)).state
    two = problem.sample(state, TRIM, np.random.default_rng(200)).state
    np.testing.assert_array_equal(one[heli.MODEL], model)
    np.testing.assert_array_equal(two[heli.MODEL], model)
    rng = np.random.default_rng(3)
    for _ in range(30):
        state, _, _, terminal = problem.sample(state, TRIM, rng)
        np.testing.assert_array_equal(state[heli.MODEL], model)
        if terminal:
            break
    # Different trajectories fly different models.
    other = problem.start(np.random.default_rng(2))[0][heli.MODEL]
    assert not np.array_equal(other, model)


def test_the_model_prior_is_log_normal_around_the_nominal():
    problem = HelicopterHover()
    models = np.array([problem.start(np.random.default_rng(seed))[0][heli.MODEL] for seed in range(2000)])
    logs = np.log(models / heli.NOMINAL_MODEL)
    assert np.all(np.abs(logs.mean(axis=0)) < 4 * 0.1 / math.sqrt(2000))
    np.testing.assert_allclose(logs.std(axis=0, ddof=1), 0.1, rtol=0.1)


def test_a_model_changes_the_dynamics():
    """Start the same state with a stronger collective gain: it climbs under the trim collective."""
    problem = nominal_calm()
    state, _ = problem.start(np.random.default_rng(0))
    stronger = state.copy()
    stronger[heli.MODEL.start + 9] *= 1.1  # control_gain[3], the collective
    nominal_next = problem.sample(state, TRIM, np.random.default_rng(0)).state
    stronger_next = problem.sample(stronger, TRIM, np.random.default_rng(0)).state
    assert nominal_next[heli.VELOCITY][2] == pytest.approx(0.0, abs=1e-12)
    w = 0.0
    for _ in range(heli.SUBSTEPS):  # 10% more thrust than weight: 0.981 m/s^2 upwards (z points down)
        w += heli.SIM_DT * (9.81 - 1.1 * 9.81 - 0.49 * w)
    assert stronger_next[heli.VELOCITY][2] == pytest.approx(w, rel=1e-9) and w < -0.09


def test_evaluation_models_come_from_the_secret_and_are_new_every_episode():
    def evaluation_models(secret: bytes) -> list[tuple]:
        session = Session(Hosted(HelicopterHover()), SessionConfig(eval_secret=secret, evaluation_episodes=4))
        session.handle({"type": "hello", "protocol": [1], "access": "seeded-generative"})
        session.handle({"type": "evaluate"})
        return [tuple(state[heli.MODEL]) for state in session.scoring.running.states]

    first = evaluation_models(bytes(32))
    assert first == evaluation_models(bytes(32)) and len(set(first)) == 4
    assert not set(first) & set(evaluation_models(b"\x01" * 32))


def test_failure_detection_and_penalty():
    problem = nominal_calm()
    state, _ = problem.start(np.random.default_rng(0))
    # A 29 degree roll is still flying, 31 degrees is a failure.
    for degrees, fails in ((29, False), (31, True)):
        tilted = state.copy()
        tilted[heli.QUATERNION] = [math.cos(math.radians(degrees) / 2), math.sin(math.radians(degrees) / 2), 0, 0]
        tilted[heli.STEP] = 100
        transition = problem.sample(tilted, TRIM, np.random.default_rng(0))
        assert transition.terminal is fails
        if fails:
            assert transition.reward == pytest.approx(-heli.MAX_STEP_COST * (6000 - 100))
        else:
            assert -heli.MAX_STEP_COST < transition.reward < 0
    # Position, velocity and rate limits.
    for index, value in ((0, 20.5), (4, -10.5), (8, 13.0)):
        outside = state.copy()
        outside[index] = value
        assert problem.sample(outside, TRIM, np.random.default_rng(0)).terminal
    # A failure on the last step still pays one step's worst cost.
    last = state.copy()
    last[0], last[heli.STEP] = 25.0, 5999
    assert problem.sample(last, TRIM, np.random.default_rng(0)).reward == pytest.approx(-heli.MAX_STEP_COST)
    # With no collective the helicopter falls until its sink rate passes 10 m/s: by hand,
    # w(t) ~ 20 (1 - exp(-0.49 t)) reaches 10 m/s after ln 2 / 0.49 = 1.41 s, the 15th step.
    steps, w = 0, 0.0
    while True:
        state, observation, reward, terminal = problem.sample(state, ZERO, np.random.default_rng(steps))
        steps += 1
        for _ in range(heli.SUBSTEPS):
            w += heli.SIM_DT * (9.81 - 0.49 * w)
        assert terminal is (w > 10.0)
        if terminal:
            break
    assert steps == 15 and state[5] > 10 and state[2] < 20
    assert reward == pytest.approx(-heli.MAX_STEP_COST * (6000 - (steps - 1)))
    assert observation[2] == 10.0  # observations are clipped to the failure limits
    HelicopterHover.observation_space.validate_batch(observation[None], "observation")


def test_a_session_evaluates_crashing_controls():
    problem = HelicopterHover()
    session = Session(Hosted(problem), SessionConfig(eval_secret=bytes(32), seed=1, evaluation_episodes=5))
    assert session.handle({"type": "hello", "protocol": [1], "access": "seeded-generative"})["type"] == "welcome"
    reply = session.handle({"type": "evaluate"})
    while reply["type"] == "observe":  # zero controls: every episode crashes within ~2 s
        reply = session.handle({"type": "act", "actions": np.zeros((len(reply["episodes"]), 4))})
    returns = reply["record"]["returns"]
    assert len(returns) == 5 and all(np.isfinite(returns)) and max(returns) < -1e5
    # Seeded starts through the session are the problem's own starts (training models).
    session = Session(Hosted(problem), SessionConfig(eval_secret=bytes(32), seed=1))
    session.handle({"type": "hello", "protocol": [1], "access": "seeded-generative"})
    start = session.handle({"type": "start", "seeds": np.array([5], dtype=np.uint64)})
    np.testing.assert_array_equal(start["states"][0], problem.start(np.random.default_rng(5))[0])
