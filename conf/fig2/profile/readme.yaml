# @package _global_
# The README's main command (`python -m uavbls.train`: SAC-PP, the default regime, scenario,
# rich state and 409 600 frames) on 5 seeds, scored with the baselines and the planner on the
# README's 8 held-out episodes (seed 1 000 003, those of its seed-0 run): the spread over seeds of
# the README's headline. One torch thread per run, as every study.
name: readme-default
algorithms: [sac_pp]
seeds: [0, 1, 2, 3, 4]
observation: rich
total_frames: 409_600
eval_episodes: 8
eval_seed: 1_000_003
curve_key: eval/episode_reward
curve_axis: frames
curve_points: 20
train_overrides:
  - train.plots=false
