# @package _global_
# The paper's scenario (20 sensors, 200 slots), all 7 learning policies × 3 seeds.
# Budget: 6144 frames per run = 3 PPO rollouts of 2048 = 96 off-policy batches of 64. The first 2048
# are the random warm-up, which leaves 2048 gradient updates at the default utd_ratio of 0.5, or
# about 4 training episodes of the 8 parallel envs. Measured on the project's 2-core machine, two
# runs at a time with threads=1 (docs/results.md): 904 s end to end; train loops per run SAC ≈ 31 s,
# TD3 ≈ 21 s, PPO ≈ 9 s, SAC-PP ≈ 66 s, TQC ≈ 242 s. Far too little to converge: the quick figures
# show the pipeline and the early learning phase, not the paper's converged ranking (profile=full).
name: paper_fig2-quick
seeds: [0, 1, 2]
total_frames: 6144
eval_episodes: 16
# The budget above is counted in per-frame batches (the default observation is the paper's state).
train_overrides: [regime=per_frame]
