"""Stable-Baselines3 on this simulator, for the references and benchmarks that set it beside our
learners (the SB3 reference of the studies, the time-to-quality benchmark). SB3 is an
optional dependency (``pip install -e ".[bench]"``): it is imported inside the functions that
need it, so this module imports without it.
"""

from __future__ import annotations

import time
from typing import Any

import torch

from uavbls.envs.gym import ENV_ID

N_ENVS = 8  # SB3's PPO examples (and bench_quality): 8 environments, each 2048 steps a rollout
ROLLOUT_FRAMES = N_ENVS * 2048  # frames of one SB3 PPO rollout at its defaults


def missing_sb3_message() -> str | None:
    """Why SB3 cannot be imported (with the install command), or None."""
    try:
        import stable_baselines3  # noqa: F401
    except ImportError as error:
        return f"Stable-Baselines3 is needed ({error}): pip install -e '.[bench]'"
    return None


class Clock:
    """Training seconds with evaluations cut out (``already``: seconds of an earlier, resumed part)."""

    def __init__(self, already: float = 0.0) -> None:
        self.start, self.paused = time.perf_counter() - already, 0.0

    def seconds(self) -> float:
        return time.perf_counter() - self.start - self.paused

    def pause(self):
        started = time.perf_counter()
        return lambda: setattr(self, "paused", self.paused + time.perf_counter() - started)


def sb3_model(learner: str, env_config: Any, seed: int):
    """SB3's SAC (one env) or PPO (``N_ENVS`` envs) at its defaults on the Gymnasium view of ``env_config``."""
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import Logger

    if learner == "sb3_sac":
        env = make_vec_env(ENV_ID, n_envs=1, seed=seed, env_kwargs={"config": env_config})
        model = SAC("MlpPolicy", env, seed=seed, device="cpu")
    elif learner == "sb3_ppo":
        env = make_vec_env(ENV_ID, n_envs=N_ENVS, seed=seed, env_kwargs={"config": env_config})
        model = PPO("MlpPolicy", env, seed=seed, device="cpu")
    else:
        raise ValueError(f"learner={learner!r} is not an SB3 learner: sb3_sac or sb3_ppo")
    # SB3's default logger makes a folder in /tmp on every learn() even with nothing to write.
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def sb3_eval_policy(model):
    """A TorchRL-style policy (``td["observation"]`` → ``td["action"]``) acting as ``model.predict``
    would, deterministically, on a batch of episodes at once."""
    low, high = (torch.as_tensor(b) for b in (model.action_space.low, model.action_space.high))

    def policy(td):
        with torch.no_grad():
            action = model.policy._predict(td["observation"], deterministic=True)
        if model.policy.squash_output:  # SAC: tanh output in [-1, 1] → the box
            action = low + 0.5 * (action + 1.0) * (high - low)
        td["action"] = torch.clamp(action, low, high)
        return td

    return policy
