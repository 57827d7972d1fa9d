"""Demonstrations for an off-policy learner's warm-up: ``algo.warmup_policy=<baseline>``.

Instead of ``algo.init_random_frames`` frames of uniformly random actions, a baseline of
``uavbls.policies.baselines`` (the Tour, Greedy, the MPC planner, ...; for a fleet those of
``uavbls.policies.fleet``, the split Tour for ``tour``) flies whole episodes on a batch of
``train.n_envs`` envs of its own (episode seed ``seed + DEMO_SEED_OFFSET``, so the training env's
random stream is untouched), each action perturbed by Gaussian noise of ``algo.warmup_noise_std``
(clipped to the action box) so that the rows differ, and every transition goes into the replay
buffer through the learner's own path (n-step returns included) as if it had been collected. The
warm-up counts its frames like the random one: ``init_random_frames`` rounded up to whole
episodes. It is the exploration variant that [PLANNER]'s shortfall analysis points at (learners
that never visit the outlying sensors), labelled as a variant, never a default.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import ExplorationType, set_exploration_type

from uavbls.config.validation import ConfigError
from uavbls.envs import unwrap
from uavbls.policies.registry import make_baseline
from uavbls.training.builders import make_env

DEMO_SEED_OFFSET = 7_919  # the demonstrations' episode seed is the run's seed plus this


def noisy(policy, action_spec, std: float, generator: torch.Generator, action_key: NestedKey = "action"):
    """``policy`` with Gaussian noise of ``std`` added to its action (``action_key``: a fleet's is
    ``("agents", "action")``), clipped to ``action_spec``'s box."""
    low, high = action_spec.space.low, action_spec.space.high

    def act(td: TensorDictBase) -> TensorDictBase:
        td = policy(td)
        action = td[action_key]
        if std > 0:
            noise = torch.randn(action.shape, generator=generator, device=generator.device, dtype=action.dtype)
            action = action + std * noise.to(action.device)
        td[action_key] = torch.clamp(action, low, high)
        return td

    return act


def demonstration_episodes(config) -> int:
    """Whole episodes of ``train.n_envs`` envs covering ``algo.init_random_frames``; refused by
    name where they would fly nothing or the run's whole budget."""
    algo, train = config.algo, config.train
    if algo.init_random_frames == 0:
        raise ConfigError(
            f"algo.warmup_policy={algo.warmup_policy!r} needs warm-up frames: algo.init_random_frames is 0"
        )
    episode = train.n_envs * config.env.horizon_slots
    episodes = math.ceil(algo.init_random_frames / episode)
    if episodes * episode >= train.total_frames:
        raise ConfigError(
            f"algo.warmup_policy={algo.warmup_policy!r} flies {episodes} whole episodes of {train.n_envs} envs "
            f"({episodes * episode} frames), not less than train.total_frames={train.total_frames}: "
            "lower algo.init_random_frames or raise train.total_frames"
        )
    return episodes


def demonstrate(config, choices, agent, device: torch.device) -> int:
    """Fill ``agent``'s replay buffer with ``config.algo.warmup_policy``'s noisy episodes (at least
    ``init_random_frames`` frames, whole episodes); returns the frames it added."""

    algo = config.algo
    episodes = demonstration_episodes(config)
    seed = config.seed + DEMO_SEED_OFFSET
    env = make_env(config, choices, batch_size=config.train.n_envs, device=device, seed=seed)
    horizon = config.env.horizon_slots
    generator = torch.Generator(device="cpu").manual_seed(seed)
    key = env.action_key  # a fleet's baseline flies every UAV (uavbls.policies.fleet)
    baseline = make_baseline(algo.warmup_policy, unwrap(env))
    policy = noisy(baseline, env.full_action_spec[key], algo.warmup_noise_std, generator, key)
    frames = 0
    env.set_seed(seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            episode = env.rollout(horizon, policy=policy, break_when_any_done=False)
            agent.store(episode)
            frames += episode.numel()
    return frames
