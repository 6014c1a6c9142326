"""Crude Monte-Carlo search: rollouts estimate the value of each stationary deterministic
memoryless policy, and a Hoeffding race with common random numbers drops the losers (thesis
11.1.1); `search_table` measures the README's tables."""
