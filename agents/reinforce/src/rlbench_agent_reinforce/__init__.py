"""REINFORCE: Algorithm 1's likelihood-ratio gradient with eligibility traces and a baseline under
the reset model, and GPOMDP along one life under the trace model, for a softmax policy linear in
features of the observation (thesis ch. 3); `reinforce_scores` measures the README's table."""
