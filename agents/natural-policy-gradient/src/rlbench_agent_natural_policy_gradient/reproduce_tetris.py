"""The Tetris case study of Kakade (2002) and thesis ch. 5: the natural gradient's lines cleared
against iterations, next to the standard gradient's.

For each seed and each gradient, tetris_gradient.py's learner runs against its own tetris-v1 server
(reset model, `--seed` = the seed, a fixed evaluation secret) from theta = 0, and every
`--checkpoint-every` iterations asks the server for a checkpoint: the stochastic policy scored on
the server's own 10 games (their seeds depend on the secret and the checkpoint's index only, so
both gradients meet the same games at the same checkpoint). Everything else is tetris_gradient.py's
default: 16 games an iteration and, for both, the "metric" step rule with eta = 0.5 unless
--step and --learning-rate say otherwise.

Writes results/NAME.json (every checkpoint of every run) and results/NAME.png, NAME = tetris
unless --name says otherwise, and prints a markdown table of the mean server score (lines per
game) over the seeds, then the range.

    python -m rlbench_agent_natural_policy_gradient.reproduce_tetris        # 4-10 minutes on 2 busy cores
    python -m rlbench_agent_natural_policy_gradient.reproduce_tetris --step euclidean --name tetris-euclidean
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

import rlbench
from rlbench_agent_natural_policy_gradient.natural_policy_gradient import STEPS
from rlbench_agent_natural_policy_gradient.tetris_gradient import GRADIENTS, Settings, learn

FOLDER = Path(__file__).resolve().parents[2]
"""agents/natural-policy-gradient, whose results/ the studies write."""
EVAL_SECRET = "00" * 32
"""Fixed, so that the checkpoint games are the same in every run and on every machine."""


def serve_command(seed: int) -> list[str]:
    cli = shutil.which("rlbench", path=os.path.dirname(sys.executable)) or shutil.which("rlbench")
    if cli is None:
        raise SystemExit("reproduce_tetris: the `rlbench` command is not installed (make install)")
    return [
        cli,
        "serve",
        "tetris-v1",
        "--access",
        "reset",
        "--budget",
        str(10**12),
        "--seed",
        str(seed),
        "--eval-secret",
        EVAL_SECRET,
    ]


def run(settings: Settings) -> list[dict]:
    """The checkpoints of one learning run: iteration, samples, server score and its ci95."""
    with rlbench.spawn(serve_command(settings.seed), access="reset", instances=settings.instances) as session:
        _, checkpoints = learn(session, settings, np.random.default_rng(settings.seed))
    return [
        {key: c[key] for key in ("iteration", "samples_used", "score", "ci95", "training_lines")} for c in checkpoints
    ]


def table(results: dict) -> str:
    """Markdown: per checkpoint iteration, mean (min to max) over seeds of each gradient's score."""
    lines = [
        "| iteration | " + " | ".join(f"{g} gradient: lines per game" for g in GRADIENTS) + " |",
        "|---|" + "---|" * len(GRADIENTS),
    ]
    iterations = [c["iteration"] for c in next(iter(results[GRADIENTS[0]].values()))]
    for k, iteration in enumerate(iterations):
        cells = []
        for gradient in GRADIENTS:
            scores = np.array([runs[k]["score"] for runs in results[gradient].values()])
            cells.append(f"{scores.mean():.1f} ({scores.min():.1f} to {scores.max():.1f})")
        lines.append(f"| {iteration} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(results: dict, path: Path, rule: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise SystemExit(
            "reproduce_tetris: the plot needs matplotlib (pip install matplotlib), or pass --no-plot"
        ) from None
    figure, axis = plt.subplots(figsize=(7, 4.5))
    for gradient, colour in zip(GRADIENTS, ("C0", "C3")):
        runs = list(results[gradient].values())
        iterations = [c["iteration"] for c in runs[0]]
        scores = np.array([[c["score"] for c in r] for r in runs])
        for row in scores:
            axis.plot(iterations, row, color=colour, lw=0.8, alpha=0.35)
        axis.plot(
            iterations,
            scores.mean(axis=0),
            color=colour,
            lw=2.5,
            label=f"{gradient} gradient (mean of {len(runs)} seeds)",
        )
    axis.set(
        xlabel="iteration (16 games each)",
        ylabel="lines per game (server checkpoint, 10 games)",
        title=f"Tetris (tetris-v1): natural vs standard policy gradient\n{rule}",
        ylim=(0, None),
    )
    axis.legend()
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--iterations", type=int, default=57)
    parser.add_argument("--checkpoint-every", type=int, default=3, help="at most 20 checkpoints per run")
    parser.add_argument("--step", choices=STEPS, default=Settings.step, help="the step rule of both gradients")
    parser.add_argument("--learning-rate", type=float, default=Settings.learning_rate, help="eta of the step rule")
    parser.add_argument("--out", type=Path, default=FOLDER / "results")
    parser.add_argument("--name", default="tetris", help="stem of the JSON and PNG files")
    parser.add_argument("--no-plot", action="store_true")
    options = parser.parse_args()
    if min(options.iterations, options.checkpoint_every, options.learning_rate) <= 0:
        raise SystemExit("reproduce_tetris: --iterations, --checkpoint-every and --learning-rate must be positive")
    base = Settings(
        iterations=options.iterations,
        checkpoint_every=options.checkpoint_every,
        step=options.step,
        learning_rate=options.learning_rate,
    )
    results: dict[str, dict[str, list[dict]]] = {gradient: {} for gradient in GRADIENTS}  # gradient -> seed -> run
    started = time.time()
    for seed in options.seeds:
        for gradient in GRADIENTS:
            results[gradient][str(seed)] = run(replace(base, gradient=gradient, seed=seed))
            last = results[gradient][str(seed)][-1]
            print(
                f"seed {seed}, {gradient}: {last['score']:.1f} lines per game at iteration {last['iteration']} "
                f"({last['samples_used']} samples; {time.time() - started:.0f} s so far)",
                flush=True,
            )
    options.out.mkdir(parents=True, exist_ok=True)
    settings = {key: value for key, value in asdict(base).items() if key not in ("gradient", "seed")}
    (options.out / f"{options.name}.json").write_text(
        json.dumps(
            {
                "problem": "tetris-v1",
                "access": "reset",
                "eval_secret": EVAL_SECRET,
                "seeds": options.seeds,
                "settings": settings,
                "seconds": round(time.time() - started),
                "runs": results,
            },
            indent=1,
        )
        + "\n"
    )
    print(table(results))
    print(f"wrote {options.out / options.name}.json")
    if not options.no_plot:
        plot(results, options.out / f"{options.name}.png", f"{options.step} step, eta = {options.learning_rate:g}")
        print(f"wrote {options.out / options.name}.png")


if __name__ == "__main__":
    main()
