# Hyperparameters and their sources: uavbls/algos/tqc.py.
defaults:
  - tqc_schema
  - _self_

name: tqc
