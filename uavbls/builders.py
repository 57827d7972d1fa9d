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
from torchrl.collectors import Collector
from torchrl.envs import CatFrames, Compose, RewardSum, TransformedEnv

from uavbls.algos import Algorithm, OffPolicyAlgorithm, get_algorithm
from uavbls.config import Config
from uavbls.envs import ConfigError, UavBlsEnv
from uavbls.models.networks import history_length


def load_run_config(run_dir: Path) -> DictConfig:
    """The config a run was trained with (its ``config.yaml``), typed by the schemas again."""
    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        raise ConfigError(f"run_dir={str(run_dir)!r} is invalid: {path} does not exist (is it a uavbls training run folder?)")
    saved = OmegaConf.load(path)
    schema = OmegaConf.structured(Config)
    schema.algo = OmegaConf.structured(get_algorithm(str(saved.algo.name)).config_class)
    merged = OmegaConf.merge(schema, saved)
    assert isinstance(merged, DictConfig)
    return merged


def resolve_device(name: str) -> torch.device:
    """``auto`` → CUDA when available, else CPU; an explicit CUDA request without CUDA fails clearly."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={name!r} is invalid: no CUDA device is available here (use device=cpu or device=auto)")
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
    if not algorithm.uses_replay:
        if config.replay.kind not in ("auto",):
            raise ConfigError(f"replay.kind={config.replay.kind!r} is invalid for algo={algorithm.name}: it is on-policy and uses no replay buffer")
        return Choices(algorithm, actor, "none")
    replay = algorithm.default_replay if config.replay.kind == "auto" else config.replay.kind
    return Choices(algorithm, actor, replay)


def make_env(config: Config, choices: Choices, *, batch_size: int, device: torch.device, seed: int) -> TransformedEnv:
    """The batched simulator with the transforms the networks expect: frame stacking for the
    temporal Performer, and the running episode return (``episode_reward``)."""
    base = UavBlsEnv(config.env, batch_size=batch_size, device=device, seed=seed)
    transforms = []
    history = history_length(config.model, choices.actor)
    if history > 1:
        transforms.append(CatFrames(N=history, dim=-1, in_keys=["observation"]))
    transforms.append(RewardSum())
    return TransformedEnv(base, Compose(*transforms))


def make_agent(config: Config, choices: Choices, env: TransformedEnv, device: torch.device) -> Algorithm:
    layout = env.base_env.layout
    if issubclass(choices.algorithm, OffPolicyAlgorithm):
        return choices.algorithm(config, env, layout, choices.actor, choices.replay, device)
    return choices.algorithm(config, env, layout, choices.actor, device)


def make_collector(config: Config, env: TransformedEnv, agent: Algorithm, device: torch.device) -> Collector:
    algo = config.algo
    remaining = config.train.total_frames - agent.frames
    return Collector(
        env,
        agent.collector_policy,
        frames_per_batch=algo.frames_per_batch,
        total_frames=max(remaining, algo.frames_per_batch),
        init_random_frames=max(0, getattr(algo, "init_random_frames", 0) - agent.frames),
        device=device,
        auto_register_policy_transforms=False,  # the env already carries every transform the policy needs
    )
