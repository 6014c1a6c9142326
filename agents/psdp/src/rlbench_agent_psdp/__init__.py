"""PSDP: Policy Search by Dynamic Programming on the explicit tables of a POMDP, exact (update 7.9)
and Iterated (Algorithm 12), over non-stationary deterministic memoryless policies (thesis ch. 7);
`maze_table` reproduces the maze table of 7.7.1."""
