"""The maze POMDPs of thesis section 7.7.1 (Hallway, McCallum's maze and Sutton's maze), and
large random mazes generated on the fly.

All share one builder, `GridMaze`: a grid of open cells ('.'), walls ('#') and one goal ('G');
four deterministic moves; a sensor that maps each cell to what the robot sees there. Each
fixed maze is a `GridMazeProblem` subclass that names its layout and its sensor; `RandomMaze`
builds its layout from its keyword arguments.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from typing import ClassVar

import numpy as np

from rlbench.protocol.spaces import Discrete
from rlbench_server.problem import ExplicitProblem, Tables

NORTH, SOUTH, EAST, WEST = 0, 1, 2, 3
ACTION_NAMES = ("N", "S", "E", "W")
MOVES = ((-1, 0), (1, 0), (0, 1), (0, -1))
"""(row, column) offset of each action; row 0 is the top of the layout."""

OPEN, WALL, GOAL = ".", "#", "G"
GOAL_READING = "goal"
"""The reading behind the goal's own observation."""

HORIZON = 200
"""Shared truncation: over ten times the longest shortest path of any maze here (Sutton's, 15)."""

Cell = tuple[int, int]
Sensor = Callable[["GridMaze", Cell], Hashable]


class GridMaze:
    """A deterministic grid maze with a sensor, enumerated as a tabular POMDP.

    States: the non-goal open cells in row-major order are 0 .. S-2 (the start cells); the
    goal is S-1. Actions: 0 = N, 1 = S, 2 = E, 3 = W; a move into a wall or off the grid
    leaves the robot in place. Observations: `sensor(maze, cell)` gives each non-goal cell a
    reading; distinct readings are numbered 0, 1, ... in order of first appearance over the
    state numbering, and the goal has its own observation, the last one (O-1).
    """

    def __init__(self, layout: Sequence[str], sensor: Sensor):
        self.layout = tuple(layout)
        if not self.layout or len({len(row) for row in self.layout}) != 1:
            raise ValueError("a layout is a non-empty list of rows of equal length")
        if set("".join(self.layout)) - {OPEN, WALL, GOAL}:
            raise ValueError(f"a layout holds only {OPEN!r}, {WALL!r} and {GOAL!r}")
        cells = [(r, c) for r, row in enumerate(self.layout) for c, char in enumerate(row) if char != WALL]
        goals = [cell for cell in cells if self.layout[cell[0]][cell[1]] == GOAL]
        if len(goals) != 1:
            raise ValueError("a layout has exactly one goal")
        self.cells: tuple[Cell, ...] = tuple(cell for cell in cells if cell != goals[0]) + (goals[0],)
        """The cell of each state."""
        self.goal = len(self.cells) - 1
        self.state_of = {cell: state for state, cell in enumerate(self.cells)}

        self.next_state = np.array(
            [[self._move(cell, action) for action in range(len(MOVES))] for cell in self.cells], dtype=np.int64
        )
        self.next_state[self.goal] = self.goal  # absorbing (and terminal)

        readings: dict[Hashable, int] = {}
        observation = [readings.setdefault(sensor(self, cell), len(readings)) for cell in self.cells[:-1]]
        self.readings: tuple[Hashable, ...] = (*readings, GOAL_READING)
        """The reading behind each observation id."""
        self.observation_of = np.array(observation + [len(readings)], dtype=np.int64)
        """The observation id of each state."""

    @property
    def num_states(self) -> int:
        return len(self.cells)

    @property
    def num_observations(self) -> int:
        return len(self.readings)

    @property
    def start_states(self) -> np.ndarray:
        return np.arange(self.goal)

    def distance_to_goal(self) -> np.ndarray:
        """The fully observed shortest number of moves from each state to the goal."""
        distance = np.full(self.num_states, -1, dtype=np.int64)
        distance[self.goal], frontier = 0, [self.goal]
        while frontier:
            reached = np.isin(self.next_state, frontier).any(axis=1) & (distance < 0)
            distance[reached] = distance[frontier[0]] + 1
            frontier = list(np.flatnonzero(reached))
        return distance

    def is_open(self, row: int, column: int) -> bool:
        """Whether (row, column) is on the grid and not a wall."""
        return 0 <= row < len(self.layout) and 0 <= column < len(self.layout[0]) and self.layout[row][column] != WALL

    def _move(self, cell: Cell, action: int) -> int:
        row, column = cell[0] + MOVES[action][0], cell[1] + MOVES[action][1]
        return self.state_of[(row, column)] if self.is_open(row, column) else self.state_of[cell]

    def render(self, values: Sequence) -> str:
        """The layout with `values[state]` written in each open cell ('#' for walls)."""
        width = max(len(str(value)) for value in values)
        return "\n".join(
            " ".join(
                str(values[self.state_of[(r, c)]]).rjust(width) if char != WALL else WALL.rjust(width)
                for c, char in enumerate(row)
            )
            for r, row in enumerate(self.layout)
        )

    def tables(self) -> Tables:
        S, A = self.num_states, len(MOVES)
        states = np.repeat(np.arange(S), A)
        reward = np.full((S, A), -1.0)
        reward[self.goal] = 0.0
        terminal = np.zeros(S, dtype=bool)
        terminal[self.goal] = True
        starts = self.start_states
        return Tables(
            num_states=S,
            num_actions=A,
            num_observations=self.num_observations,
            transition={
                "state": states,
                "action": np.tile(np.arange(A), S),
                "next_state": self.next_state.ravel().copy(),
                "probability": np.ones(S * A),
            },
            observation={"state": np.arange(S), "observation": self.observation_of.copy(), "probability": np.ones(S)},
            reward=reward,
            start={"state": starts, "probability": np.full(len(starts), 1.0 / len(starts))},
            terminal=terminal,
        )


