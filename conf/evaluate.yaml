# `python -m uavbls.evaluate run_dir=...` (schema: uavbls/evaluate.py: EvaluateConfig).
defaults:
  - evaluate_schema
  - _self_

hydra:
  run:
    dir: ${run_dir}/evaluation
  output_subdir: null
  job:
    chdir: false
