"""The sample budget of one session (SPEC.md 9): what each call costs, checked before it draws."""

from __future__ import annotations

from rlbench.protocol.errors import BudgetExhausted


class Budget:
    """Samples used and held, per kind of call; `charge` refuses a call before anything is spent."""

    def __init__(self, total: int):
        self.total = total
        self.used = 0
        self.reserved = 0
        """Samples set aside for the checkpoint running now: its episodes' most starts and steps."""
        self.counts = {"start": 0, "sample": 0, "reset": 0, "step": 0, "checkpoint": 0}
        self.refusals = 0

    def charge(self, kind: str, count: int) -> None:
        """BudgetExhausted unless `count` more samples fit (nothing is spent yet)."""
        if self.used + self.reserved + count > self.total:
            self.refusals += 1
            held = f", {self.reserved} held for the running checkpoint" if self.reserved else ""
            raise BudgetExhausted(
                f"{kind} of {count} would exceed the budget: {self.used} of {self.total} samples used{held}"
            )

    def spend(self, kind: str, count: int) -> None:
        self.counts[kind] += count
        self.used += count