def wall_sides(maze: GridMaze, cell: Cell) -> str:
    """The sides of `cell` that are walls (or the grid's edge), as letters in N, S, E, W order.

    Equivalently, the thesis's "directions in which the robot can freely move" are the others.
    """
    return "".join(name for name, (dr, dc) in zip(ACTION_NAMES, MOVES) if not maze.is_open(cell[0] + dr, cell[1] + dc))


EIGHT_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))
"""NW, N, NE, W, E, SW, S, SE: the order of an eight-neighbour reading."""


def eight_neighbours(maze: GridMaze, cell: Cell) -> str:
    """Open ('.') or blocked ('#', walls and off-grid) for each of the 8 neighbours of `cell`,
    in the order NW, N, NE, W, E, SW, S, SE. The goal counts as open."""
    return "".join(OPEN if maze.is_open(cell[0] + dr, cell[1] + dc) else WALL for dr, dc in EIGHT_NEIGHBOURS)


class GridMazeProblem(ExplicitProblem):
    """A grid maze served as an explicit POMDP; subclasses set `layout` and `sensor`.

    The maze is built once per class, when the subclass is defined; the spaces follow from it.
    """

    # Class attributes of the fixed mazes; a RandomMaze sets layout and maze per instance.
    layout: tuple[str, ...]
    maze: GridMaze
    # Set as staticmethod(function), so that it does not bind as a method on an instance.
    sensor: ClassVar[staticmethod[[GridMaze, Cell], Hashable]]

    action_space = Discrete(len(MOVES))
    discount = 1.0
    horizon = HORIZON
    reward_range = (-1.0, 0.0)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "layout" in cls.__dict__:  # a fixed maze; RandomMaze builds its own per instance
            cls.maze = GridMaze(cls.layout, cls.sensor)
            cls.state_space = Discrete(cls.maze.num_states)
            cls.observation_space = Discrete(cls.maze.num_observations)

    def tables(self) -> Tables:
        return self.maze.tables()


