"""The maze POMDPs of thesis section 7.7.1 (problems/rlbench_problems/mazes.py).

Every number here is recomputed from the served tables by search, not read from the module:
fully observed shortest paths (breadth-first search), the best stationary deterministic
memoryless policy (exhaustive search, or branch and bound for Sutton's maze), the best
history-dependent policy (search over belief sets, exact because the moves are
deterministic) and, for the reconstructed hallway, the best non-stationary memoryless policy
(Dijkstra over the joint positions of all starts). The thesis's table (section 7.7.1):

    maze      PSDP mu uniform  PSDP mu iterated  optimal SD  optimal with memory
    Hallway   21               21                infinite    18
    McCallum  55               48                infinite    39
    Sutton    412              412               416         >= 408
"""

import dataclasses
import heapq
import inspect
import itertools
import math
from functools import cache

import numpy as np
import pytest
from scipy import stats

from rlbench.protocol.spaces import Discrete
from rlbench_problems.mazes import GridMazeProblem, HallwayMaze, McCallumMaze, RandomMaze, SuttonMaze
from rlbench_server import registry
from rlbench_server.config import SessionConfig
from rlbench_server.ladder import Hosted
from rlbench_server.problem import ExplicitProblem
from rlbench_server.session import Session

MAZES = [McCallumMaze, SuttonMaze, HallwayMaze]
FULLY_OBSERVED_TOTAL = {McCallumMaze: 39, SuttonMaze: 404, HallwayMaze: 12}
BEST_WITH_MEMORY_TOTAL = {McCallumMaze: 43, SuttonMaze: 408, HallwayMaze: 18}
NUM_STATES_AND_OBSERVATIONS = {McCallumMaze: (11, 7), SuttonMaze: (47, 31), HallwayMaze: (7, 4)}
MOVES = {0: (-1, 0), 1: (1, 0), 2: (0, 1), 3: (0, -1)}  # N, S, E, W as (row, column) steps
INF = math.inf


@dataclasses.dataclass
class Model:
    """The deterministic maze as the tables describe it."""

    next_state: np.ndarray  # [s, a]
    observation: np.ndarray  # [s]
    goal: int
    starts: list[int]


def model_of(problem_class) -> Model:
    tables = problem_class().tables()
    S, A = tables.num_states, tables.num_actions
    t, o = tables.transition, tables.observation
    assert np.all(t["probability"] == 1.0) and np.all(o["probability"] == 1.0), "the mazes are deterministic"
    next_state = np.full((S, A), -1)
    next_state[t["state"], t["action"]] = t["next_state"]
    observation = np.full(S, -1)
    observation[o["state"]] = o["observation"]
    (goal,) = np.flatnonzero(tables.terminal)
    return Model(next_state, observation, int(goal), sorted(tables.start["state"].tolist()))


def distances(successors: list[list[int]], goal: int) -> list[float]:
    """Fewest steps to the goal when state s may move to any of successors[s] (BFS backwards)."""
    predecessors = [[] for _ in successors]
    for state, nexts in enumerate(successors):
        if state != goal:
            for next_state in nexts:
                predecessors[next_state].append(state)
    distance, frontier = [INF] * len(successors), [goal]
    distance[goal] = 0
    while frontier:
        reached = []
        for state in frontier:
            for previous in predecessors[state]:
                if distance[previous] == INF:
                    distance[previous] = distance[state] + 1
                    reached.append(previous)
        frontier = reached
    return distance


def fully_observed_distances(model: Model) -> list[float]:
    return distances([sorted(set(row.tolist())) for row in model.next_state], model.goal)


def memoryless_total(model: Model, policy: dict[int, int]) -> float:
    """Steps to goal summed over the starts under observation -> action; inf if any start loops."""
    return sum(
        distances(
            [
                [int(model.next_state[s, policy[model.observation[s]]])] if s != model.goal else []
                for s in range(len(model.observation))
            ],
            model.goal,
        )[s]
        for s in model.starts
    )


def start_groups(model: Model) -> dict[int, list[int]]:
    groups = {}
    for state in model.starts:
        groups.setdefault(int(model.observation[state]), []).append(state)
    return groups


def every_memoryless_total(model: Model):
    """The totals of all 4^O stationary deterministic memoryless policies (exhaustive)."""
    observations = sorted(start_groups(model))
    for actions in itertools.product(range(4), repeat=len(observations)):
        yield memoryless_total(model, dict(zip(observations, actions)))


