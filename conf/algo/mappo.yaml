# Hyperparameters and their sources: uavbls/algos/mappo.py (PPO's, uavbls/algos/ppo.py).
defaults:
  - mappo_schema
  - _self_

name: mappo
