# Hyperparameters and their sources: uavbls/algos/sac_pp.py.
defaults:
  - sac_pp_schema
  - _self_

name: sac_pp
