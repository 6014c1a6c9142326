"""`python -m rlbench_agent_guaranteed_performance`: the guaranteed-performance agent (MBIE is
`python -m rlbench_agent_guaranteed_performance.mbie`)."""

from rlbench_agent_guaranteed_performance.guaranteed_performance import main, parse

if __name__ == "__main__":
    main(parse())
