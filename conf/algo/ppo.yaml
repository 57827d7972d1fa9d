# Hyperparameters and their sources: uavbls/algos/ppo.py.
defaults:
  - ppo_schema
  - _self_

name: ppo
