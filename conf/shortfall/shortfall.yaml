# `python -m experiments.shortfall runs=<a study's folder of run folders> [out=...] [store=...]`, or
# `python -m experiments.shortfall report=<result JSON>`: why the learners fall short of the planner
# (docs/algorithms.md). Every field is documented in its schema, uavbls/study/config.py: ShortfallConfig.
defaults:
  - shortfall_schema
  - _self_

# Relative to the folder it is started in (the clone): the result, and the converged study's store
# on the paper's state whose records the rewards are checked against (store=null: no check).
out: experiments/results/shortfall_paper.json
store: experiments/results/store/paper_fig2-converged-paper

hydra:
  run:
    dir: outputs/shortfall
  output_subdir: null
  job:
    chdir: false
