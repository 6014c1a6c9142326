"""`python -m rlbench_agent_psdp`: the PSDP agent."""

from rlbench_agent_psdp.psdp import main, parse

if __name__ == "__main__":
    main(parse())
