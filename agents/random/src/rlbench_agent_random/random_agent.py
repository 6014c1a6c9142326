"""The random agent: every action uniform over the action space, whatever the access model.

It learns nothing. Under the trace model it lives its whole budget at random (the trace
score is the life's average reward); under every other model it asks to be evaluated at once.
Run it with `rlbench run --problem P --access MODEL -- python -m rlbench_agent_random`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

import rlbench


@dataclass
class Settings:
    seed: int = int(os.environ.get("RLBENCH_SEED", "0"))
    """Seed of the agent's own generator (the runner passes its --seed as RLBENCH_SEED)."""


def main(settings: Settings) -> None:
    rng = np.random.default_rng(settings.seed)
    with rlbench.connect() as session:
        if session.access == "trace":
            for _ in range(session.budget // session.instances):
                session.step_batch(session.action_space.sample(rng, session.instances))
        record = session.evaluate_batch(
            lambda observations, episodes, step: session.action_space.sample(rng, len(episodes))
        )
    print(f"random agent: server score {record['score']:.4f} on {record['problem']}")
