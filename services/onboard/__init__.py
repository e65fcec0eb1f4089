"""The onboard navigator: costmap layers, RRT + A* planning, controllers and a safety supervisor."""
