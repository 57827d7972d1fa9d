# @package _global_
# The paper's comparison at a budget meant for a GPU or a cluster node: 7 learning policies × 5 seeds.
# The paper reports no budget. 2·10⁵ frames = 1000 training episodes of 200 slots (125 per env), the
# usual order of the episode axis in DRL UAV-trajectory papers, ≈ 10⁵ gradient updates at the
# default utd_ratio of 0.5. On one CPU thread that is ≈ 1 h per SAC-PP run and ≈ 3.5 h per TQC run
# (≈ 30 and ≈ 8 updates/s measured), so run it with a GPU (device=auto).
name: paper_fig2-full
seeds: [0, 1, 2, 3, 4]
total_frames: 200000
device: auto
eval_episodes: 32
# The budget above is counted in per-frame batches (the default observation is the paper's state).
train_overrides: [regime=per_frame]
