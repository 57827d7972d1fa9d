# Hyperparameters and their sources: uavbls/algos/mappo.py (PPO's, uavbls/algos/ppo.py).
defaults:
  - ippo_schema
  - _self_

name: ippo
