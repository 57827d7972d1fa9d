# @package _global_
# Tune SAC-PP's learning rates and PER α on the final evaluation objective (`eval/episode_reward`,
# which uavbls.train.main returns) with Hydra's Optuna sweeper (`pip install -e ".[optuna]"`):
#   python -m uavbls.train sweep=optuna_sac_pp hydra/launcher=joblib hydra.launcher.n_jobs=2
# Each trial is one seed; the best parameters land in <sweep dir>/optimization_results.yaml.
defaults:
  - override /algo: sac_pp
  - override /replay: prioritized
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe

hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/optuna_sac_pp/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  sweeper:
    direction: maximize
    study_name: optuna_sac_pp
    n_trials: 20
    n_jobs: 2  # trials handed to the launcher at once (each batch is sampled before it runs)
    sampler:
      seed: 0
    params:
      algo.lr_actor: tag(log, interval(1e-5, 1e-3))
      algo.lr_critic: tag(log, interval(1e-5, 1e-3))
      replay.alpha: interval(0.0, 1.0)

logger:
  group: optuna_sac_pp
run_name: trial${hydra:job.num}
train:
  checkpoint_replay: false  # the buffer checkpoint is ~2 GB per job at the default replay.capacity
threads: 1
