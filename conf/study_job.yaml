# `python -m uavbls.study.jobs -m plan=<plan.json> run=<name>,... hydra/launcher=joblib`: one job per
# study run, trained or reused (uavbls/study/jobs.py; schema StudyJobConfig). Studies launch it.
defaults:
  - study_job_schema
  - override hydra/job_logging: stdout
  - _self_

hydra:
  run:
    dir: .
  sweep:
    dir: ???  # the study sets it: <work_dir>/launcher (submitit keeps its logs and pickles there)
    subdir: ${hydra.job.num}
  output_subdir: null
  job:
    chdir: false
