# @package _global_
# The paper's comparison at an equal budget ([FIG2-BUDGET], docs/results.md): all 7 learning
# policies × 5 seeds on today's defaults (the parallel regime, conf/regime/), every off-policy run
# trained to the same 1 536 000 frames and PPO to 13 107 200, with held-out evaluations at fixed
# frame intervals (20 per run), then evaluated with the non-learning policies on the same 32
# held-out episodes. No run stops itself: the plateau rule stays an option for exploration
# (profile=converged), not this study's stopping rule. Budgets count frames, never seconds.
#
# The budgets, from the curves so far: in the plateau-stopped studies the off-policy runs stopped
# between 512 000 and 2 611 200 frames, most by 1.5 million; 1 536 000 (1 500 collected batches,
# 24 000 gradient updates at 16 per batch) is past most of those stops at about 20 minutes of one
# core for SAC-PP. PPO learns far less per frame (its runs stopped between 3.9 and 10.2 million
# frames) and a frame costs it about a tenth of an off-policy one, so its budget is stated in
# frames of its own: 13 107 200 (400 rollouts of 32 768, 12 800 updates), about the same seconds.
# Whether the budgets are enough is the convergence test's verdict, computed from the records.
#
# `observation=paper` (the default) is the paper's state; `observation=rich` the Markov one.
name: paper_fig2-equal-${observation}
seeds: [0, 1, 2, 3, 4]
total_frames: 1_536_000
frame_caps:
  ppo: 13_107_200
  ppo_sb3_schedule: 13_107_200
plateau_window: null
# Every learner's seed s before any learner's next seed: a study stopped part-way holds every learner.
run_order: seed
curve_key: eval/episode_reward
curve_axis: frames
eval_episodes: 32
curve_points: 20
train_overrides:
  - regime=parallel
  - eval.episodes=16
  - train.checkpoint_every_frames=524_288  # resumable: a run killed mid-way continues from here, bit for bit
  - train.plots=false
# Evaluation cadence: 20 evaluations per run, every 75 collected batches (1 200 updates) off-policy
# and every 20 rollouts (640 updates) for PPO.
algo_overrides:
  sac_pp: [train.eval_every_frames=76_800]
  sac: [train.eval_every_frames=76_800]
  td3: [train.eval_every_frames=76_800]
  tqc: [train.eval_every_frames=76_800]
  ppo: [train.eval_every_frames=655_360]
# A second reference beside the planner at its defaults ("of planner" divides by those): the
# strongest planner setting the project can afford on the 32 episodes: a horizon of 30, 128 candidates
# and 3 refinements where the defaults take 20, 64 and 2 (experiments/results/tune_mpc.json showed the
# planner rising with each), so that the ceiling it stands for is shown.
baselines:
  mpc_strong: {label: MPC planner (strong), name: mpc, kwargs: {horizon: 30, samples: 128, iterations: 3}}
