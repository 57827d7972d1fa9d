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

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${algo.name}_s${seed}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    chdir: false