def best_memoryless_total(model: Model) -> tuple[float, dict[int, int] | None]:
    """Branch and bound over observation -> action maps, one observation at a time.

    Bound: shortest paths when the assigned observations follow their action and the others
    may take any action (a relaxation, so a lower bound, exact once all are assigned). An
    action that bumps in any cell of an observation leaves that cell in place forever, so it
    is never part of a policy with a finite total. Observations covering the most cells go
    first; children are tried in order of their bound.
    """
    groups = start_groups(model)
    options = {
        o: [a for a in range(4) if all(model.next_state[s, a] != s for s in cells)] for o, cells in groups.items()
    }
    free = [
        sorted({int(model.next_state[s, a]) for a in options[int(model.observation[s])]}) if s != model.goal else []
        for s in range(len(model.observation))
    ]
    order = sorted(groups, key=lambda o: (-len(groups[o]), o))
    best: list = [INF, None]

    def bound(successors):
        distance = distances(successors, model.goal)
        return sum(distance[s] for s in model.starts)

    def search(depth, successors, assignment):
        if depth == len(order):
            if bound(successors) < best[0]:
                best[:] = [bound(successors), dict(assignment)]
            return
        observation, children = order[depth], []
        for action in options[observation]:
            child = list(successors)
            for state in groups[observation]:
                child[state] = [int(model.next_state[state, action])]
            children.append((bound(child), action, child))
        for value, action, child in sorted(children, key=lambda c: c[:2]):
            if value >= best[0]:
                break
            assignment[observation] = action
            search(depth + 1, child, assignment)
            del assignment[observation]

    search(0, free, {})
    return best[0], best[1]


def best_with_memory_total(model: Model, depth: int = 64) -> float:
    """The best history-dependent deterministic policy, by search over belief multisets.

    Moves are deterministic, so a history leaves a set of possible current cells, one per
    start it is consistent with; acting splits the set by the next observation. The search
    is cut at `depth` steps; it is exact when no group's total exceeds `depth`, since a
    branch of length k is walked by at least one start and so costs at least k.
    """

    @cache
    def value(belief: tuple[int, ...], budget: int) -> float:
        if not belief:
            return 0
        if budget == 0:
            return INF
        best = INF
        for action in range(4):
            branches = {}
            for state in belief:
                moved = int(model.next_state[state, action])
                if moved != model.goal:
                    branches.setdefault(int(model.observation[moved]), []).append(moved)
            best = min(best, len(belief) + sum(value(tuple(sorted(b)), budget - 1) for b in branches.values()))
        return best

    totals = [value(tuple(cells), depth) for cells in start_groups(model).values()]
    assert max(totals) <= depth, "deepen the search: it may have cut an optimal branch"
    return sum(totals)


def best_nonstationary_memoryless_total(model: Model) -> float:
    """The best time-indexed observation -> action policy: Dijkstra over where every start is."""
    observations = sorted(start_groups(model))
    first = tuple(model.starts)
    cost, queue = {first: 0}, [(0, first)]
    while queue:
        total, positions = heapq.heappop(queue)
        if total > cost[positions]:
            continue
        if all(p == model.goal for p in positions):
            return total
        running = sum(p != model.goal for p in positions)
        for actions in itertools.product(range(4), repeat=len(observations)):
            policy = dict(zip(observations, actions))
            moved = tuple(
                p if p == model.goal else int(model.next_state[p, policy[model.observation[p]]]) for p in positions
            )
            if total + running < cost.get(moved, INF):
                cost[moved] = total + running
                heapq.heappush(queue, (total + running, moved))
    return INF


# ---- the tables ---------------------------------------------------------------------------


@pytest.mark.parametrize("maze", MAZES)
def test_tables_validate_and_every_row_sums_to_one(maze):
    problem = maze()
    tables = problem.tables()
    tables.validate()
    S, A, O = tables.num_states, tables.num_actions, tables.num_observations
    assert (S, O) == NUM_STATES_AND_OBSERVATIONS[maze] and A == 4
    assert problem.state_space == Discrete(S) and problem.observation_space == Discrete(O)
    assert problem.action_space == Discrete(4)
    t, o, s0 = tables.transition, tables.observation, tables.start
    np.testing.assert_array_equal(np.bincount(t["state"] * A + t["action"], t["probability"], S * A), 1.0)
    np.testing.assert_array_equal(np.bincount(o["state"], o["probability"], S), 1.0)
    assert s0["probability"].sum() == pytest.approx(1.0, abs=1e-12)
    assert sorted(np.unique(o["observation"])) == list(range(O)), "observation ids are dense"
    model = model_of(maze)
    assert model.goal == S - 1 and tables.terminal.tolist() == [False] * (S - 1) + [True]
    assert model.starts == list(range(S - 1)) and np.all(s0["probability"] == 1.0 / (S - 1))
    assert np.all(tables.reward[:-1] == -1.0) and np.all(tables.reward[-1] == 0.0)
    assert np.all(model.next_state[model.goal] == model.goal), "the goal is absorbing"
    assert model.observation[model.goal] == O - 1 and np.sum(model.observation == O - 1) == 1
    assert (problem.discount, problem.horizon, problem.reward_range) == (1.0, 200, (-1.0, 0.0))


