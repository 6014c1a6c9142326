"""Covariant kernel policy search (thesis 5.5.2, Algorithm 4): a kernel least-squares fit of the
Monte-Carlo Q in the policy's own norm, then the exponential-family step pi ∝ exp(f + eps g) on
kernel REINFORCE's RKHS policy; `reproduce_portfolio` is the 4.5.2 case study and
`reproduce_two_state` its table on the two-state MDP."""
