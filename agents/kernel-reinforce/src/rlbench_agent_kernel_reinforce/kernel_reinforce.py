"""Kernel REINFORCE: policy search by functional gradient ascent in an RKHS (thesis chapter 4).

The agent's command line: its settings' check and `main`. The algorithm itself is
rlbench_agent_shared.kernel_reinforce, which covariant-kernel-policy-search builds on too.

    rlbench run --problem mountain-car-thesis-v1 --access reset --budget 1000000 -- \\
        python -m rlbench_agent_kernel_reinforce --actions 0,2 --gradient-steps 10
"""

from __future__ import annotations

import rlbench
from rlbench_agent_shared.kernel_reinforce import Settings, fail, learn


def check(settings: Settings) -> None:
    if settings.variant not in ("functional", "naive"):
        fail(f"--variant is functional or naive, not {settings.variant!r}")
    if settings.mode not in ("batch", "online"):
        fail(f"--mode is batch or online, not {settings.mode!r}")
    if not settings.width > 0:
        fail(f"--width must be positive, not {settings.width}")
    if not (
        settings.step_size > 0 and settings.regularisation >= 0 and settings.step_size * settings.regularisation < 1
    ):
        fail(
            "--step-size must be positive and --regularisation non-negative, with step_size * regularisation < 1 "
            f"(the shrink factor 1 - alpha lambda must stay in (0, 1]); got {settings.step_size}, {settings.regularisation}"
        )
    if settings.episodes_per_step < 1 or settings.gradient_steps < 0 or settings.checkpoint_every < 0:
        fail("--episodes-per-step must be at least 1, --gradient-steps and --checkpoint-every at least 0")
    if not 0 <= settings.eligibility_decay <= 1:
        fail(f"--eligibility-decay must lie in [0, 1], not {settings.eligibility_decay}")
    if settings.tolerance < 0:
        fail(f"--tolerance must be non-negative, not {settings.tolerance}")
    if settings.basis_size < 0 or (settings.basis_size and settings.variant == "naive"):
        fail("--basis-size must be non-negative, and the naive variant keeps every centre (use --basis-size 0)")


def instances(settings: Settings) -> int:
    """Batch episodes run side by side; Algorithm 2 follows one stream."""
    return settings.episodes_per_step if settings.mode == "batch" else 1


def main(settings: Settings) -> None:
    check(settings)
    with rlbench.connect(instances=instances(settings)) as session:
        agent, record = learn(session, settings)
    print(
        f"kernel-reinforce ({settings.variant}, {settings.mode}): {agent.steps} steps, {len(agent.f)} centres, "
        f"server score {record['score']:.4f} on {record['problem']}"
    )
