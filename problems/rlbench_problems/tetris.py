"""Tetris as a placement problem (Bertsekas & Tsitsiklis 1996; Kakade 2002; thesis chapter 5)."""

from __future__ import annotations

import numpy as np

from rlbench.protocol.spaces import Box, Discrete
from rlbench_server.problem import GenerativeProblem, Transition

WIDTH, HEIGHT = 10, 20
ROTATIONS = 4
PIECE_NAMES = "IOTSZJL"
"""Piece ids 0..6 in this order."""

_SPAWN_SHAPES = (
    ("####",),
    ("##", "##"),
    (".#.", "###"),
    (".##", "##."),
    ("##.", ".##"),
    ("#..", "###"),
    ("..#", "###"),
)


def _rotate_clockwise(cells: frozenset, height: int) -> frozenset:
    """A quarter turn clockwise of cells (row, col) in a bounding box `height` rows tall."""
    return frozenset((c, height - 1 - r) for r, c in cells)


def _orientations(rows: tuple[str, ...]) -> tuple[np.ndarray, ...]:
    """The four quarter-turn rotations of a piece, each a boolean array of its bounding box."""
    cells = frozenset((r, c) for r, row in enumerate(rows) for c, char in enumerate(row) if char == "#")
    shapes = []
    for _ in range(ROTATIONS):
        height = 1 + max(r for r, _ in cells)
        width = 1 + max(c for _, c in cells)
        shape = np.zeros((height, width), dtype=bool)
        for r, c in cells:
            shape[r, c] = True
        shapes.append(shape)
        cells = _rotate_clockwise(cells, height)
    return tuple(shapes)


ORIENTATIONS = tuple(_orientations(rows) for rows in _SPAWN_SHAPES)
"""ORIENTATIONS[piece][rotation]: the piece turned `rotation` quarter turns clockwise (row 0 on top)."""

# For every (piece, rotation): width, height, and per column of the piece the gap between the
# bottom of its bounding box and its lowest cell in that column.
_GEOMETRY = tuple(
    tuple(
        (
            shape.shape[1],
            shape.shape[0],
            np.array([shape.shape[0] - 1 - np.flatnonzero(shape[:, j]).max() for j in range(shape.shape[1])]),
        )
        for shape in orientations
    )
    for orientations in ORIENTATIONS
)

BOARD_CELLS = WIDTH * HEIGHT
STATE_SPACE = Box(
    np.zeros(BOARD_CELLS + 1, dtype=np.uint8), np.array([1] * BOARD_CELLS + [len(PIECE_NAMES) - 1], dtype=np.uint8)
)
NUM_FEATURES = 2 * WIDTH - 1 + 3 + 1
"""10 heights, 9 height differences, max height, holes, constant 1, piece id."""
FEATURE_SPACE = Box(
    np.array([0] * (2 * WIDTH + 1) + [1, 0], dtype=np.uint8),
    np.array([HEIGHT] * (2 * WIDTH) + [WIDTH * (HEIGHT - 1), 1, len(PIECE_NAMES) - 1], dtype=np.uint8),
)


def to_state(board: np.ndarray, piece: int) -> np.ndarray:
    """The state vector: the (20, 10) 0/1 board flattened row-major (row 0 on top), then the piece."""
    state = np.empty(BOARD_CELLS + 1, dtype=np.uint8)
    state[:BOARD_CELLS] = board.reshape(-1)
    state[BOARD_CELLS] = piece
    return state


def from_state(state) -> tuple[np.ndarray, int]:
    """The (20, 10) bool board (a fresh copy; row 0 on top) and the piece id of a state vector."""
    state = np.asarray(state)
    return state[:BOARD_CELLS].reshape(HEIGHT, WIDTH).astype(bool), int(state[BOARD_CELLS])


def column_heights(board: np.ndarray) -> np.ndarray:
    """Height of each column: 20 minus the row of its top filled cell, 0 if the column is empty."""
    filled = board.any(axis=0)
    return np.where(filled, HEIGHT - board.argmax(axis=0), 0)


