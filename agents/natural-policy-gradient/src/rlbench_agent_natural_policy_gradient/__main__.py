"""`python -m rlbench_agent_natural_policy_gradient`: the natural-policy-gradient agent."""

from rlbench.settings import parse_settings
from rlbench_agent_natural_policy_gradient import natural_policy_gradient as npg

if __name__ == "__main__":
    npg.main(parse_settings(npg.Settings, description=npg.__doc__.splitlines()[0]))
