"""The code that two or more rlbench agents use, kept once.

A module belongs here when at least two agents (their algorithms or their studies) import it;
code only one agent uses stays in that agent's package. It depends on the client `rlbench` and
third-party libraries alone: never on an agent, the server or the problems. There is no
agent.toml, so the leaderboard runs nothing from here; inside a cell the agents import it from
the installed, read-only copy (README.md).
"""

from pathlib import Path

SLIPPERY_CHAIN = Path(__file__).with_name("slippery-chain.pomdp")
"""A small stochastic MDP in Cassandra's format (3 states, 2 actions, fully observed), written for
guaranteed-performance's study and used by robust-psdp's too: serve it as `file:` + this path."""
