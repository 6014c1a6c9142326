"""Tetris (Bertsekas & Tsitsiklis; Kakade 2002): placement, line clearing, game over, features."""

import numpy as np
import pytest

from rlbench_problems.tetris import (
    FEATURE_SPACE,
    HEIGHT,
    ORIENTATIONS,
    STATE_SPACE,
    WIDTH,
    Tetris,
    TetrisFeatures,
    column_heights,
    features,
    from_state,
    place,
    to_state,
)
from rlbench_server.check import run_checks
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.session import Session

I, O, T, S, Z, J, L = range(7)
PROBLEMS = [Tetris, TetrisFeatures]


def board(*bottom_rows: str) -> np.ndarray:
    """A board whose lowest rows are given top to bottom ('#' filled); rows above are empty."""
    cells = np.zeros((HEIGHT, WIDTH), dtype=bool)
    for offset, row in enumerate(bottom_rows):
        assert len(row) == WIDTH
        cells[HEIGHT - len(bottom_rows) + offset] = [char == "#" for char in row]
    return cells


def rows(cells: np.ndarray, count: int) -> list[str]:
    """The lowest `count` rows of a board as strings, top to bottom."""
    return ["".join("#" if c else "." for c in row) for row in cells[HEIGHT - count :]]


def action(rotation: int, column: int) -> int:
    return 10 * rotation + column


def opened(problem, **config) -> Session:
    session = Session(Hosted(problem), SessionConfig(eval_secret=bytes(32), seed=0, **config))
    assert session.handle({"type": "hello", "protocol": [1], "access": "seeded-generative"})["type"] == "welcome"
    return session


# ---- pieces and placement ---------------------------------------------------------------------


def test_every_piece_has_four_cells_and_the_expected_symmetries():
    distinct = []
    for orientations in ORIENTATIONS:
        assert all(shape.sum() == 4 for shape in orientations)
        distinct.append(len({(shape.shape, shape.tobytes()) for shape in orientations}))
    assert distinct == [2, 1, 4, 2, 2, 4, 4]  # I O T S Z J L


def test_a_piece_drops_to_the_floor_of_an_empty_board():
    empty = board()
    cells, lines = place(empty, T, action(0, 3))
    assert lines == 0
    assert rows(cells, 2) == ["....#.....", "...###...."]
    cells, _ = place(empty, I, action(1, 9))
    assert rows(cells, 5) == [".........."] + [".........#"] * 4


def test_a_piece_rests_on_the_highest_cell_and_does_not_slide_under_overhangs():
    # Column 5 holds a floating cell at height 10 above empty cells: O at column 4 rests on it.
    cells = np.zeros((HEIGHT, WIDTH), dtype=bool)
    cells[HEIGHT - 10, 5] = True
    placed, _ = place(cells, O, action(0, 4))
    expected = cells.copy()
    expected[HEIGHT - 12 : HEIGHT - 10, 4:6] = True
    np.testing.assert_array_equal(placed, expected)
    # An upside-down T (rotation 2) hooks its left arm over a column of height 2.
    placed, _ = place(board("#.........", "#........."), T, action(2, 0))
    assert rows(placed, 3) == ["###.......", "##........", "#........."]


def test_columns_past_the_right_wall_are_clamped():
    empty = board()
    horizontal = place(empty, I, action(0, 6))[0]
    for column in (7, 8, 9):
        np.testing.assert_array_equal(place(empty, I, action(0, column))[0], horizontal)
    assert rows(horizontal, 1) == ["......####"]
    np.testing.assert_array_equal(place(empty, O, action(0, 9))[0], place(empty, O, action(0, 8))[0])


def test_symmetric_rotations_give_the_same_placement():
    base = board("#..#......", "##.##..#.#")
    for column in range(10):
        for rotation in range(4):
            np.testing.assert_array_equal(
                place(base, O, action(rotation, column))[0], place(base, O, action(0, column))[0]
            )
        for piece in (I, S, Z):
            for rotation in (0, 1):
                np.testing.assert_array_equal(
                    place(base, piece, action(rotation + 2, column))[0], place(base, piece, action(rotation, column))[0]
                )


# ---- line clearing ---------------------------------------------------------------------------


