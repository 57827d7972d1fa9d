# `python -m uavbls.study.launch -m plan=<plan.json> job=<name>,... hydra/launcher=joblib`: one job per
# module call of the plan, each a fresh process (uavbls/study/launch.py; schema LaunchJobConfig).
defaults:
  - launch_job_schema
  - override hydra/job_logging: stdout
  - _self_

hydra:
  run:
    dir: .
  sweep:
    dir: ???  # the caller sets it: <work_dir>/launcher (submitit keeps its logs and pickles there)
    subdir: ${hydra.job.num}
  output_subdir: null
  job:
    chdir: false
