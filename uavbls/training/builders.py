"""Factories of the training pipeline, in pipeline order: device → env → agent → collector.

``uavbls.train`` and ``uavbls.evaluate`` both build through these, so a run reloaded for
evaluation has exactly the networks and observation transforms it was trained with.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException
from torchrl.collectors import Collector
from torchrl.envs import CatFrames, Compose, RewardSum, TransformedEnv

from uavbls.algos import FLEET_ALGORITHMS, Algorithm, get_algorithm
from uavbls.config.schema import Config
from uavbls.config.validation import ConfigError, first_line
from uavbls.envs import ObservationLayout, UavBlsEnv, unwrap
from uavbls.envs.fleet import GROUP, FleetEnv
from uavbls.models.networks import history_length, observation_width

ACTION_DIM = 3  # (a^x, a^y, P_w), the env's action (eq. 10)


def load_run_config(run_dir: Path) -> DictConfig:
    """The config a run was trained with (its ``config.yaml``), typed by the schemas again."""
    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        raise ConfigError(
            f"run_dir={str(run_dir)!r} is invalid: {path} does not exist (is it a uavbls training run folder?)"
        )
    saved = OmegaConf.load(path)
    schema = OmegaConf.structured(Config)
    try:
        schema.algo = OmegaConf.structured(get_algorithm(str(saved.algo.name)).config_class)
        merged = OmegaConf.merge(schema, saved)
    except (OmegaConfBaseException, ValueError) as error:  # a hand-edited value the schemas refuse
        raise ConfigError(f"{path} does not fit the config schemas: {first_line(error)}") from None
    assert isinstance(merged, DictConfig)
    return merged


def resolve_device(name: str) -> torch.device:
    """``auto`` → CUDA when available, else CPU; an explicit CUDA request without CUDA fails clearly."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(
            f"device={name!r} is invalid: no CUDA device is available here (use device=cpu or device=auto)"
        )
    return torch.device(name)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


@dataclass(frozen=True)
class Choices:
    """The ``auto`` fields resolved against the algorithm's defaults."""

    algorithm: type[Algorithm]
    actor: str  # "performer" | "mlp"
    replay: str  # "prioritized" | "uniform" | "none" (on-policy)


def resolve_choices(config: Config) -> Choices:
    algorithm = get_algorithm(config.algo.name)
    actor = algorithm.default_actor if config.model.actor == "auto" else config.model.actor
    multi_agent = getattr(algorithm, "multi_agent", False)
    if config.env.n_uavs > 1 and not multi_agent:
        raise ConfigError(
            f"env.n_uavs={config.env.n_uavs} is invalid for algo={algorithm.name}: it flies one UAV; "
            f"a fleet trains with algo={'|'.join(FLEET_ALGORITHMS)}"
        )
    if multi_agent and actor == "performer" and config.model.tokens != "sensors":
        raise ConfigError(
            f"model.tokens={config.model.tokens!r} is invalid for algo={algorithm.name} with model.actor=performer: "
            "a fleet's Performer reads the sensors and the other UAVs as tokens (model.tokens=sensors)"
        )
    if multi_agent and config.model.critic != "mlp":
        raise ConfigError(
            f"model.critic={config.model.critic!r} is invalid for algo={algorithm.name}: the fleet learners' critics "
            "are the multi-agent MLPs (model.critic=mlp)"
        )
    warmup = getattr(config.algo, "warmup_policy", "random")
    if multi_agent and warmup != "random":
        from uavbls.policies.fleet import FLEET_BASELINES  # here: the builders need no policy until a warm-up

        if warmup not in ("mpc", *FLEET_BASELINES):
            raise ConfigError(
                f"algo.warmup_policy={warmup!r} is invalid for algo={algorithm.name}: a fleet warms up on "
                f"random or {', '.join((*FLEET_BASELINES, 'mpc'))}"
            )
    if not algorithm.uses_replay:
        if config.replay.kind not in ("auto",):
            raise ConfigError(
                f"replay.kind={config.replay.kind!r} is invalid for algo={algorithm.name}: it is on-policy and uses no replay buffer"
            )
        return Choices(algorithm, actor, "none")
    replay = algorithm.default_replay if config.replay.kind == "auto" else config.replay.kind
    if replay not in algorithm.replay_kinds:
        raise ConfigError(
            f"replay.kind={replay!r} is invalid for algo={algorithm.name}: it learns from {' or '.join(algorithm.replay_kinds)} replay"
        )
    return Choices(algorithm, actor, replay)


