"""The whole repository's tests (tests/, leaderboard/, each agent's tests/) share the fixtures of
`rlbench_server.testing` and one hypothesis profile."""

import os

from hypothesis import settings

pytest_plugins = ["rlbench_server.testing"]

# CI replays the same examples every run, so a red build always means a change broke something;
# locally, hypothesis explores new examples each time.
settings.register_profile("ci", derandomize=True, database=None)
if os.environ.get("CI"):
    settings.load_profile("ci")
