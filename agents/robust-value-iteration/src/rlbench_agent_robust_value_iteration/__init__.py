"""Robust value iteration (thesis Algorithm 13): dynamic programming against a disturber who picks
each transition row from its uncertainty set (interval, KL and H-infinity sets, or the minimax
simplex), finite-horizon or to the discounted fixed point (thesis ch. 9); `path_planning`,
`mountain_car_pomdp` and `cost_of_robustness` are the case studies of 9.5.1, 9.5.2 and 9.4."""
