# `python -m experiments.paper_fig2 profile=converged|held_out|readme|quick|full|tiny`: the paper's Fig. 2 regenerated.
# Every field is documented in its schema, uavbls/study/config.py: Fig2Config; a profile
# (conf/fig2/profile/) sets the budget, and any field can be overridden on the command line.
defaults:
  - fig2_schema
  - _self_
  - profile: quick

# Where the study lives in a clone: its command, its records (committed as they land) and the
# planner's decision timings (python -m experiments.bench_decision). Relative to the folder the
# study is started in.
command: python -m experiments.paper_fig2
store_dir: experiments/results/store/${name}
decision_bench: experiments/results/bench_decision.json

# The learning policies of Fig. 2 and the two ablations of SAC-PP (docs/usage.md), each defined by
# its uavbls.train overrides. `algorithms` picks the ones trained, in the order of the figures.
variants:
  sac_pp: {label: SAC-PP, overrides: [algo=sac_pp]}
  sac_per: {label: SAC+PER, overrides: [algo=sac, replay=prioritized]}
  sac_performer: {label: SAC+Performer, overrides: [algo=sac, model.actor=performer]}
  sac: {label: SAC, overrides: [algo=sac]}
  tqc: {label: TQC, overrides: [algo=tqc]}
  td3: {label: TD3, overrides: [algo=td3]}
  ppo: {label: PPO, overrides: [algo=ppo]}
  # [PLANNER]'s exploration variant, not in the paper (uavbls/training/warmup.py): SAC-PP whose warm-up
  # flies one noisy Tour episode on every env (256 envs × 200 slots = 51 200 frames) where SAC-PP's
  # flies 10 240 frames of random actions. Train it with algorithms=[sac_pp_tour].
  sac_pp_tour: {label: SAC-PP + Tour warm-up, overrides: [algo=sac_pp, algo.warmup_policy=tour, algo.init_random_frames=51_200]}
  # [PLANNER]'s PPO diagnostic, not in the paper: our PPO with Stable-Baselines3's update schedule
  # (8 envs × 2048-slot rollouts = 16 384 frames, 10 epochs of minibatches of 64: 2560 gradient
  # steps per rollout, 160 times the parallel regime's per frame), and nothing else changed. Beside
  # SB3's PPO under the same rules it says whether SB3's lead is its schedule or the rest of it.
  ppo_sb3_schedule: {label: PPO at SB3's schedule, overrides: [algo=ppo, train.n_envs=8, algo.frames_per_batch=16_384, algo.minibatch_size=64, algo.epochs=10]}
algorithms: [sac_pp, sac_per, sac_performer, sac, tqc, td3, ppo]

# Non-learning policies (uavbls/policies/baselines.py), evaluated on the same env, episode seed and episodes.
# Greedy uses the issue's "just cover the farthest sensor with data" power; Greedy (P_max) shows
# what that power rule costs in data.
baselines:
  random: {label: Random, name: random, seeded: true}
  hover: {label: Hover, name: hover}
  sweep: {label: Sweep, name: sweep}
  greedy: {label: Greedy, name: greedy}
  greedy_full: {label: Greedy (P_max), name: greedy, kwargs: {power: full}}
  tour: {label: Tour, name: tour}
  # The model-predictive planner on the true simulator at its documented defaults (uavbls/policies/planner.py,
  # docs/algorithms.md): the reference the learners are measured against ("of planner").
  mpc: {label: MPC planner, name: mpc}

# Learners trained outside this project's code, shown (kind "external") beside ours wherever the
# store holds their records for the study, on the same env and held-out episodes; never trained here.
external:
  sb3_ppo: {label: SB3 PPO}  # trained by python -m experiments.sb3_reference; held to uavbls.study.external's rules

hydra:
  run:
    dir: ${out_dir}
  job:
    chdir: false