@pytest.mark.parametrize("maze", MAZES)
def test_the_spec_sheet_shows_the_state_and_observation_maps(maze):
    def squeeze(text):
        return "\n".join(" ".join(line.split()) for line in text.splitlines())

    doc = squeeze(inspect.getdoc(maze))
    assert squeeze(maze.maze.render(range(maze.maze.num_states))) in doc
    assert squeeze(maze.maze.render(maze.maze.observation_of)) in doc
    for name in (
        "## Description",
        "## Spaces",
        "## Dynamics",
        "## Reward",
        "## Start, termination, truncation",
        "## Source",
        "## Version history",
    ):
        assert name in doc


def test_mccallum_is_prisms_cheese_maze():
    """Transitions and observations (PRISM's o minus one) of prism-examples/pomdps/simple/maze.prism."""
    prism_moves = {  # state: (N, S, E, W)
        0: (0, 5, 1, 0),
        1: (1, 1, 2, 0),
        2: (2, 6, 3, 1),
        3: (3, 3, 4, 2),
        4: (4, 7, 4, 3),
        5: (0, 8, 5, 5),
        6: (2, 10, 6, 6),
        7: (4, 9, 7, 7),
        8: (5, 8, 8, 8),
        9: (7, 9, 9, 9),
    }
    model = model_of(McCallumMaze)
    assert {s: tuple(model.next_state[s].tolist()) for s in range(10)} == prism_moves
    assert model.observation.tolist() == [0, 1, 2, 1, 3, 4, 4, 4, 5, 5, 6]
    walls = {state: set(McCallumMaze.maze.readings[model.observation[state]]) for state in range(10)}
    assert walls == {
        0: set("WN"),
        1: set("NS"),
        2: set("N"),
        3: set("NS"),
        4: set("NE"),
        5: set("EW"),
        6: set("EW"),
        7: set("EW"),
        8: set("EWS"),
        9: set("EWS"),
    }


def test_sutton_is_the_dyna_maze_with_thirty_eight_neighbour_observations():
    maze = SuttonMaze.maze
    obstacles = {(1, 2), (2, 2), (3, 2), (0, 7), (1, 7), (2, 7), (4, 5)}
    assert set(maze.cells) == {(r, c) for r in range(6) for c in range(9)} - obstacles
    assert maze.cells[maze.goal] == (0, 8) and len(maze.cells) - 1 == 46
    model = model_of(SuttonMaze)
    assert len(set(model.observation[model.starts].tolist())) == 30
    for state, (r, c) in enumerate(maze.cells[:-1]):  # the reading is the 8-neighbour pattern
        expected = "".join(
            "." if (r + dr, c + dc) in set(maze.cells) else "#"
            for dr in (-1, 0, 1)
            for dc in (-1, 0, 1)
            if (dr, dc) != (0, 0)
        )
        assert maze.readings[model.observation[state]] == expected


def test_hallway_is_a_corridor_whose_inner_cells_look_alike():
    model = model_of(HallwayMaze)
    assert HallwayMaze.maze.cells == ((0, 0), (0, 1), (0, 2), (0, 4), (0, 5), (0, 6), (0, 3))
    assert model.observation.tolist() == [0, 1, 1, 1, 1, 2, 3]
    assert HallwayMaze.maze.readings == ("NSW", "NS", "NSE", "goal")


