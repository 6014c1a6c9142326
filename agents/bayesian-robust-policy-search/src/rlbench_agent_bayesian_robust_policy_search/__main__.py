"""`python -m rlbench_agent_bayesian_robust_policy_search`: the Bayesian robust policy search agent."""

from rlbench_agent_bayesian_robust_policy_search.bayesian_robust_policy_search import main

if __name__ == "__main__":
    main()
