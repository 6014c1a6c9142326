"""Thesis section 9.5.2, the mountain-car POMDP: certainty-equivalent against robust dynamic programming.

The car is seen only through a 20 x 20 grid of sensor cells (mountain-car-pomdp-extended-v1:
12 actions, a control held for 1, 2, 4 or 8 steps). Both planners treat the cells as the states
of a discrete MDP and learn it the thesis's way, through the generative model: from SAMPLES
states drawn uniformly in every cell, one step of every action (the server's dynamics), each
sample k giving a reward r_k, a next cell c'_k and whether the top was reached.

- certainty equivalence: every state of a cell is equally likely, so the model is the samples'
  empirical distribution, Q(c, a) = mean_k [r_k + V(c'_k)];
- robust (Algorithm 13 with the thesis's "simple minimization over a finite sample set" of
  "possible next state distributions"): each cell is split into G x G sub-cells, each sub-cell's
  samples give one possible distribution, and the disturber picks the worst of the G^2:
  Q(c, a) = min_g mean_{k in g} [r_k + V(c'_k)] (V = 0 past the top). G = 1 is certainty
  equivalence; as G grows the disturber approaches choosing the worst single state of the cell.

Both iterate V(c) = max_a Q(c, a) (gamma = 1) over the problem's 500-decision horizon. Then, for
each policy, CHECKS fresh states per cell are flown through the generative model until the top
or the horizon, and each cell's simulated return is compared with its planned value: the
robust value should lie below the simulated return everywhere (it is a lower bound on
performance, an upper bound on cost), while the certainty-equivalent value overestimates the
return (underestimates the cost) in places, along the policy's switching curves. The server
also scores both policies from the problem's own start states (EPISODES episodes, fixed secret).

    python -m rlbench_agent_robust_value_iteration.mountain_car_pomdp        (a few minutes)

writes results/mountain_car_pomdp.json and results/fig9_4_mountain_car_pomdp.png and prints the
tables of the README.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt

import rlbench

FOLDER = Path(__file__).resolve().parents[2]
"""agents/robust-value-iteration, whose results/ the studies write."""
PROBLEM = "mountain-car-pomdp-extended-v1"
BINS = 20
POSITION_EDGES = np.linspace(-1.2, 0.5, BINS + 1)
VELOCITY_EDGES = np.linspace(-0.07, 0.07, BINS + 1)
"""The sensor grid of the problem's spec sheet (`rlbench info mountain-car-pomdp-v1`)."""
SAMPLES = 64
"""States per cell behind each (cell, action) row of the model, stratified over the sub-cells."""
SUBDIVISIONS = (1, 2, 4, 8)
"""G, sub-cells per axis: the robust planners' possible distributions per cell are G^2."""
SHOWN = 2
"""The G of the robust planner in the table and the figure."""
CHECKS = 10
"""Fresh states per cell flown to check each planned value."""
EPISODES = 1000
SECRET = "95" * 32
SERVER = [
    sys.executable,
    "-m",
    "rlbench_server",
    "serve",
    PROBLEM,
    "--budget",
    str(10**9),
    "--eval-secret",
    SECRET,
    "--episodes",
    str(EPISODES),
    "--seed",
    "0",
]


