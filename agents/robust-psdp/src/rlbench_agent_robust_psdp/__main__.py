"""`python -m rlbench_agent_robust_psdp`: the robust Monte-Carlo PSDP agent."""

from rlbench.settings import parse_settings
from rlbench_agent_robust_psdp import robust_psdp

if __name__ == "__main__":
    robust_psdp.main(parse_settings(robust_psdp.Settings, description=robust_psdp.__doc__.splitlines()[0]))
