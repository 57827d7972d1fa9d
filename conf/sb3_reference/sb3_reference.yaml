# `python -m experiments.sb3_reference "study=['profile=converged','observation=rich']" [seeds=[0,1,2]] [work_dir=DIR]`:
# Stable-Baselines3's PPO at its defaults under a Fig. 2 study's own rules, into that study's store
# (docs/algorithms.md). Every field is documented in its schema, uavbls/study/config.py: Sb3ReferenceConfig.
defaults:
  - sb3_reference_schema
  - _self_

# The models and resume files go to work_dir (default outputs/sb3_reference/<the study's name>);
# Hydra itself writes nothing but its log, here. Relative to the folder it is started in (the clone).
hydra:
  run:
    dir: outputs/sb3_reference
  output_subdir: null
  job:
    chdir: false
