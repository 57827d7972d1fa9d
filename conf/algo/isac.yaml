# Hyperparameters and their sources: uavbls/algos/masac.py (SAC's, uavbls/algos/sac.py).
defaults:
  - isac_schema
  - _self_

name: isac