class McCallumMaze(GridMazeProblem):
    """McCallum's maze (the cheese maze): 10 start cells, 6 wall patterns, no memoryless answer.

    ## Description
    A robot in a small maze must reach the goal G at the bottom of the middle shaft. It senses
    only which sides of its cell are walls, so the three shaft cells look alike and so do the
    two cells beside the top of the middle shaft. Littman (1994) and the thesis (section 7.7.1)
    use it as the standard maze that admits no satisficing deterministic reactive policy.

    ## Spaces
    | space       | type         | meaning                                     |
    |-------------|--------------|---------------------------------------------|
    | state       | Discrete(11) | a cell, numbered as in the map below        |
    | observation | Discrete(7)  | the walls around the cell (table below)     |
    | action      | Discrete(4)  | 0 = N, 1 = S, 2 = E, 3 = W                  |

    Layout and state ids (row-major over the non-goal cells; the goal G is state 10):

        0  1  2  3  4
        5  #  6  #  7
        8  # 10  #  9

    Observation ids (in order of first appearance over the states; the goal has its own):

        0 1 2 1 3
        4 # 4 # 4
        5 # 6 # 5

    | observation | walls on | cells   |
    |-------------|----------|---------|
    | 0           | N, W     | 0       |
    | 1           | N, S     | 1, 3    |
    | 2           | N        | 2       |
    | 3           | N, E     | 4       |
    | 4           | E, W     | 5, 6, 7 |
    | 5           | S, E, W  | 8, 9    |
    | 6           | the goal | 10      |

    These are PRISM's observations o = 1..7 of maze.prism, each minus one.

    ## Dynamics
    Deterministic: each action moves one cell in its direction; a move into a wall or off the
    grid leaves the robot where it is. The goal is absorbing.

    ## Reward
    -1 for every move (cost 1 per step) until the goal is entered; 0 for actions in the goal,
    which an episode never takes.

    ## Start, termination, truncation
    The start cell is uniform over the 10 non-goal cells. Entering the goal terminates the
    episode; episodes are truncated after `horizon` = 200 steps. Discount gamma = 1, so the
    return is minus the number of steps taken, and the mean return times 10 is the thesis's
    "total number of steps to goal summed over every start cell".

    Reference totals (checked in tests/test_mazes.py): fully observed shortest paths 39;
    no stationary deterministic memoryless policy reaches the goal from every start (total
    infinite); the best policy with memory (history-dependent) totals 43. The thesis lists
    PSDP 55 (uniform baseline) and 48 (iterated), and 39 as "optimal with memory", which is
    the fully observed optimum.

    ## Source
    Layout, observations and start: the cheese maze of Littman, Cassandra & Kaelbling (1995)
    as encoded in prismmodelchecker/prism, prism-examples/pomdps/simple/maze.prism, with the
    same state numbering. Thesis section 7.7.1 and its table. The horizon is our choice.

    ## Version history
    - v1: first version.
    """

    id = "mccallum-maze"
    version = 1
    layout = (".....", ".#.#.", ".#G#.")
    sensor = staticmethod(wall_sides)


