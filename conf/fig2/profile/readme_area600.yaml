# @package _global_
# The README's main command on a larger area ([RECIPE]: "and on a larger area"): profile=readme's
# 5 seeds, budget, episodes and references over 600 m × 600 m instead of 400 m × 400 m, the 20
# sensors' fixed layout drawn over the larger area from the same layout seed. Nothing was tuned on it.
defaults:
  - readme
  - _self_

name: readme-area600
train_overrides:
  - train.plots=false
  - env.area.size_x_m=600
  - env.area.size_y_m=600
