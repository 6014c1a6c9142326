"""Value iteration: finite-horizon backward induction on the explicit tables of a fully observed
MDP, the exact reference the thesis's approximate methods are measured against; it needs the
explicit access model (thesis 2.1.1)."""
