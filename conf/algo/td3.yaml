# Hyperparameters and their sources: uavbls/algos/td3.py.
defaults:
  - td3_schema
  - _self_

name: td3