class SuttonMaze(GridMazeProblem):
    """Sutton's maze (the Dyna maze) seen through 8-neighbour sensors: 46 start cells, 30 views.

    ## Description
    The 6 x 9 Dyna maze of Sutton (1990) with the goal in the top right corner. The robot
    senses, for each of the 8 surrounding cells, whether it is open or blocked (a wall or off
    the grid); 46 cells give 30 distinct readings. Littman (1994) found the best memoryless
    deterministic policy by branch and bound; the thesis (section 7.7.1) compares PSDP to it.

    ## Spaces
    | space       | type         | meaning                                      |
    |-------------|--------------|----------------------------------------------|
    | state       | Discrete(47) | a cell, numbered as in the map below         |
    | observation | Discrete(31) | the 8-neighbour reading (map below)          |
    | action      | Discrete(4)  | 0 = N, 1 = S, 2 = E, 3 = W                   |

    Layout (rows 0..5 top to bottom, columns 0..8) and state ids: row-major over the non-goal
    cells; the goal G at (row 0, column 8) is state 46:

         0  1  2  3  4  5  6  # 46
         7  8  #  9 10 11 12  # 13
        14 15  # 16 17 18 19  # 20
        21 22  # 23 24 25 26 27 28
        29 30 31 32 33  # 34 35 36
        37 38 39 40 41 42 43 44 45

    Observation ids, numbered in order of first appearance over the states; 30 is the goal's:

         0  1  2  3  4  4  5  # 30
         6  7  #  8  9  9 10  # 11
         6 10  #  6  9  9 12  # 13
         6 12  # 14 15 16 17 18 19
         6 20 18 21 22  # 23  9 10
        24 25 25 25 26 27 28 25 29

    The reading behind each observation: 8 characters, '.' open and '#' blocked (a wall or
    off the grid; the goal counts as open), for the neighbours NW, N, NE, W, E, SW, S, SE:

    | observation | reading    | cells              |
    |-------------|------------|--------------------|
    | 0           | `####.#..` | 0                  |
    | 1           | `###....#` | 1                  |
    | 2           | `###...#.` | 2                  |
    | 3           | `###..#..` | 3                  |
    | 4           | `###.....` | 4, 5               |
    | 5           | `###.#..#` | 6                  |
    | 6           | `#..#.#..` | 7, 14, 16, 21, 29  |
    | 7           | `....#..#` | 8                  |
    | 8           | `...#.#..` | 9                  |
    | 9           | `........` | 10, 11, 17, 18, 35 |
    | 10          | `..#.#..#` | 12, 15, 36         |
    | 11          | `#.####.#` | 13                 |
    | 12          | `..#.#...` | 19, 22             |
    | 13          | `#.###..#` | 20                 |
    | 14          | `#..#....` | 23                 |
    | 15          | `.......#` | 24                 |
    | 16          | `......#.` | 25                 |
    | 17          | `..#..#..` | 26                 |
    | 18          | `.#......` | 27, 31             |
    | 19          | `#.#.#..#` | 28                 |
    | 20          | `..#.....` | 30                 |
    | 21          | `#.......` | 32                 |
    | 22          | `....#...` | 33                 |
    | 23          | `...#....` | 34                 |
    | 24          | `#..#.###` | 37                 |
    | 25          | `.....###` | 38, 39, 40, 44     |
    | 26          | `..#..###` | 41                 |
    | 27          | `.#...###` | 42                 |
    | 28          | `#....###` | 43                 |
    | 29          | `..#.####` | 45                 |
    | 30          | the goal   | 46                 |

    ## Dynamics
    Deterministic: each action moves one cell in its direction; a move into a wall or off the
    grid leaves the robot where it is. The goal is absorbing.

    ## Reward
    -1 for every move until the goal is entered; 0 for actions in the goal, never taken.

    ## Start, termination, truncation
    The start cell is uniform over the 46 non-goal cells. Entering the goal terminates the
    episode; episodes are truncated after `horizon` = 200 steps. Discount gamma = 1: the
    return is minus the number of steps, and 46 times the mean return is the thesis's total.

    Reference totals (checked in tests/test_mazes.py): fully observed shortest paths 404; the
    best stationary deterministic memoryless policy 416 (Littman's number, the thesis's
    "optimal SD"); the best history-dependent policy 408 (the thesis: ">= 408"). The thesis
    lists PSDP 412.

    ## Source
    Layout: ShangtongZhang/reinforcement-learning-an-introduction, chapter08/maze.py
    (obstacles (1,2) (2,2) (3,2) (0,7) (1,7) (2,7) (4,5), goal (0,8)); 8-neighbour
    observations, every non-goal cell a start: Littman (1994) and thesis section 7.7.1.
    The horizon is our choice.

    ## Version history
    - v1: first version.
    """

    id = "sutton-maze"
    version = 1
    layout = (".......#G", "..#....#.", "..#....#.", "..#......", ".....#...", ".........")
    sensor = staticmethod(eight_neighbours)


