"""The localizer: Monte Carlo localisation on the static map, from wheel odometry and the lasers."""
