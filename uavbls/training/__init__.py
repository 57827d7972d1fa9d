"""Training: the loop and its hooks, the builders of env and agent, checkpoints, loggers and the warm-up."""