class HallwayMaze(GridMazeProblem):
    """Hallway (a reconstruction): a 7-cell corridor whose 4 inner non-goal cells look alike.

    ## Description
    A robot in a one-cell-wide corridor must reach the goal in its middle. It senses only
    which sides of its cell are walls, so it can tell the two ends apart but not the four
    other non-goal cells, nor which half of the corridor it is in. A stationary memoryless
    policy must send all of those cells the same way and so traps one half; a non-stationary
    one can clear the west half by going east for three steps (the east end waiting two of
    them) and then the east half by going west, 21 steps in all.

    RECONSTRUCTION. No public definition of this maze exists; this layout is inferred from
    the thesis (section 7.7.1 and its table) and is not taken from a source. The evidence:
    - the observation in each cell is "the directions in which the robot can freely move",
      and the robot is "confounded by all the middle states appearing the same": a straight
      corridor, one cell wide;
    - PSDP's policy "first clear[s] the left half maze by always traveling right and then the
      right half maze by always traveling left": the goal sits between a left and a right
      half, and starts lie on both sides;
    - the table: optimal SD infinite, optimal with memory 18, PSDP 21 (uniform and iterated).
    Among straight corridors with L cells west and R cells east of the goal (1 <= L, R <= 5),
    L = R = 3 is the only one whose best history-dependent total is 18. It also matches the
    rest: no stationary deterministic memoryless policy reaches the goal from every start, and
    the best non-stationary (time-indexed) memoryless deterministic policy totals exactly 21,
    the thesis's PSDP figure. (Its fully observed total is 12.) Treat the thesis's numbers,
    not this layout, as the authority: a different figure would be a new version.

    ## Spaces
    | space       | type        | meaning                                   |
    |-------------|-------------|-------------------------------------------|
    | state       | Discrete(7) | a cell, numbered as in the map below      |
    | observation | Discrete(4) | the walls around the cell (table below)   |
    | action      | Discrete(4) | 0 = N, 1 = S, 2 = E, 3 = W                |

    Layout and state ids (west to east over the non-goal cells; the goal G is state 6):

        0 1 2 6 3 4 5

    Observation ids (first appearance over the states; the goal has its own):

        0 1 1 3 1 1 2

    | observation | walls on | cells      |
    |-------------|----------|------------|
    | 0           | N, S, W  | 0          |
    | 1           | N, S     | 1, 2, 3, 4 |
    | 2           | N, S, E  | 5          |
    | 3           | the goal | 6          |

    ## Dynamics
    Deterministic: each action moves one cell in its direction; a move into a wall (N and S
    always, W at cell 0, E at cell 5) leaves the robot where it is. The goal is absorbing.

    ## Reward
    -1 for every move until the goal is entered; 0 for actions in the goal, never taken.

    ## Start, termination, truncation
    The start cell is uniform over the 6 non-goal cells. Entering the goal terminates the
    episode; episodes are truncated after `horizon` = 200 steps. Discount gamma = 1: the
    return is minus the number of steps, and 6 times the mean return is the thesis's total.

    Reference totals (checked in tests/test_mazes.py): fully observed 12; best with memory
    18; best non-stationary memoryless deterministic 21; stationary deterministic memoryless
    infinite.

    ## Source
    Reconstructed from thesis section 7.7.1 (text, figure 7.1a as described, and the table);
    see RECONSTRUCTION above. The horizon is our choice.

    ## Version history
    - v1: first version.
    """

    id = "hallway-maze"
    version = 1
    layout = ("...G...",)
    sensor = staticmethod(wall_sides)


def generate_layout(rows: int, columns: int, loops: float, rng: np.random.Generator) -> tuple[str, ...]:
    """A rows x columns room maze: a random spanning tree of the rooms (depth-first, as in a
    "recursive backtracker"), then a fraction `loops` of the remaining inner walls knocked out.

    Room (i, j) is layout cell (2i, 2j); the cell between two adjacent rooms is open when they
    are joined. The goal is the bottom-right room.
    """
    grid = [[WALL] * (2 * columns - 1) for _ in range(2 * rows - 1)]
    for i in range(rows):
        for j in range(columns):
            grid[2 * i][2 * j] = OPEN
    visited, stack = {(0, 0)}, [(0, 0)]
    while stack:
        i, j = stack[-1]
        unvisited = [
            (i + di, j + dj)
            for di, dj in MOVES
            if 0 <= i + di < rows and 0 <= j + dj < columns and (i + di, j + dj) not in visited
        ]
        if not unvisited:
            stack.pop()
            continue
        ni, nj = unvisited[rng.integers(len(unvisited))]
        grid[i + ni][j + nj] = OPEN  # the cell between (2i, 2j) and (2ni, 2nj)
        visited.add((ni, nj))
        stack.append((ni, nj))
    inner_walls = [
        (r, c) for r in range(len(grid)) for c in range(len(grid[0])) if (r + c) % 2 == 1 and grid[r][c] == WALL
    ]
    for index in rng.permutation(len(inner_walls))[: round(loops * len(inner_walls))]:
        r, c = inner_walls[index]
        grid[r][c] = OPEN
    grid[-1][-1] = GOAL
    return tuple("".join(row) for row in grid)


