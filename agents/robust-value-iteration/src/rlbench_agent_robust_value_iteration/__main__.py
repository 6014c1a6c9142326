"""`python -m rlbench_agent_robust_value_iteration`: the robust value iteration agent."""

from rlbench_agent_robust_value_iteration.robust_value_iteration import main, parse

if __name__ == "__main__":
    main(parse())
