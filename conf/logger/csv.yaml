# metrics.jsonl is always written; this adds the csv backend (uavbls/config/schema.py: LoggerConfig).
defaults:
  - logger_schema
  - _self_

backend: csv
