# A SLURM cluster through submitit: one array job per sweep, one task per Hydra job.
#   python -m uavbls.train sweep=reward_weights hydra/launcher=slurm_cluster hydra.launcher.partition=gpu threads=4
# Extends submitit_slurm; every field is documented in hydra_plugins/hydra_submitit_launcher/config.py
# (SlurmQueueConf), and fields not set here keep its defaults (account, qos, constraint,
# additional_parameters={"mail-user": ...}, setup=["module load cuda"], ...). Match `threads` to
# cpus_per_task. Logs and pickles go to <sweep dir>/.submitit/<job id>/.
defaults:
  - submitit_slurm

partition: null  # null = the cluster's default partition; name yours with hydra.launcher.partition=<name> (sinfo -s)
timeout_min: 240  # wall-clock limit of each job [min]
cpus_per_task: 4
gpus_per_node: 1  # device=auto then trains on the GPU
mem_gb: 16
array_parallelism: 32  # jobs of the array running at once
