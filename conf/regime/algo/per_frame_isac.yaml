# @package _global_
# isac in the per-frame regime: SAC's schema defaults (uavbls/algos/sac.py).
