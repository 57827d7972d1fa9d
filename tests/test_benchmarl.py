"""The fleet as a BenchMARL task: BenchMARL's own algorithms train on it through its ``Experiment``.

BenchMARL is optional (``pip install --no-deps benchmarl==1.5.2``, docs/fleet.md); CI installs it
and runs this file. Without it the tests skip, and say so.
"""

from __future__ import annotations

import importlib.util

import pytest
import torch

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("benchmarl") is None, reason="BenchMARL is not installed (pip install --no-deps benchmarl)"
)


def small_experiment(tmp_path, algorithm: str, **env_fields):
    from uavbls.envs.benchmarl_task import fleet_task

    task = fleet_task(**env_fields)  # the adapter first: it is what lets BenchMARL import next to torchrl 0.14
    from benchmarl.algorithms import MappoConfig, MasacConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    config = ExperimentConfig.get_from_yaml()
    config.sampling_device = config.train_device = config.buffer_device = "cpu"
    config.max_n_frames = 1200
    config.on_policy_collected_frames_per_batch = 400
    config.on_policy_n_envs_per_worker = 20
    config.on_policy_minibatch_size = 100
    config.on_policy_n_minibatch_iters = 1
    config.off_policy_collected_frames_per_batch = 200
    config.off_policy_n_envs_per_worker = 10
    config.off_policy_train_batch_size = 64
    config.off_policy_n_optimizer_steps = 2
    config.off_policy_init_random_frames = 0
    config.evaluation = True
    config.evaluation_interval = 400 if algorithm == "mappo" else 600
    config.evaluation_episodes = 2
    config.loggers = []
    config.create_json = False
    config.checkpoint_interval = 0
    config.render = False
    config.save_folder = str(tmp_path)
    algorithm_config = {"mappo": MappoConfig, "masac": MasacConfig}[algorithm].get_from_yaml()
    return Experiment(
        task=task,
        algorithm_config=algorithm_config,
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=config,
    )


@pytest.mark.parametrize("algorithm", ["mappo", "masac"])
def test_a_benchmarl_algorithm_trains_on_the_fleet_through_its_own_experiment(tmp_path, algorithm):
    from uavbls.envs.fleet import FleetEnv

    experiment = small_experiment(tmp_path, algorithm, n_sensors=6, n_uavs=2, horizon_slots=20)
    assert experiment.group_map == {"agents": ["uav_0", "uav_1"]}
    assert isinstance(experiment.test_env.base_env, FleetEnv)
    before = {k: v.clone() for k, v in experiment.losses["agents"].named_parameters()}
    experiment.run()
    assert experiment.total_frames == 1200 and experiment.n_iters_performed == 1200 // (
        400 if algorithm == "mappo" else 200
    )
    after = dict(experiment.losses["agents"].named_parameters())
    assert any(not torch.equal(before[k], after[k]) for k in before), "BenchMARL's optimiser moved no parameter"
    # its trained policy flies the fleet: one bounded action per UAV
    rollout = experiment.test_env.rollout(20, policy=experiment.policy, break_when_any_done=False)
    action = rollout["agents", "action"]
    assert action.shape == (2, 20, 2, 3) and bool(action.abs().max() <= 1.0 + 1e-6)


def test_the_task_refuses_a_bad_env_field_by_name():
    from omegaconf.errors import ConfigKeyError

    from uavbls.envs.benchmarl_task import fleet_task

    with pytest.raises(ConfigKeyError, match="n_uav"):
        fleet_task(n_uav=2)
    with pytest.raises(ValueError, match="n_uavs"):
        fleet_task(n_uavs=0)
