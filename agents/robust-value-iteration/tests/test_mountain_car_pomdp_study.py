"""agents/robust-value-iteration's mountain_car_pomdp: the thesis 9.5.2 study's model and planners."""

import numpy as np

from rlbench_agent_robust_value_iteration import mountain_car_pomdp as study


def test_states_are_stratified_over_the_sub_cells_of_their_cell():
    states, cells = study.states_in_cells(np.random.default_rng(0), 64, 8)
    assert np.array_equal(cells, np.repeat(np.arange(400), 64))
    i, j = np.divmod(cells, 20)
    x = (states[:, 0] - study.POSITION_EDGES[i]) / (study.POSITION_EDGES[i + 1] - study.POSITION_EDGES[i])
    v = (states[:, 1] - study.VELOCITY_EDGES[j]) / (study.VELOCITY_EDGES[j + 1] - study.VELOCITY_EDGES[j])
    sub = np.floor(x * 8).astype(int) * 8 + np.floor(v * 8).astype(int)
    assert np.array_equal(sub, np.tile(np.arange(64), 400)), "sample k of a cell lies in its finest sub-cell k"


def test_the_planners_take_the_mean_of_the_worst_sub_cell():
    """One step, no successors: Q(c, a) = min over the G^2 sub-cells of their samples' mean reward."""
    rng = np.random.default_rng(1)
    rewards = rng.normal(size=(400, 3, 64))
    next_cells, terminal = np.zeros((400, 3, 64), dtype=np.int64), np.ones((400, 3, 64), dtype=bool)
    fine = rewards.reshape(400, 3, 8, 8)
    for split in study.SUBDIVISIONS:
        blocks = fine.reshape(400, 3, split, 8 // split, split, 8 // split).mean(axis=(3, 5)).reshape(400, 3, -1)
        policy, value = study.plan(rewards, next_cells, terminal, 1, split)
        np.testing.assert_allclose(value, blocks.min(axis=2).max(axis=1))
        assert np.array_equal(policy, blocks.min(axis=2).argmax(axis=1))
    _, mean_value = study.plan(rewards, next_cells, terminal, 1, 1)
    np.testing.assert_allclose(mean_value, rewards.mean(axis=2).max(axis=1))


def test_a_cell_that_can_hold_the_car_forever_is_worth_the_whole_horizon_to_the_per_sample_disturber():
    """A sample staying in its own cell is the worst case at G = 8 but is averaged away at G = 1."""
    rewards = -np.ones((400, 1, 64))
    terminal = np.ones((400, 1, 64), dtype=bool)
    next_cells = np.zeros((400, 1, 64), dtype=np.int64)
    terminal[0, 0, 0] = False  # cell 0's first sample stays in cell 0
    _, worst = study.plan(rewards, next_cells, terminal, 50, 8)
    _, average = study.plan(rewards, next_cells, terminal, 50, 1)
    assert worst[0] == -50 and -1.02 < average[0] < -1.0
