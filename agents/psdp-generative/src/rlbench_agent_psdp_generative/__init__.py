"""PSDP on the generative model: Monte-Carlo rollouts estimate Q_t, and a classifier (Algorithm 10)
or an action-value regression (7.5.2.3) picks each step's policy, Iterated by Monte-Carlo
(Algorithm 12; thesis ch. 7); `score_vs_samples` measures the score against the samples used."""
