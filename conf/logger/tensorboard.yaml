# metrics.jsonl is always written; this adds TensorBoard event files under <run_dir>/tensorboard (pip install -e ".[tensorboard]") (uavbls/config/schema.py: LoggerConfig).
defaults:
  - logger_schema
  - _self_

backend: tensorboard
