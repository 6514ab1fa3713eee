"""Navigation: probabilistic terrain map, MPPI planner, path metrics (paper Sec. V, VI)."""