@pytest.mark.parametrize("maze", MAZES)
def test_seeded_sampling_reproduces_the_deterministic_moves(maze):
    """Expected moves come from the layout text alone: one step, unless a wall or the edge."""
    layout, cells = maze.layout, maze.maze.cells
    goal = len(cells) - 1
    state_of = {cell: state for state, cell in enumerate(cells)}
    states, actions = np.repeat(np.arange(len(cells)), 4), np.tile(np.arange(4), len(cells))
    expected = []
    for state, action in zip(states, actions):
        r, c = cells[state][0] + MOVES[action][0], cells[state][1] + MOVES[action][1]
        inside = 0 <= r < len(layout) and 0 <= c < len(layout[0]) and layout[r][c] != "#"
        expected.append(goal if state == goal else state_of[(r, c)] if inside else state)
    tables = maze().tables()
    session = Session(Hosted(maze()), SessionConfig(eval_secret=bytes(32), seed=7))
    assert session.handle({"type": "hello", "protocol": [1], "access": "seeded-generative"})["type"] == "welcome"
    reply = session.handle(
        {
            "type": "sample",
            "states": states,
            "actions": actions,
            "seeds": np.arange(len(states), dtype=np.uint64) + 1000,
        }
    )
    assert reply["states"].tolist() == expected
    observation_of = model_of(maze).observation
    assert reply["observations"].tolist() == observation_of[expected].tolist()
    assert reply["rewards"].tolist() == tables.reward[states, actions].tolist()
    assert reply["terminal"].tolist() == [s == goal for s in expected]
    starts = session.handle({"type": "start", "seeds": np.arange(200 * goal, dtype=np.uint64)})
    counts = np.bincount(starts["states"], minlength=goal + 1)
    assert counts[goal] == 0 and stats.chisquare(counts[:goal]).pvalue > 1e-3
    assert starts["observations"].tolist() == observation_of[starts["states"]].tolist()


# ---- the thesis's numbers ---------------------------------------------------------------


@pytest.mark.parametrize("maze", MAZES)
def test_fully_observed_shortest_paths_total(maze):
    model = model_of(maze)
    assert sum(fully_observed_distances(model)[s] for s in model.starts) == FULLY_OBSERVED_TOTAL[maze]


@pytest.mark.parametrize("maze", MAZES)
def test_best_policy_with_memory_total(maze):
    """Hallway 18 and Sutton 408 match the thesis ("18", ">= 408"). For McCallum the thesis's
    39 is the fully observed optimum: with memory, telling apart cells 5, 6, 7 (a step north)
    costs 2 more than knowing the cell, and so does telling apart cells 1 and 3 (a step
    east), so the best total is 39 + 4 = 43."""
    assert best_with_memory_total(model_of(maze)) == BEST_WITH_MEMORY_TOTAL[maze]


def test_mccallum_no_stationary_deterministic_memoryless_policy_reaches_the_goal_from_every_start():
    totals = list(every_memoryless_total(model_of(McCallumMaze)))
    assert len(totals) == 4**6 and all(total == INF for total in totals)
    assert best_memoryless_total(model_of(McCallumMaze))[0] == INF  # the branch and bound agrees


def test_sutton_best_stationary_deterministic_memoryless_policy_totals_416():
    model = model_of(SuttonMaze)
    total, policy = best_memoryless_total(model)
    assert total == 416
    assert memoryless_total(model, policy) == 416


def test_the_branch_and_bound_agrees_with_exhaustive_search_on_a_small_maze():
    """A check of the search itself: a 2 x 4 room where memoryless policies do reach the goal."""

    class Room(GridMazeProblem):
        """A test room."""

        id, version = "room", 1
        layout = ("...G", "....")
        sensor = McCallumMaze.sensor

    model = model_of(Room)
    exhaustive = min(every_memoryless_total(model))
    assert exhaustive < INF and best_memoryless_total(model)[0] == exhaustive


def test_hallway_matches_the_thesis():
    """The reconstruction's claims: optimal SD infinite (no stationary deterministic memoryless
    policy reaches the goal from every start), optimal with memory 18 (above), and the best
    non-stationary memoryless deterministic policy 21, which is what PSDP found (thesis: 21 with
    mu uniform and iterated): first east to clear the west half, then west."""
    model = model_of(HallwayMaze)
    totals = list(every_memoryless_total(model))
    assert len(totals) == 4**3 and all(total == INF for total in totals)
    assert best_nonstationary_memoryless_total(model) == 21
    # Such a policy: three steps east in the middle (the east end waits two steps), then west.
    east_then_west = [{0: 2, 1: 2, 2: 0}] * 2 + [{0: 2, 1: 2, 2: 3}] + [{0: 2, 1: 3, 2: 3}] * 2
    steps = []
    for start in model.starts:
        state, t = start, 0
        while state != model.goal:
            state, t = int(model.next_state[state, east_then_west[t][model.observation[state]]]), t + 1
        steps.append(t)
    assert steps == [3, 2, 1, 5, 5, 5] and sum(steps) == 21


# ---- scoring through the server -----------------------------------------------------------


