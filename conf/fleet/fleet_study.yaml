# `python -m experiments.fleet_study [n_uavs=[1,2,3,4]] [n_sensors=[20,40]] [store_only=true]`: every fleet
# baseline and the planner at K UAVs and N sensors, and the fleet learners in their cells, on the same
# held-out episodes (docs/fleet.md). Every field is
# documented in its schema, uavbls/study/config.py: FleetStudyConfig. Paths are relative to the
# folder the study is started in (the clone).
defaults:
  - fleet_study_schema
  - _self_

store_dir: experiments/results/store/fleet_study
out: experiments/results/fleet_study.json
figures_dir: docs/figures
work_dir: outputs/fleet_study  # the learner runs' folders and logs (not in git)

hydra:
  run:
    dir: outputs/fleet_study
  output_subdir: null
  job:
    chdir: false
