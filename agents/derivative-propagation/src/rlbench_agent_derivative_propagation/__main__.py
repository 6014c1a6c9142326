"""`python -m rlbench_agent_derivative_propagation`: the Derivative Propagation agent."""

from rlbench.settings import parse_settings
from rlbench_agent_derivative_propagation import derivative_propagation as dp

if __name__ == "__main__":
    dp.main(parse_settings(dp.Settings, description=dp.__doc__.splitlines()[0]))
