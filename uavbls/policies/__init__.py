"""Non-learning policies: the baselines, the MPC planner on the true simulator, and how any policy is scored."""
