# Replay buffer (defaults in uavbls/config/schema.py: ReplayConfig).
defaults:
  - replay_schema
  - _self_

kind: auto
