# @package _global_
# ippo, massively parallel: PPO's parallel settings (conf/regime/algo/parallel_ppo.yaml), so the fleet
# learners start from the single-UAV learner's evidence: 512 envs × 64-slot rollouts, 8 minibatches
# of 4096, 4 epochs.
train:
  n_envs: 512
  total_frames: 4_194_304
  eval_every_frames: 131_072
  checkpoint_every_frames: 1_048_576
algo:
  frames_per_batch: 32_768
  minibatch_size: 4096
  epochs: 4
