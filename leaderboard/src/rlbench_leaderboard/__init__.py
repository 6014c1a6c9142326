"""The rlbench leaderboard: every agent on every track it enters, over seeds, sandboxed.

`manifest` reads agents' `agent.toml` and the track files, `engine` runs and records the
(agent, track, seed) cells, `statistics` and `report` turn the rows into tables and a static
page, `check_page` renders that page in headless Chromium, and `cli` is `rlbench leaderboard`.
"""
