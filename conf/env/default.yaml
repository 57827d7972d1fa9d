# The scenario of shared/reference/parameters.md (defaults in uavbls/envs/config.py).
defaults:
  - env_schema
  - _self_