def place(board: np.ndarray, piece: int, action: int) -> tuple[np.ndarray, int] | None:
    """Drop `piece` as `action` chooses; the new board and the lines cleared, or None if it does not fit.

    `board` is not modified.
    """
    rotation, column = divmod(int(action), WIDTH)
    width, height, gaps = _GEOMETRY[piece][rotation]
    column = min(column, WIDTH - width)
    heights = column_heights(board)[column : column + width]
    base = int(np.max(heights - gaps))  # rows below the piece's bounding box once it lands
    if base + height > HEIGHT:
        return None
    board = board.copy()
    top = HEIGHT - base - height
    board[top : top + height, column : column + width] |= ORIENTATIONS[piece][rotation]
    full = board.all(axis=1)
    lines = int(full.sum())
    if lines:
        board = np.concatenate([np.zeros((lines, WIDTH), dtype=bool), board[~full]])
    return board, lines


def features(board: np.ndarray, piece: int) -> np.ndarray:
    """The 22 Bertsekas-Tsitsiklis features of `board`, then the piece id, as uint8."""
    heights = column_heights(board)
    holes = int((heights - board.sum(axis=0)).sum())
    return np.concatenate([heights, np.abs(np.diff(heights)), [heights.max(), holes, 1, piece]]).astype(np.uint8)


class Tetris(GenerativeProblem):
    """Tetris on a 10 x 20 board: place each random tetromino by choosing its rotation and column.

    ## Description
    The Tetris of Bertsekas & Tsitsiklis (1996), on which Kakade (2002) demonstrated the
    natural policy gradient (thesis chapter 5). Pieces arrive one at a time, each drawn
    uniformly from the seven tetrominoes; the agent sees the board and the current piece and
    chooses where to drop it. Full rows disappear and pay one each.

    ## Spaces
    | space              | type                          | meaning                                  |
    |--------------------|-------------------------------|------------------------------------------|
    | state, observation | Box(uint8, shape (201,))      | 200 board cells (0/1), then the piece id |
    | action             | Discrete(40)                  | 10 * rotation + column                   |

    The state is fully observed: the observation is the state. Entry 10 * r + c (r < 20) is
    the cell in row r, column c, row 0 on top and column 0 on the left, so
    `obs[:200].reshape(20, 10)` prints the board as seen. Entry 200 is the current piece,
    0..6 = I, O, T, S, Z, J, L. Every 0/1 board with a piece id is a valid state.

    ## Pieces and actions
    Rotation 0 of each piece (row 0 on top):
        I ####   O ##   T .#.   S .##   Z ##.   J #..   L ..#
                   ##     ###     ##.     .##     ###     ###
    Rotation r in 0..3 is rotation 0 turned r quarter turns clockwise. Rotations repeat for
    the symmetric pieces, so some actions are the same placement: all four rotations of O
    are equal, and rotations r and r + 2 of I, S and Z are equal. Column c in 0..9 is where the
    left edge of the rotated piece's bounding box goes; a column that would push the piece
    past the right wall is clamped to 10 - width (so every action is a legal placement, and
    e.g. the horizontal I at columns 6..9 all land at column 6).

    ## Dynamics
    The piece drops straight down from above the board (no sliding or turning on the way) and
    rests on the first filled cell or the floor. If any of its cells would then lie above
    row 0 the piece does not fit: the game is over (terminal, reward 0, the board is returned
    unchanged with the same piece). Otherwise the piece is added, every full row is removed
    and the rows above it move down, and the next piece is drawn uniformly from the seven
    (one `rng.integers(7)`). The rows removed are all full rows after placing, so a
    client-built state that already holds full rows has them cleared and counted too.

    ## Reward
    The number of rows cleared by the placement, 0 to 4.

    ## Start, discount, truncation
    The board starts empty with a uniformly drawn piece. Discount gamma = 1, so the score is
    the number of lines cleared; episodes are truncated after `horizon` = 1000 pieces (which
    caps the score at 400 lines). The game over is the only termination, and a failure
    (`terminal_is_failure`).

    ## Source
    Bertsekas & Tsitsiklis (1996), Neuro-Dynamic Programming, section 8.3; Kakade (2002), "A
    Natural Policy Gradient". Board size, piece set, uniform draws and lines-cleared score as
    there; the spawn orientations are those of the Tetris Guideline (SRS). The action
    encoding, the right-wall clamp, the game-over state and the horizon are our choices,
    fixed by the version.

    ## Version history
    - v1: first version. Its failures (the game over) were declared later without a version bump: it
      is metadata for the result record and changes no dynamics.
    """

    id = "tetris"
    version = 1
    terminal_is_failure = True
    state_space = STATE_SPACE
    observation_space = STATE_SPACE
    action_space = Discrete(ROTATIONS * WIDTH)
    discount = 1.0
    horizon = 1000
    reward_range = (0.0, 4.0)

    def observe(self, board: np.ndarray, piece: int, state: np.ndarray):
        """The observation of a state (here the state itself)."""
        return state.copy()

    def start(self, rng):
        board = np.zeros((HEIGHT, WIDTH), dtype=bool)
        piece = int(rng.integers(len(PIECE_NAMES)))
        state = to_state(board, piece)
        return state, self.observe(board, piece, state)

    def sample(self, state, action, rng):
        board, piece = from_state(state)
        placed = place(board, piece, action)
        if placed is None:
            state = to_state(board, piece)
            return Transition(state, self.observe(board, piece, state), 0.0, True)
        board, lines = placed
        piece = int(rng.integers(len(PIECE_NAMES)))
        state = to_state(board, piece)
        return Transition(state, self.observe(board, piece, state), float(lines), False)