def test_completing_a_row_clears_it_and_pays_one():
    state = to_state(board("########.."), O)
    transition = Tetris().sample(state, action(0, 8), np.random.default_rng(0))
    assert transition.reward == 1.0 and transition.terminal is False
    cells, _ = from_state(transition.state)
    # The O's lower half completed the bottom row; its upper half drops into that row.
    assert rows(cells, 2) == ["..........", "........##"]
    assert cells.sum() == 2


def test_an_o_completing_two_rows_empties_the_board():
    cells, lines = place(board("########..", "########.."), O, action(0, 8))
    assert lines == 2 and cells.sum() == 0


def test_a_nearly_full_row_with_cells_above_clears_and_shifts_down():
    start = board("....#.....", "#########.", "#########.")
    cells, lines = place(start, I, action(1, 9))
    assert lines == 2
    assert rows(cells, 3) == ["..........", ".........#", "....#....#"]
    assert cells.sum() == 3


def test_only_full_rows_are_cleared():
    start = board("#########.", "########..")
    cells, lines = place(start, I, action(1, 9))  # fills column 9 of both rows: only the top one is full
    assert lines == 1
    assert rows(cells, 4) == ["..........", ".........#", ".........#", "########.#"]


def test_a_tetris_clears_four_rows():
    start = board(*([".#########"] * 4))
    state = to_state(start, I)
    transition = Tetris().sample(state, action(1, 0), np.random.default_rng(0))
    assert transition.reward == 4.0 and transition.terminal is False
    cells, piece = from_state(transition.state)
    assert cells.sum() == 0 and 0 <= piece <= 6


def test_the_next_piece_comes_from_the_rng():
    problem = Tetris()
    state = to_state(board(), T)
    for seed in range(20):
        transition = problem.sample(state, action(0, 0), np.random.default_rng(seed))
        assert from_state(transition.state)[1] == int(np.random.default_rng(seed).integers(7))
    pieces = {from_state(problem.start(np.random.default_rng(seed))[0])[1] for seed in range(100)}
    assert pieces == set(range(7))


# ---- game over --------------------------------------------------------------------------------


def test_a_piece_that_does_not_fit_ends_the_game_and_leaves_the_board():
    tall = np.zeros((HEIGHT, WIDTH), dtype=bool)
    tall[1:, 0] = True  # column 0 has height 19
    state = to_state(tall, I)
    transition = Tetris().sample(state, action(1, 0), np.random.default_rng(0))  # vertical I: 19 + 4 > 20
    assert (transition.reward, transition.terminal) == (0.0, True)
    np.testing.assert_array_equal(transition.state, state)
    np.testing.assert_array_equal(transition.observation, state)
    # A horizontal I on the same column just fits in the top row: the game goes on.
    transition = Tetris().sample(state, action(0, 0), np.random.default_rng(0))
    assert transition.terminal is False
    assert from_state(transition.state)[0][0, :4].all()
    # Elsewhere the board is open.
    assert Tetris().sample(state, action(1, 5), np.random.default_rng(0)).terminal is False


def test_the_features_after_a_game_over_describe_the_unchanged_board():
    tall = np.zeros((HEIGHT, WIDTH), dtype=bool)
    tall[1:, 0] = True
    transition = TetrisFeatures().sample(to_state(tall, O), action(0, 0), np.random.default_rng(0))
    assert transition.terminal is True
    assert transition.observation.tolist() == [19] + [0] * 9 + [19] + [0] * 8 + [19, 0, 1, O]


# ---- features -------------------------------------------------------------------------------


def test_features_on_a_hand_built_board():
    cells = board("#.........", "#..#......", "##......#.", "#.##...#..")
    assert column_heights(cells).tolist() == [4, 2, 1, 3, 0, 0, 0, 1, 2, 0]
    value = features(cells, L)
    heights = [4, 2, 1, 3, 0, 0, 0, 1, 2, 0]
    differences = [2, 1, 2, 3, 0, 0, 1, 1, 2]
    # Holes: (19, 1) under (18, 1); (18, 3) under (17, 3); (19, 8) under (18, 8).
    assert value.tolist() == heights + differences + [4, 3, 1, L]
    assert value.dtype == np.uint8 and value.shape == (23,)


