"""The fleet simulator as a BenchMARL task, so that BenchMARL's own algorithms train on it unmodified.

    from uavbls.envs.benchmarl_task import fleet_task
    task = fleet_task(n_uavs=3, n_sensors=20)            # any EnvConfig field, by name
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), ...).run()

BenchMARL is optional and installed without its dependencies (``pip install --no-deps
benchmarl==1.5.2``): its release pins ``torchrl<0.12`` and ``torchvision``, where this project pins
torchrl 0.14 and torch 2.14 (docs/fleet.md, "BenchMARL"). One name it imports is gone from this
torchrl: ``torchrl.collectors.SyncDataCollector``, renamed ``Collector`` (the same class: BenchMARL
calls it with arguments ``Collector`` takes). Importing this module restores the old name as an
alias when it is missing, and changes nothing else in torchrl or BenchMARL.

The task hands BenchMARL a :class:`~uavbls.envs.fleet.FleetEnv`, already batched (``num_envs`` rows,
so BenchMARL does not wrap it in a ``SerialEnv``); BenchMARL's models read ``("agents",
"observation")`` only, and each UAV's metrics (data, energy, power, flags) go to its info spec.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torchrl.collectors as _collectors
from torchrl.data import Composite
from torchrl.envs import EnvBase

from uavbls.envs.config import env_config_from_dict
from uavbls.envs.fleet import AGENT_METRICS, GROUP, FleetEnv

if not hasattr(_collectors, "SyncDataCollector"):  # BenchMARL 1.5's name for torchrl 0.14's Collector
    _collectors.SyncDataCollector = _collectors.Collector  # type: ignore[attr-defined]

try:
    from benchmarl.environments.common import Task, TaskClass
except ImportError as error:  # pragma: no cover - the message is the point
    raise ImportError(
        f"uavbls.envs.benchmarl_task needs BenchMARL ({error}): install it without its dependencies, "
        "pip install --no-deps benchmarl==1.5.2 (docs/fleet.md says why)"
    ) from None


def _fleet(env: EnvBase) -> FleetEnv:
    base = getattr(env, "base_env", env)
    while not isinstance(base, FleetEnv) and hasattr(base, "base_env"):
        base = base.base_env
    if not isinstance(base, FleetEnv):
        raise TypeError(f"expected the fleet simulator under BenchMARL's transforms, got {type(base).__name__}")
    return base


class FleetTaskClass(TaskClass):
    """BenchMARL's ``TaskClass`` for the fleet; its ``config`` holds :class:`EnvConfig` fields by name."""

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None, device) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ValueError(
                "the fleet's actions are continuous (move x, move y, power in [-1, 1]): pick a BenchMARL "
                "algorithm for continuous actions"
            )
        config = env_config_from_dict(self.config)
        return lambda: FleetEnv(config, batch_size=num_envs, device=device, seed=seed)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return _fleet(env).config.horizon_slots

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return _fleet(env).group_map

    def observation_spec(self, env: EnvBase) -> Composite:
        agents = env.full_observation_spec_unbatched[GROUP]
        return Composite({GROUP: Composite(observation=agents["observation"].clone(), shape=agents.shape)})

    def info_spec(self, env: EnvBase) -> Composite | None:
        agents = env.full_observation_spec_unbatched[GROUP]
        return Composite({GROUP: Composite({key: agents[key].clone() for key in AGENT_METRICS}, shape=agents.shape)})

    def state_spec(self, env: EnvBase) -> Composite | None:
        return None  # every UAV sees the whole map; there is no hidden global state

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    @staticmethod
    def env_name() -> str:
        return "uavbls"


class FleetTask(Task):
    """BenchMARL's enum of this simulator's tasks: one, the fleet (its scenario set by ``config``)."""

    FLEET = None

    @staticmethod
    def associated_class() -> type[TaskClass]:
        return FleetTaskClass


def fleet_task(**fields: Any) -> FleetTaskClass:
    """The fleet as a BenchMARL task; ``fields`` are :class:`EnvConfig` fields (``n_uavs=3``, ...)."""
    env_config_from_dict(fields)  # refuse a bad field now, not inside BenchMARL's setup
    task = FleetTask.FLEET.get_task(config=dict(fields))
    assert isinstance(task, FleetTaskClass)
    return task
