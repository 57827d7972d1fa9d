# @package _global_
# masac, massively parallel: SAC's parallel settings (conf/regime/algo/parallel_sac.yaml) but one-step
# returns: the fleet's n-step returns (algo.n_step=3, each UAV's rewards summed) are not yet measured
# against them, so the default that the fleet study's records were trained on stays.
train:
  n_envs: 256
  total_frames: 1_048_576  # about 4 minutes on 2 CPU cores
  eval_every_frames: 51_200
  checkpoint_every_frames: 262_144
algo:
  frames_per_batch: 1024
  # Batches of 256 sampled 16 times per collected batch (each transition sampled ≈ 4 times): twice
  # the gradient steps of batches of 1024 × 8 for about the same seconds. On SAC-PP's tuning episodes
  # (experiments/results/recipe_screen.json) it scored above batches of 1024 × 8 on 3 of 4 seeds and
  # above the Tour on all 4; the off-policy learners share it, so none is tuned alone.
  batch_size: 256
  utd_ratio: 0.015625  # 16 updates per 1024 frames
  init_random_frames: 10_240
  n_step: 1  # one-step returns; algo.n_step=3 is SAC's parallel setting (uavbls/algos/masac.py)
  alpha_init: 0.01  # FastSAC starts at 0.001; SAC's 1.0 swamps rewards of order 1 per slot for thousands of updates
model:
  critic_norm: layer
