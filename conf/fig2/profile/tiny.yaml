# @package _global_
# A smoke test of the whole pipeline in about a minute on one CPU core (tests/test_paper_fig2.py):
# 2 algorithms × 2 seeds × 256 frames of a 4-sensor, 20-slot env with small networks
# (the TINY settings of tests/conftest.py). Its numbers mean nothing.
name: paper_fig2-tiny
store_dir: ${out_dir}/store
allow_dirty: true  # a smoke test runs from whatever tree it tests
algorithms: [sac_pp, sac]
seeds: [0, 1]
total_frames: 256
logger: none
eval_episodes: 4
curve_points: 10
n_boot: 300
# The converged profile's machinery: the plateau stop (any change is below 1e9, so a run stops at
# its 2nd evaluation), the held-out evaluation curve, and a store of its own beside its outputs.
plateau_window: 1
plateau_tolerance: 1e9
curve_key: eval/episode_reward
curve_axis: frames
train_overrides:
  - regime=per_frame  # the budgets below are counted in per-frame batches
  - env.n_sensors=4
  - env.horizon_slots=20
  - train.n_envs=4
  - train.eval_every_frames=128
  - train.checkpoint_every_frames=128
  - train.plots=false
  - eval.episodes=2
  - model.actor_hidden=[32,32]
  - model.critic_hidden=[32,32]
  - model.d_model=16
  - model.n_features=8
  - replay.capacity=10000
algo_overrides:
  sac_pp: [algo.frames_per_batch=32, algo.batch_size=32, algo.init_random_frames=64]
  sac: [algo.frames_per_batch=32, algo.batch_size=32, algo.init_random_frames=64]
  tqc: [algo.frames_per_batch=32, algo.batch_size=32, algo.init_random_frames=64]
  td3: [algo.frames_per_batch=32, algo.batch_size=32, algo.init_random_frames=64]
  ppo: [algo.frames_per_batch=64, algo.minibatch_size=32, algo.epochs=2]
