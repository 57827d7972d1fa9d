# Root config of `python -m uavbls.train`. Every group starts from a typed schema
# (uavbls/config/schema.py, uavbls/envs/config.py, uavbls/algos/*.py); values live there, documented.
defaults:
  - config_schema
  - env: default
  - algo: sac_pp
  - model: default
  - replay: auto
  - logger: wandb
  # How much is collected and learned per step: `parallel` (hundreds of batched envs, large
  # batches, few updates per frame) or `per_frame` (8 envs, the papers' schedules); each
  # algorithm's settings live in conf/regime/algo/<regime>_<algo>.yaml (docs/algorithms.md).
  - regime: parallel
  - regime/algo@_global_: ${regime}_${algo}
  - _self_
  - sweep: null  # `sweep=<name>` selects a sweep of conf/sweep/ (docs/sweeps.md)
  # The run folder holds only uavbls's own files (config.yaml, overrides.yaml, ...): uavbls checks
  # that it is new and writable before writing, which Hydra's log file and .hydra/ would pre-empt.
  - override hydra/job_logging: stdout

hydra:
  run:
    # resume=<run_dir> continues in that folder; otherwise a new one per run.
    dir: ${uavbls_run_dir:${resume},outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${algo.name}_s${seed}}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}  # the overrides are in each job's overrides.yaml (names would grow too long)
  output_subdir: null
  job:
    chdir: false
