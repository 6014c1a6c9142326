"""`python -m rlbench_agent_monte_carlo_search`: the Monte-Carlo search agent."""

from rlbench.settings import parse_settings
from rlbench_agent_monte_carlo_search import monte_carlo_search

if __name__ == "__main__":
    monte_carlo_search.main(
        parse_settings(monte_carlo_search.Settings, description=monte_carlo_search.__doc__.splitlines()[0])
    )
