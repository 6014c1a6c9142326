"""Kernel REINFORCE: functional gradient ascent on a Gaussian-RKHS softmax (or logistic) policy,
with KD-tree evaluation within a stated error, sparse projection, and the naive coefficient
gradient the thesis says fails (thesis ch. 4); `reproduce_mountain_car` is the 4.5.1 case study."""