def test_features_of_the_empty_and_the_fullest_boards():
    assert features(board(), I).tolist() == [0] * 19 + [0, 0, 1, I]
    worst = np.zeros((HEIGHT, WIDTH), dtype=bool)
    worst[0] = True  # a full top row over 19 empty rows in every column
    value = features(worst, L)
    assert value.tolist() == [20] * 10 + [0] * 9 + [20, 190, 1, L]
    FEATURE_SPACE.validate_batch(value[None], "features")


def test_the_feature_observation_is_the_features_of_the_next_state():
    problem, rng = TetrisFeatures(), np.random.default_rng(4)
    state, observation = problem.start(rng)
    assert observation.tolist() == [0] * 19 + [0, 0, 1, int(state[-1])]
    for _ in range(30):
        transition = problem.sample(state, int(rng.integers(40)), rng)
        cells, piece = from_state(transition.state)
        np.testing.assert_array_equal(transition.observation, features(cells, piece))
        state = transition.state
        if transition.terminal:
            break


# ---- spaces, seeds, checks -----------------------------------------------------------------------


def test_metadata():
    for problem, name in ((Tetris(), "tetris-v1"), (TetrisFeatures(), "tetris-features-v1")):
        assert problem.name() == name
        assert (problem.discount, problem.horizon, problem.reward_range) == (1.0, 1000, (0.0, 4.0))
        assert problem.action_space.n == 40 and problem.state_space == STATE_SPACE
    assert Tetris().observation_space == STATE_SPACE and TetrisFeatures().observation_space == FEATURE_SPACE
    assert STATE_SPACE.shape == (201,) and STATE_SPACE.dtype == np.uint8


@pytest.mark.parametrize("problem_class", PROBLEMS)
def test_seeded_sessions_repeat_the_problem_called_with_the_seed(problem_class):
    problem = problem_class()
    session = opened(problem)
    start = session.handle({"type": "start", "seeds": np.array([21, 21], dtype=np.uint64)})
    np.testing.assert_array_equal(start["states"][0], start["states"][1])
    expected, observation = problem.start(np.random.default_rng(21))
    np.testing.assert_array_equal(start["states"][0], expected)
    np.testing.assert_array_equal(start["observations"][0], observation)
    state, rng = start["states"][0], np.random.default_rng(0)
    for t in range(40):
        move = int(rng.integers(40))
        reply = session.handle(
            {
                "type": "sample",
                "states": np.stack([state, state]),
                "actions": np.array([move, move]),
                "seeds": np.array([t, t], dtype=np.uint64),
            }
        )
        direct = problem.sample(expected, move, np.random.default_rng(t))
        for i in range(2):
            np.testing.assert_array_equal(reply["states"][i], direct.state)
            np.testing.assert_array_equal(reply["observations"][i], direct.observation)
            assert reply["rewards"][i] == direct.reward and reply["terminal"][i] == direct.terminal
        if direct.terminal:
            break
        state, expected = reply["states"][0], direct.state


def test_a_state_sent_by_a_client_is_not_modified():
    problem, state = Tetris(), to_state(board("#########."), I)
    before = state.copy()
    problem.sample(state, action(1, 9), np.random.default_rng(0))
    np.testing.assert_array_equal(state, before)


@pytest.mark.parametrize("problem_class", PROBLEMS)
def test_random_rollouts_stay_in_their_spaces(problem_class):
    problem, rng = problem_class(), np.random.default_rng(9)
    state, observation = problem.start(rng)
    lines = games = 0
    for _ in range(600):
        problem.state_space.validate_batch(problem.state_space.stack([state]), "state")
        problem.observation_space.validate_batch(problem.observation_space.stack([observation]), "observation")
        assert state.dtype == np.uint8 and observation.dtype == np.uint8
        cells, _ = from_state(state)
        assert not cells.all(axis=1).any()  # no full row survives a placement
        transition = problem.sample(state, int(rng.integers(40)), rng)
        assert transition.reward in (0.0, 1.0, 2.0, 3.0, 4.0)
        lines += transition.reward
        state, observation = transition.state, transition.observation
        if transition.terminal:
            games += 1
            state, observation = problem.start(rng)
    assert games > 5  # random play loses quickly, so game overs were exercised


@pytest.mark.parametrize("problem_class", PROBLEMS)
def test_the_problem_checks_pass(problem_class):
    failed = [(o.name, o.message) for o in run_checks(problem_class()) if not o.passed]
    assert failed == []
