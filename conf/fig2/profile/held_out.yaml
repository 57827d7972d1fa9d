# @package _global_
# The held-out scenario of [PLANNER] (docs/algorithms.md, "How far is a learner from a planner"):
# the converged profile's learners, budgets and plateau stop on a scenario that no setting of this
# project was tuned on: 40 sensors in the paper's area, twice the paper's density. The MPC planner
# at its defaults and the other baselines score the same 32 held-out episodes. Its own store folder.
defaults:
  - converged
  - _self_

name: held_out-n40-${observation}
observation: rich
seeds: [0, 1, 2]
algorithms: [sac_pp, ppo, sac, td3, sac_per, sac_performer, tqc]
train_overrides:
  - env.n_sensors=40
  - regime=parallel
  - eval.episodes=16
  - train.checkpoint_every_frames=524_288
  - train.plots=false
