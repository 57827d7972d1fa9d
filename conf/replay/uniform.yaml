# Replay buffer (defaults in uavbls/config.py: ReplayConfig).
defaults:
  - replay_schema
  - _self_

kind: uniform
