"""Guaranteed-performance model-based RL (thesis 9.4.2): sample every (s, a), surround each row of
the empirical model with a method-of-types KL ball, and plan robustly for a lower bound that holds
with probability 1 - delta; `mbie` is MBIE's optimism in the same sets (9.6.1), and
`bound_vs_samples` the README's tables."""
