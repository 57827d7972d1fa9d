# @package _global_
# mappo in the per-frame regime: PPO's schema defaults (uavbls/algos/ppo.py).
