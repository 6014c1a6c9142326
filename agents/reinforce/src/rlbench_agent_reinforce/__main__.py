"""`python -m rlbench_agent_reinforce`: the REINFORCE agent."""

from rlbench.settings import parse_settings
from rlbench_agent_reinforce import reinforce

if __name__ == "__main__":
    reinforce.main(parse_settings(reinforce.Settings, description=reinforce.__doc__.splitlines()[0]))
