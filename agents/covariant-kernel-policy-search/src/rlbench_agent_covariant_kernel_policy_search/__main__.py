"""`python -m rlbench_agent_covariant_kernel_policy_search`: the covariant kernel policy search agent."""

from rlbench.settings import parse_settings
from rlbench_agent_covariant_kernel_policy_search import covariant_kernel_policy_search as covariant

if __name__ == "__main__":
    covariant.main(parse_settings(covariant.Settings, description=covariant.__doc__.splitlines()[0]))
