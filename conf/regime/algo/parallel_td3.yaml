# @package _global_
# td3, massively parallel (docs/algorithms.md, "Training regimes"): 256 envs, 1024 frames per batch
# (4 slots per env), batches of 256 sampled 16 times per collected batch (each transition is
# sampled ≈ 4 times; batches of 1024 × 8, the low end of FastSAC and PQL, until 9151d82), 3-step returns, a 10-batch random
# warm-up, and LayerNorm critics (as FastSAC/FastTD3): without them SAC rose to +192 and fell back to
# +41 within 240 s; with them it ended at +153 and SAC-PP at +179 against +154 (docs/algorithms.md).
train:
  n_envs: 256
  total_frames: 1_048_576  # about 3 minutes on 2 CPU cores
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
  n_step: 3
model:
  critic_norm: layer
