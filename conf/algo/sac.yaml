# Hyperparameters and their sources: uavbls/algos/sac.py.
defaults:
  - sac_schema
  - _self_

name: sac
