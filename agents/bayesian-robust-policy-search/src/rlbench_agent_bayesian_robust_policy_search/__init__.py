"""Bayesian robust policy search (thesis ch. 10): a neural-net controller tuned by Nelder-Mead with
restarts on PEGASUS scenarios drawn from a model prior, for the Bayesian expected or the
alpha-robust performance; `helicopter_case_study` is the near-hover case study of 10.5."""