def fully_observed(maze) -> ExplicitProblem:
    """The maze with the state as its observation: the same tables otherwise, so the server
    draws the same starts and moves; a way to hand the shortest-path policy the state."""
    tables = maze().tables()
    S = tables.num_states

    class FullyObserved(ExplicitProblem):
        id, version = maze.id + "-fully-observed", maze.version
        state_space = observation_space = Discrete(S)
        action_space, discount, horizon = maze.action_space, maze.discount, maze.horizon
        reward_range = maze.reward_range

        def tables(self):
            return dataclasses.replace(
                tables,
                num_observations=S,
                observation={"state": np.arange(S), "observation": np.arange(S), "probability": np.ones(S)},
            )

    return FullyObserved()


@pytest.mark.parametrize("maze", MAZES)
def test_the_shortest_path_policy_scores_minus_the_total_over_the_start_cells(maze):
    model = model_of(maze)
    distance = fully_observed_distances(model)
    policy = np.array([min(range(4), key=lambda a: distance[model.next_state[s, a]]) for s in range(len(distance))])
    episodes = 4000
    session = Session(
        Hosted(fully_observed(maze)), SessionConfig(eval_secret=bytes(range(32)), evaluation_episodes=episodes)
    )
    assert session.handle({"type": "hello", "protocol": [1], "access": "explicit"})["type"] == "welcome"
    reply = session.handle({"type": "evaluate"})
    while reply["type"] == "observe":
        reply = session.handle({"type": "act", "actions": policy[reply["observations"]]})
    record = reply["record"]
    start_distances = np.array([distance[s] for s in model.starts])
    assert set(record["returns"]) <= set((-start_distances).tolist()), "every episode walks a shortest path"
    mean, sigma = -FULLY_OBSERVED_TOTAL[maze] / len(model.starts), start_distances.std()
    assert record["episodes"] == episodes
    assert abs(record["score"] - mean) <= 4 * sigma / math.sqrt(episodes)  # CLT: a 4-sigma band


# ---- random-maze-v1 -----------------------------------------------------------------------


def random_maze(**kwargs) -> RandomMaze:
    return registry.make("random-maze-v1", **kwargs)


def test_a_random_maze_is_a_pure_function_of_its_keyword_arguments():
    assert random_maze(seed=3).layout == random_maze(seed=3).layout
    assert random_maze(seed=3).layout != random_maze(seed=4).layout
    assert random_maze(rows=5, columns=9).layout != random_maze(rows=5, columns=9, loops=0.5).layout


@pytest.mark.parametrize("kwargs", [{}, {"rows": 3, "columns": 11, "seed": 5}, {"loops": 0.0}, {"loops": 1.0}])
def test_a_random_maze_is_well_formed_and_every_cell_reaches_the_goal(kwargs):
    problem = random_maze(**kwargs)
    tables = problem.tables()
    tables.validate()
    rows, columns = kwargs.get("rows", 8), kwargs.get("columns", 8)
    assert len(problem.layout) == 2 * rows - 1 and len(problem.layout[0]) == 2 * columns - 1
    assert problem.layout[-1][-1] == "G"
    model = model_of(lambda: problem)
    distance = fully_observed_distances(model)
    assert max(distance) < INF, "every cell reaches the goal"
    assert problem.horizon == 2 * max(distance)
    assert problem.maze.distance_to_goal().tolist() == distance
    rooms, open_cells = rows * columns, len(problem.maze.cells)
    if kwargs.get("loops") == 0.0:
        assert open_cells == 2 * rooms - 1, "a spanning tree of the rooms: rooms - 1 passages"
    if kwargs.get("loops") == 1.0:
        assert open_cells == rooms + rows * (columns - 1) + columns * (rows - 1), "every passage open"


def test_the_walls_sensor_aliases_cells_and_the_cell_sensor_does_not():
    walls, cell = random_maze(rows=10, columns=10), random_maze(rows=10, columns=10, sensor="cell")
    assert walls.layout == cell.layout and walls.maze.num_states == cell.maze.num_states
    assert walls.maze.num_observations <= 16 + 1 < walls.maze.num_states
    assert cell.maze.num_observations == cell.maze.num_states


@pytest.mark.parametrize(
    "kwargs", [{"rows": 1}, {"columns": 41}, {"rows": 2.5}, {"loops": -0.1}, {"seed": -1}, {"sensor": "sonar"}]
)
def test_a_random_maze_rejects_bad_keyword_arguments(kwargs):
    with pytest.raises(ValueError, match="random-maze"):
        random_maze(**kwargs)
