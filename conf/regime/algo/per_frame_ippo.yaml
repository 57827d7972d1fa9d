# @package _global_
# ippo in the per-frame regime: PPO's schema defaults (uavbls/algos/ppo.py).
