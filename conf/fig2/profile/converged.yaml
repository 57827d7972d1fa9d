# @package _global_
# The paper's comparison among trained policies (docs/results.md): all 7 learning policies × 5 seeds
# in the massively parallel regime that FAST-LEARN settled for each learner (conf/regime/), each run
# trained until its held-out evaluation reward has flattened or its frame cap is reached, then
# evaluated with the non-learning policies on the same 32 held-out episodes. Every budget counts
# frames, never seconds: the same run gives the same numbers on any machine and under any load.
#
# Plateau criterion (uavbls.training.plateau.plateau_reached, every run's own evaluations on its 16 held-out
# episodes, taken every algo_overrides' eval_every_frames): the mean of the last 5 evaluations exceeds
# the mean of the 5 before them by less than 10 reward units (3 % of the Tour–random gap of ≈ 330),
# and the last 5 lie within a standard deviation of 10 (a curve that swings is not flat on average).
# A fall stops a run too; it is evaluated as it is and plateaus.png shows its curve.
#
# Runs go through the results store (experiments/results/store/<name>/): a finished run is reused on
# any machine while its config and its learner's golden fingerprint match, so the study can be
# stopped, committed and continued elsewhere. `launcher=slurm_cluster` spreads it over a cluster.
#
# `observation=paper` (the default) is the paper's state; `observation=rich` the Markov one that
# FAST-LEARN found learners need (a second study, in its own store folder).
name: paper_fig2-converged-${observation}
seeds: [0, 1, 2, 3, 4]
# Frame caps. Off-policy learners: 3000 collected batches of 1024 (24 000 updates); SAC-PP was still
# rising at 1.6·10⁶ frames in experiments/results/curves_sac_pp_long.json. PPO: 1536 rollouts of
# 32 768 (49 152 updates: 32 per rollout, 8 minibatches × 4 epochs); it flattened near 2.3·10⁷ frames in curves_ppo_long.json.
total_frames: 3_072_000
frame_caps:
  ppo: 50_331_648
  ppo_sb3_schedule: 50_331_648  # PPO's, as it is PPO
plateau_window: 5
plateau_tolerance: 10.0
curve_key: eval/episode_reward
curve_axis: frames
eval_episodes: 32
curve_points: 60
train_overrides:
  - regime=parallel
  - eval.episodes=16
  - train.checkpoint_every_frames=524_288  # resumable: a run killed mid-way continues from here, bit for bit
  - train.plots=false
# Evaluation cadence in frames: 50 collected batches (400 updates) for the off-policy learners, 8
# rollouts (256 updates) for PPO.
# The off-policy learners at the recipe these studies were measured with, batches of 1024 sampled
# 8 times per collected batch (the parallel regime's before experiments/results/recipe_screen.json):
# their records keep their keys. [FIG2-BUDGET] trains them again on today's defaults.
algo_overrides:
  sac_pp: [train.eval_every_frames=51_200, algo.batch_size=1024, algo.utd_ratio=0.0078125]
  sac: [train.eval_every_frames=51_200, algo.batch_size=1024, algo.utd_ratio=0.0078125]
  td3: [train.eval_every_frames=51_200, algo.batch_size=1024, algo.utd_ratio=0.0078125]
  tqc: [train.eval_every_frames=51_200, algo.batch_size=1024, algo.utd_ratio=0.0078125]
  ppo: [train.eval_every_frames=262_144]
