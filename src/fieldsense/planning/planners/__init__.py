"""Mobile planners: one protocol (``base``), the fixed grid and the greedy information planners."""
