# @package _global_
# masac in the per-frame regime: SAC's schema defaults (uavbls/algos/sac.py).
