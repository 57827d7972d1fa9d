# @package _global_
# The README's main command on the held-out scenario of 40 sensors ([RECIPE]: "the default run
# beats the Tour on the N = 40 scenario"): profile=readme's 5 seeds, budget, episodes and
# references, with every run and reference on 40 sensors (the layout drawn from the same
# layout seed). Nothing was tuned on it.
defaults:
  - readme
  - _self_

name: readme-n40
train_overrides:
  - train.plots=false
  - env.n_sensors=40
