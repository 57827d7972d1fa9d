# @package _global_
# The reward weights of eq. 11 (α energy, β data, γ fairness) × seeds, one job per combination:
#   python -m uavbls.train sweep=reward_weights hydra/launcher=joblib hydra.launcher.n_jobs=2
# A grid key given on the command line replaces its row below (`env.reward.gamma=1 seed=0,1`).
# Aggregate with `python -m experiments.sweep_pareto multirun/reward_weights/<time>` (docs/sweeps.md).
hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/reward_weights/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${run_name}
  sweeper:
    params:
      env.reward.alpha: 0.5,1.0,2.0
      env.reward.beta: 0.5,1.0,2.0
      env.reward.gamma: 0.0,1.0
      seed: 0,1,2

logger:
  group: reward_weights  # every job of the sweep in one wandb group
run_name: a${env.reward.alpha}_b${env.reward.beta}_g${env.reward.gamma}_s${seed}  # wandb run name, also the job folder
train:
  checkpoint_replay: false  # the buffer checkpoint is ~2 GB per job at the default replay.capacity
threads: 1  # one torch thread per job, so parallel jobs do not oversubscribe the cores
