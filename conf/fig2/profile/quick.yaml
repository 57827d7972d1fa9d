# @package _global_
# The paper's scenario (20 sensors, 200 slots), all 7 learning policies × 3 seeds, in about half an
# hour on 2 CPU cores with threads=1, runs one at a time.
# Budget: 6144 frames per run = 3 PPO rollouts of 2048 = 96 off-policy batches of 64. The first 2048
# are the random warm-up, which leaves 2048 gradient updates at the default utd_ratio of 0.5, or
# about 4 training episodes of the 8 parallel envs. Measured on the shared 2-core machine (load 2–4),
# wall time per run including startup, final evaluation and the evaluate CLI: SAC ≈ 55 s, TD3 ≈ 50 s,
# PPO ≈ 27 s, SAC-PP ≈ 80 s (8192 frames took 119 s), TQC ≈ 265 s (≈ 8 updates/s). That is
# ≈ 620 s per seed, ≈ 31 min for 3 seeds. Far too little to converge: the quick figures show the
# pipeline and the early learning phase, not the paper's converged ranking (use profile=full).
name: paper_fig2-quick
seeds: [0, 1, 2]
total_frames: 6144
eval_episodes: 16
