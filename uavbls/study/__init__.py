"""Studies: the study config and plan, the jobs that train or reuse runs, launchers, the results store and golden fingerprints."""
