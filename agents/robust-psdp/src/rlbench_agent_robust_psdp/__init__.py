"""Robust Monte-Carlo PSDP (thesis 10.4.1): PSDP over models drawn from a Dirichlet posterior of
the sampled counts, so that the policy maximises the posterior-expected return (the Bayesian
criterion of 10.3.2); `posterior_study` compares it with certainty equivalence on few samples."""
