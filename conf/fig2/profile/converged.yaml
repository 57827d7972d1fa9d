# @package _global_
# The paper's comparison among trained policies (docs/results.md): all 7 learning policies × 5 seeds
# in the massively parallel regime that FAST-LEARN settled for each learner (conf/regime/), each run
# trained until its held-out evaluation reward has flattened or its time budget is spent, then
# evaluated with the non-learning policies on the same 32 held-out episodes.
#
# Plateau criterion (uavbls.stats.plateau_reached, every run's own evaluations on its 16 held-out
# episodes, about every 10–20 s of training): the mean of the last 5 evaluations exceeds the mean
# of the 5 before them by less than 10 reward units (3 % of the Tour–random gap of ≈ 330): more
# training no longer raises it, and the last 5 lie within a standard deviation of 10 (a curve that
# swings is not flat on average). A fall stops a run too; it is evaluated as it is and plateaus.png
# shows its curve.
# Budget: at most 180 s of training per run (evaluations excluded), two runs at a time with one
# thread each: ≤ 60 minutes per observation mode on the project's 2-core CPU. A run that reaches
# the budget first is reported as such (results.md, plateaus.png), not as converged.
#
# `observation=paper` (the default) is the paper's state; `observation=rich` the Markov one that
# FAST-LEARN found learners need (a second figure, in its own folder).
name: paper_fig2-converged-${observation}
seeds: [0, 1, 2, 3, 4]
total_frames: 1_000_000_000  # never reached: the plateau or max_wall_s ends each run, as in bench_quality
max_wall_s: 180
plateau_window: 5
plateau_tolerance: 10.0
curve_key: eval/episode_reward
curve_axis: train_s
eval_episodes: 32
curve_points: 60
train_overrides:
  - regime=parallel
  - eval.episodes=16
  - train.checkpoint_every_frames=1_000_000_000  # the final checkpoint only: runs are short
  - train.checkpoint_replay=false  # an interrupted run trains again from the start (paper_fig2.train)
  - train.plots=false
# An evaluation every ≈ 7–15 s of training, so that the 2 × 5 evaluations of the criterion fit the
# budget well before its end: SAC ≈ 8 s, SAC-PP and SAC+Performer ≈ 14 s, TD3 ≈ 7 s, TQC ≈ 10 s
# (0.26 s per update), PPO ≈ 7 s (4 rollouts).
algo_overrides:
  sac_pp: [train.eval_every_frames=20_480]
  sac: [train.eval_every_frames=20_480]
  td3: [train.eval_every_frames=20_480]
  tqc: [train.eval_every_frames=5_120]
  ppo: [train.eval_every_frames=131_072]
