# Network widths and the Performer (defaults in uavbls/config/schema.py: ModelConfig).
defaults:
  - model_schema
  - _self_
