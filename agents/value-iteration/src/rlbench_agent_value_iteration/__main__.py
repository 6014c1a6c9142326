"""`python -m rlbench_agent_value_iteration`: the value-iteration agent."""

from rlbench_agent_value_iteration.value_iteration import Settings, main

if __name__ == "__main__":
    main(Settings())
