"""`python -m rlbench_agent_approximate_policy_iteration`: the approximate policy iteration agent."""

from rlbench.settings import parse_settings
from rlbench_agent_approximate_policy_iteration import approximate_policy_iteration as api

if __name__ == "__main__":
    api.main(parse_settings(api.Settings, description=api.__doc__.splitlines()[0]))
