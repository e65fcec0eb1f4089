"""`snhi eval-policy`: evaluate the RL collision-avoidance policy against ORCA and stop-and-go baselines."""
