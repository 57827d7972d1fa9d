# Root config of `python -m uavbls.train`. Every group starts from a typed schema
# (uavbls/config.py, uavbls/envs/config.py, uavbls/algos/*.py); values live there, documented.
defaults:
  - config_schema
  - env: default
  - algo: sac_pp
  - model: default
  - replay: auto
  - logger: wandb
  - _self_
  - sweep: null  # `sweep=<name>` selects a sweep of conf/sweep/ (docs/sweeps.md)

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${algo.name}_s${seed}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}  # the overrides are in each job's .hydra/overrides.yaml (names would grow too long)
  job:
    chdir: false