def own_cell(maze: GridMaze, cell: Cell) -> Cell:
    """A perfect sensor: the cell itself (the maze is then fully observed)."""
    return cell


RANDOM_MAZE_SENSORS: dict[str, Sensor] = {"walls": wall_sides, "cell": own_cell}


class RandomMaze(GridMazeProblem):
    """A large random maze, generated on the fly from its keyword arguments.

    ## Description
    A `rows` x `columns` grid of rooms joined by one-cell passages: a random spanning tree of
    the rooms (depth-first), with a fraction `loops` of the other inner walls removed so that
    there are several ways round. The robot must reach the goal G in the bottom-right room.
    With `sensor="walls"` it senses only which sides of its cell are walls, as in McCallum's
    maze, so many cells look alike (at most 16 readings for any size); with `sensor="cell"` it
    sees its cell and the maze is a fully observed MDP. The maze is a pure function of the
    keyword arguments: the same `seed` gives the same layout on every machine.

    ## Keyword arguments
    | name    | default | meaning                                                  |
    |---------|---------|----------------------------------------------------------|
    | rows    | 8       | rooms from top to bottom, 2 to 40                        |
    | columns | 8       | rooms from left to right, 2 to 40                        |
    | loops   | 0.25    | fraction of the spanning tree's remaining walls removed  |
    | seed    | 0       | the layout's random seed (public; not an evaluation seed) |
    | sensor  | "walls" | "walls" (a POMDP) or "cell" (fully observed)             |

    ## Spaces
    | space       | type        | meaning                                                |
    |-------------|-------------|--------------------------------------------------------|
    | state       | Discrete(S) | an open cell, row-major over the non-goal cells; the goal is S-1 |
    | observation | Discrete(O) | the sensor reading, numbered by first appearance; the goal is O-1 |
    | action      | Discrete(4) | 0 = N, 1 = S, 2 = E, 3 = W                              |

    The defaults give S = 139 cells (a layout of 15 x 15 characters) and O = 12.

    ## Dynamics, reward, start, termination
    As the other mazes here: deterministic moves, a move into a wall stays put; -1 per move
    until the goal is entered; the start is uniform over the non-goal cells; entering the goal
    terminates. Discount 1. Episodes are truncated after `horizon` steps: twice the longest
    shortest path to the goal, so that every start can reach it with time to spare.

    ## Source
    Our own problem, a scaled-up version of thesis section 7.7.1's mazes for PSDP on the
    generative model (issue 8: "a large maze generated on the fly").

    ## Version history
    - v1: first version.
    """

    id = "random-maze"
    version = 1

    def __init__(self, rows: int = 8, columns: int = 8, loops: float = 0.25, seed: int = 0, sensor: str = "walls"):
        for name, value in (("rows", rows), ("columns", columns)):
            if type(value) is not int or not 2 <= value <= 40:
                raise ValueError(f"random-maze: {name} must be an integer from 2 to 40")
        if not isinstance(loops, (int, float)) or not 0 <= loops <= 1:
            raise ValueError("random-maze: loops must be a fraction from 0 to 1")
        if type(seed) is not int or seed < 0:
            raise ValueError("random-maze: seed must be a non-negative integer")
        if sensor not in RANDOM_MAZE_SENSORS:
            raise ValueError(f"random-maze: sensor must be one of {sorted(RANDOM_MAZE_SENSORS)}")
        self.layout = generate_layout(rows, columns, float(loops), np.random.default_rng(seed))
        self.maze = GridMaze(self.layout, RANDOM_MAZE_SENSORS[sensor])
        self.state_space = Discrete(self.maze.num_states)
        self.observation_space = Discrete(self.maze.num_observations)
        self.horizon = 2 * int(self.maze.distance_to_goal().max())
