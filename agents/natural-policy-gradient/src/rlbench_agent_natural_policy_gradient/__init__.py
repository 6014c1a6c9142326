"""The natural (covariant) policy gradient: steepest ascent G^-1 grad J in the Fisher metric of
the distribution over paths, exact from the explicit tables or sampled under the reset model
(thesis ch. 5, Algorithm 3); `tetris_gradient` is Kakade's Tetris player, and `reproduce_two_state`,
`reproduce_tetris` and `npg_scores` are the case studies and score tables."""