def states_in_cells(rng: np.random.Generator, per_cell: int, split: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """`per_cell` states in every cell, uniform within each of its split x split sub-cells in turn
    (per_cell / split^2 each), and each one's cell 20 i + j."""
    cells = np.repeat(np.arange(BINS * BINS), per_cell)
    i, j = np.divmod(cells, BINS)
    sub_i, sub_j = np.divmod(np.arange(len(cells)) % per_cell // (per_cell // split**2), split)
    u = (np.stack([sub_i, sub_j], axis=1) + rng.random((len(cells), 2))) / split
    positions = POSITION_EDGES[i] + u[:, 0] * (POSITION_EDGES[i + 1] - POSITION_EDGES[i])
    velocities = VELOCITY_EDGES[j] + u[:, 1] * (VELOCITY_EDGES[j + 1] - VELOCITY_EDGES[j])
    return np.stack([positions, velocities], axis=1), cells


def sample_in_chunks(session: rlbench.Session, states: np.ndarray, actions: np.ndarray):
    """`sample_batch` within the server's max_batch."""
    size = session.welcome["limits"]["max_batch"]
    parts = [session.sample_batch(states[k : k + size], actions[k : k + size]) for k in range(0, len(states), size)]
    return (
        np.concatenate([p.states for p in parts]),
        np.concatenate([p.observations for p in parts]),
        np.concatenate([p.rewards for p in parts]),
        np.concatenate([p.terminal for p in parts]),
    )


def learn_model(session: rlbench.Session, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rewards, next cells and top-reached flags of shape (cells, actions, SAMPLES), the samples
    stratified over the finest sub-cells (so every coarser split groups them evenly too)."""
    space = session.action_space
    if not isinstance(space, rlbench.Discrete) or space.start:  # the action indices are sent as they are
        raise ValueError(f"{PROBLEM}: the model needs Discrete actions from 0, not {space}")
    actions = space.n
    states, _ = states_in_cells(rng, SAMPLES, max(SUBDIVISIONS))
    states = np.repeat(states, actions, axis=0)
    chosen = np.tile(np.arange(actions), len(states) // actions)
    _, cells, rewards, terminal = sample_in_chunks(session, states, chosen)
    shape = (BINS * BINS, SAMPLES, actions)
    return (
        rewards.reshape(shape).transpose(0, 2, 1),
        cells.reshape(shape).transpose(0, 2, 1),
        terminal.reshape(shape).transpose(0, 2, 1),
    )


def plan(rewards: np.ndarray, next_cells: np.ndarray, terminal: np.ndarray, horizon: int, split: int):
    """Backward induction over the horizon with gamma = 1 against the worst of the split^2
    sub-cell distributions (split 1: certainty equivalence); the first step's policy and values."""
    finest = max(SUBDIVISIONS)
    value = np.zeros(BINS * BINS)
    for _ in range(horizon):
        outcomes = rewards + np.where(terminal, 0.0, value[next_cells])
        fine = outcomes.reshape(*outcomes.shape[:2], finest, finest, -1)  # (cell, action, sub_i, sub_j, sample)
        coarse = fine.reshape(*outcomes.shape[:2], split, finest // split, split, finest // split, -1)
        q = coarse.mean(axis=(3, 5, 6)).min(axis=(2, 3))
        value = q.max(axis=1)
    return q.argmax(axis=1), value


def fly(session: rlbench.Session, policy: np.ndarray, rng: np.random.Generator, horizon: int):
    """The return of CHECKS fresh states per cell under the cell policy, through the generative model."""
    states, cells = states_in_cells(rng, CHECKS)
    returns, running, observations = np.zeros(len(states)), np.ones(len(states), dtype=bool), cells.copy()
    for _ in range(horizon):
        index = np.flatnonzero(running)
        if not index.size:
            break
        next_states, next_cells, rewards, terminal = sample_in_chunks(
            session, states[index], policy[observations[index]]
        )
        returns[index] += rewards
        states[index], observations[index] = next_states, next_cells
        running[index[terminal]] = False
    return returns.reshape(BINS * BINS, CHECKS), cells.reshape(BINS * BINS, CHECKS)[:, 0]


def server_score(policy: np.ndarray) -> dict:
    with rlbench.spawn(SERVER, access="reset") as session:
        record = session.evaluate_batch(lambda observations, episodes, step: policy[observations])
    return {"score": record["score"], "ci95": record["ci95"]}


def grid(values: np.ndarray) -> np.ndarray:
    """Cell values as a (velocity, position) image."""
    return values.reshape(BINS, BINS).T


def name(split: int) -> str:
    return "certainty-equivalent (G = 1)" if split == 1 else f"robust, G = {split}"


def draw(results: dict, path: Path) -> None:
    ce, robust = results[name(1)], results[name(SHOWN)]
    panels = [
        (
            f"{name(1)}: planned value - simulated return\n(> 0: the MDP promises more than it delivers)",
            np.array(ce["planned"]) - np.array(ce["simulated"]),
            "RdBu_r",
        ),
        (
            f"{name(SHOWN)}: planned value - simulated return\n(<= 0: a lower bound)",
            np.array(robust["planned"]) - np.array(robust["simulated"]),
            "RdBu_r",
        ),
        (
            f"simulated return, {name(SHOWN)} - {name(1)}\n(> 0: the robust controller does better)",
            np.array(robust["simulated"]) - np.array(ce["simulated"]),
            "PiYG",
        ),
    ]
    figure, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    for axis, (title, values, colours) in zip(axes, panels):
        limit = max(np.abs(values).max(), 1e-9)
        image = axis.pcolormesh(POSITION_EDGES, VELOCITY_EDGES, grid(values), cmap=colours, vmin=-limit, vmax=limit)
        figure.colorbar(image, ax=axis, fraction=0.046, label="steps")
        axis.set(xlabel="position x", ylabel="velocity v", title=title)
        axis.title.set_fontsize(9)
    figure.suptitle(
        f"{PROBLEM}: per sensor cell, the mean over {CHECKS} states flown by the server's dynamics "
        f"(model: {SAMPLES} samples per cell and action)",
        fontsize=9,
    )
    figure.tight_layout()
    figure.savefig(path, dpi=120)


def main() -> None:
    rng = np.random.default_rng(0)
    results = {}
    with rlbench.spawn(SERVER, access="generative") as session:
        horizon = session.horizon
        model = learn_model(session, rng)
        for split in SUBDIVISIONS:
            policy, planned = plan(*model, horizon, split)
            returns, _ = fly(session, policy, rng, horizon)
            results[name(split)] = {
                "policy": policy.tolist(),
                "planned": planned.tolist(),
                "simulated": returns.mean(axis=1).tolist(),
                "worst": returns.min(axis=1).tolist(),
            }
    for r in results.values():
        r["server"] = server_score(np.array(r["policy"]))
    print(f"| {PROBLEM} | " + " | ".join(results) + " |\n|---|" + "---|" * len(results))
    rows: dict[str, list[str]] = {
        "server score from the start states": [],
        "mean planned value over the cells": [],
        "mean simulated return over the cells": [],
        "cells whose planned value exceeds their mean return": [],
        "largest overestimate of a cell's mean return (steps)": [],
        "cells never reaching the top": [],
    }
    for r in results.values():
        planned, simulated = np.array(r["planned"]), np.array(r["simulated"])
        rows["server score from the start states"].append(
            f"{r['server']['score']:.1f} [{r['server']['ci95'][0]:.1f}, {r['server']['ci95'][1]:.1f}]"
        )
        rows["mean planned value over the cells"].append(f"{planned.mean():.1f}")
        rows["mean simulated return over the cells"].append(f"{simulated.mean():.1f}")
        rows["cells whose planned value exceeds their mean return"].append(f"{int((planned > simulated + 1e-9).sum())}")
        rows["largest overestimate of a cell's mean return (steps)"].append(f"{(planned - simulated).max():.1f}")
        rows["cells never reaching the top"].append(f"{int((np.array(r['worst']) <= -horizon).sum())}")
    for label, values in rows.items():
        print(f"| {label} | " + " | ".join(values) + " |")
    better = np.array(results[name(SHOWN)]["simulated"]) - np.array(results[name(1)]["simulated"])
    print(
        f"\n{name(SHOWN)} flies better than {name(1)} in {int((better > 0.5).sum())} cells and worse in "
        f"{int((better < -0.5).sum())} (by more than half a step on the mean of {CHECKS} states)"
    )
    out = FOLDER / "results"
    out.mkdir(exist_ok=True)
    (out / "mountain_car_pomdp.json").write_text(
        json.dumps({"problem": PROBLEM, "samples_per_cell_and_action": SAMPLES, "checks_per_cell": CHECKS, **results})
    )
    draw(results, out / "fig9_4_mountain_car_pomdp.png")


if __name__ == "__main__":
    main()
