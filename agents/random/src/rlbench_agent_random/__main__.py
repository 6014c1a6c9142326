"""`python -m rlbench_agent_random`: the random agent."""

from rlbench_agent_random.random_agent import Settings, main

if __name__ == "__main__":
    main(Settings())