class TetrisFeatures(Tetris):
    """Tetris on a 10 x 20 board, observed through the 22 Bertsekas-Tsitsiklis features and the piece.

    ## Description
    tetris-v1 with the same states, actions, dynamics, rewards, start, discount and horizon,
    but the agent sees only the hand-crafted features of Bertsekas & Tsitsiklis (1996) that
    Kakade (2002) used for his linear policies, plus the current piece.

    ## Spaces
    | space       | type                     | meaning                                          |
    |-------------|--------------------------|--------------------------------------------------|
    | state       | Box(uint8, shape (201,)) | as tetris-v1: 200 board cells, then the piece id |
    | observation | Box(uint8, shape (23,))  | the features below                               |
    | action      | Discrete(40)             | as tetris-v1: 10 * rotation + column             |

    ## Observation (deterministic given the state)
    | entries | feature                                                      | range   |
    |---------|--------------------------------------------------------------|---------|
    | 0..9    | h_c, the height of column c: 20 minus the row of its top filled cell, 0 if empty | 0..20 |
    | 10..18  | abs(h_c - h_{c+1}) for c = 0..8                              | 0..20   |
    | 19      | max_c h_c                                                    | 0..20   |
    | 20      | holes: empty cells with a filled cell anywhere above them in their column | 0..190 |
    | 21      | the constant 1                                               | 1       |
    | 22      | the current piece id, 0..6 = I, O, T, S, Z, J, L             | 0..6    |

    Entries 0..21 are the 22 features; entry 22 is our addition (a policy needs to know
    which piece it is placing). After a game over the features are those of the unchanged
    board.

    ## Source
    Bertsekas & Tsitsiklis (1996), section 8.3; Kakade (2002). "Hole" is ambiguous in the
    original; the definition above is the common one. Everything else as tetris-v1.

    ## Version history
    - v1: first version.
    """

    id = "tetris-features"
    version = 1
    observation_space = FEATURE_SPACE

    def observe(self, board, piece, state):
        return features(board, piece)
