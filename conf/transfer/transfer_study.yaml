# `python -m experiments.transfer_study [algo=sac_pp] [train_n=[20,10]] [seeds=[0,1]] [jobs=2] [store_only=true]`:
# token policies trained at one number of sensors, evaluated zero-shot at others (docs/generalisation.md).
# Every field is documented in its schema, uavbls/study/config.py: TransferConfig.
defaults:
  - transfer_schema
  - _self_

out: experiments/results/transfer_study.json  # relative to the folder it is started in (the clone)

hydra:
  run:
    dir: ${work_dir}
  output_subdir: null
  job:
    chdir: false
