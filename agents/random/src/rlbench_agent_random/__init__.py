"""The random agent: uniformly random actions under every access model. It learns nothing and
comes from no section of the thesis; it is the floor each leaderboard track normalises its
scores against (`random_score`)."""
