"""Derivative Propagation (thesis ch. 6): loopy belief propagation on the unrolled DBN of a
factored MDP and its derivative, for gradient ascent on a log-linear multi-agent policy (SysAdmin);
`reproduce_learning`, `reproduce_scaling` and `reproduce_accuracy` draw Figs. 6.3 and 6.4."""
