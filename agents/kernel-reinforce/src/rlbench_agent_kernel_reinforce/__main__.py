"""`python -m rlbench_agent_kernel_reinforce`: the kernel REINFORCE agent."""

from rlbench.settings import parse_settings
from rlbench_agent_kernel_reinforce import kernel_reinforce
from rlbench_agent_shared.kernel_reinforce import Settings

if __name__ == "__main__":
    kernel_reinforce.main(parse_settings(Settings, description=kernel_reinforce.__doc__.splitlines()[0]))
