# @package _global_
# The held-out scenario (40 sensors in the paper's area, profile=held_out) on [FIG2-BUDGET]'s rule:
# every learner trained to the equal budget of profile=equal (off-policy 1 536 000 frames, PPO
# 13 107 200), no plateau stop, evaluated at fixed frame intervals, with the baselines and both
# planners on the same 32 held-out episodes. Its own store folder. Run after Fig. 2 at the budget.
defaults:
  - equal
  - _self_

name: held_out-n40-equal-${observation}
observation: rich
seeds: [0, 1, 2]
train_overrides:
  - env.n_sensors=40
  - regime=parallel
  - eval.episodes=16
  - train.checkpoint_every_frames=524_288
  - train.plots=false