def make_env(config: Config, choices: Choices, *, batch_size: int, device: torch.device, seed: int) -> TransformedEnv:
    """The batched simulator with the transforms the networks expect: frame stacking for the
    temporal Performer, and the running episode return (``episode_reward``)."""
    if getattr(choices.algorithm, "multi_agent", False):  # a fleet learner flies FleetEnv, at any env.n_uavs
        fleet = FleetEnv(config.env, batch_size=batch_size, device=device, seed=seed)
        return TransformedEnv(fleet, RewardSum(in_keys=[(GROUP, "reward")], out_keys=[(GROUP, "episode_reward")]))
    base = UavBlsEnv(config.env, batch_size=batch_size, device=device, seed=seed)
    transforms = []
    history = history_length(config.model, choices.actor)
    if history > 1:
        transforms.append(CatFrames(N=history, dim=-1, in_keys=["observation"]))
    transforms.append(RewardSum())
    return TransformedEnv(base, Compose(*transforms))


def make_agent(config: Config, choices: Choices, env: TransformedEnv, device: torch.device) -> Algorithm:
    return choices.algorithm(config, env, unwrap(env).layout, choices.actor, choices.replay, device)


def network_input_width(config: Config, choices: Choices) -> int:
    """Width of the observation the networks and the buffer see (frames stacked), from the config alone."""
    layout = ObservationLayout(config.env.n_sensors, rich=config.env.observation == "rich")
    return observation_width(layout, config.model, choices.actor)


def transition_bytes(config: Config, choices: Choices) -> int:
    """Bytes one stored transition takes: observation and next observation (as the networks see
    them, frames stacked), action, reward, done flags, the buffer's index and, with n-step
    returns, the steps to the bootstrap."""
    return 4 * (2 * network_input_width(config, choices) + ACTION_DIM + 1) + 2 + 8 + 8


def available_memory_bytes(device: torch.device) -> int | None:
    """Free memory on ``device`` now (host: MemAvailable of /proc/meminfo), None when unknown."""
    if device.type == "cuda":
        return torch.cuda.mem_get_info(device)[0]
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def estimate_memory_bytes(config: Config, choices: Choices) -> dict[str, int]:
    """What a run allocates that grows with its config, computed before anything is built: the
    env state, the replay storage (allocated whole at the first write), one collected batch, the
    evaluation rollout (every slot of every episode) and the networks' input layers."""
    per_transition = transition_bytes(config, choices)
    observation = network_input_width(config, choices)
    per_sensor_metrics = 4 * 4 * config.env.n_sensors
    eval_slot = 4 * 2 * observation + per_sensor_metrics * 2 + 128
    model = config.model
    first_layers = observation * (model.actor_hidden[0] + 2 * model.critic_hidden[0])
    envs = config.train.n_envs + config.eval.episodes
    estimate = {
        # positions, queues, cumulative energy and bits, and the per-sensor step outputs, per env
        "env state": envs * config.env.n_sensors * 4 * 16,
        # weights, target copies, gradients and Adam's two moments of the layers that see the observation
        "networks": 5 * 4 * first_layers,
        "collected batch": config.algo.frames_per_batch * (per_transition + per_sensor_metrics * 2),
        "evaluation rollout": config.eval.episodes * config.env.horizon_slots * eval_slot,
    }
    if choices.algorithm.uses_replay:
        estimate["replay buffer"] = config.replay.capacity * per_transition
    return estimate


def check_memory(config: Config, choices: Choices, device: torch.device) -> None:
    """Refuse a run whose estimated allocations exceed the memory free on its device, before they happen."""
    estimate = estimate_memory_bytes(config, choices)
    total, free = sum(estimate.values()), available_memory_bytes(device)
    if free is not None and total > free:
        parts = ", ".join(f"{name} {size / 2**30:.2f} GiB" for name, size in estimate.items())
        raise ConfigError(
            f"the run needs about {total / 2**30:.1f} GiB ({parts}) but {device} has {free / 2**30:.1f} GiB free; "
            f"lower replay.capacity, env.n_sensors, train.n_envs, eval.episodes or algo.frames_per_batch"
        )


def make_collector(
    config: Config, env: TransformedEnv, agent: Algorithm, device: torch.device, *, total_frames: int | None = None
) -> Collector:
    """The collector for what is left of the run: ``total_frames`` (default ``train.total_frames``) minus the agent's frames."""
    algo = config.algo
    remaining = (total_frames if total_frames is not None else config.train.total_frames) - agent.frames
    # whole batches, as the collector would round them anyway (a warm-up of whole episodes, say,
    # need not end on a batch boundary)
    remaining = -(-remaining // algo.frames_per_batch) * algo.frames_per_batch
    return Collector(
        env,
        agent.collector_policy,
        frames_per_batch=algo.frames_per_batch,
        total_frames=max(remaining, algo.frames_per_batch),
        init_random_frames=max(0, getattr(algo, "init_random_frames", 0) - agent.frames),
        device=device,
        auto_register_policy_transforms=False,  # the env already carries every transform the policy needs
    )
