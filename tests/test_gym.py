"""Tests of the Gymnasium view ``uavbls.envs.gym`` (CPU, seeded, fast)."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tensordict import TensorDict

from uavbls.envs import METRIC_KEYS, EnvConfig, UavBlsEnv
from uavbls.envs.config import ChannelConfig
from uavbls.envs.gym import ENV_ID, UavBlsGymEnv


@pytest.mark.parametrize(
    "config",
    [None, EnvConfig(observation="rich", layout="resample", channel=ChannelConfig(fading="sampled"))],
    ids=["default", "rich"],
)
def test_check_env_passes_without_warnings(config: EnvConfig | None) -> None:
    env = gymnasium.make(ENV_ID, config=config)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_registered_id_makes_the_env_with_its_config() -> None:
    assert ENV_ID == "uavbls/UavBls-v0" and ENV_ID in gymnasium.registry
    config = EnvConfig(n_sensors=4)
    env = gymnasium.make(ENV_ID, config=config)
    assert isinstance(env.unwrapped, UavBlsGymEnv)
    assert env.unwrapped.config is config
    assert env.observation_space.shape == (2 + 5 * 4 + 1,)  # the default rich observation
    assert env.action_space.shape == (3,)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    import uavbls.envs.gym as gym_module  # a second import must not re-register (no error, same spec)

    assert gymnasium.spec(ENV_ID).entry_point == "uavbls.envs.gym:UavBlsGymEnv" == f"{gym_module.__name__}:UavBlsGymEnv"


def test_spaces_and_step_types() -> None:
    env = UavBlsGymEnv()
    assert env.observation_space.dtype == np.float32 and env.action_space.dtype == np.float32
    assert np.all(env.observation_space.low == 0) and np.all(env.observation_space.high == 1)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.float32 and set(info) == set(METRIC_KEYS)
    obs, reward, terminated, truncated, info = env.step(np.array([0.5, -0.5, 1.0], dtype=np.float32))
    assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert set(info) == set(METRIC_KEYS)
    assert type(info["energy_J"]) is float and info["energy_J"] > 0
    assert info["harvested_power_W"].shape == (20,) and info["uav_position"].shape == (2,)
    np.testing.assert_allclose(info["uav_position"], [105.0, 95.0])
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([np.nan, 0.0, 0.0], dtype=np.float32))


def test_episode_truncates_at_the_horizon() -> None:
    env = UavBlsGymEnv(EnvConfig(horizon_slots=7))
    env.reset(seed=0)
    flags = [env.step(env.action_space.sample())[2:4] for _ in range(7)]
    assert flags == [(False, False)] * 6 + [(False, True)]
    env.reset()
    assert env.step(env.action_space.sample())[3] is False  # reset starts a new episode


@pytest.mark.parametrize("fading", ["expected", "sampled"])
def test_gym_episode_equals_batched_env(fading: str) -> None:
    config = EnvConfig(channel=ChannelConfig(fading=fading))
    seed = 17
    actions = np.random.default_rng(5).uniform(-1.2, 1.2, size=(config.horizon_slots, 3)).astype(np.float32)

    gym_env = UavBlsGymEnv(config)
    gym_env.reset(seed=seed)
    gym_total, gym_data = 0.0, 0.0
    for action in actions:
        _, reward, _, truncated, info = gym_env.step(action)
        gym_total += reward
        gym_data += info["data_bits"]
    assert truncated

    batched = UavBlsEnv(config, batch_size=1)
    batched.set_seed(seed)
    td = batched.reset()
    rewards, data = [], []
    for action in actions:
        td["action"] = torch.from_numpy(action).unsqueeze(0)
        td = batched.step(td)
        rewards.append(td["next", "reward"].item())
        data.append(td["next", "data_bits"].item())
        td = td["next"]
    assert gym_total == pytest.approx(sum(rewards), rel=1e-6, abs=1e-6)
    assert gym_data == pytest.approx(sum(data), rel=1e-6)
    assert gym_data > 0  # the episode exercised the uplink


def test_seeded_reset_reproduces_and_differs_across_seeds() -> None:
    env = UavBlsGymEnv()
    action = np.array([0.0, 0.0, 1.0], dtype=np.float32)

    def generated(seed: int) -> list[float]:
        env.reset(seed=seed)
        return [env.step(action)[4]["generated_bits"] for _ in range(20)]

    assert generated(3) == generated(3)
    assert generated(3) != generated(4)


def test_gym_step_matches_raw_step_output() -> None:
    env = UavBlsGymEnv()
    env.reset(seed=2)
    reference = UavBlsEnv(batch_size=1, seed=2)
    reference.reset()
    action = np.array([0.3, 0.9, 0.2], dtype=np.float32)
    obs, reward, _, _, info = env.step(action)
    out = reference._step(TensorDict({"action": torch.from_numpy(action).unsqueeze(0)}, batch_size=[1]))
    np.testing.assert_array_equal(obs, out["observation"][0].numpy())
    assert reward == out["reward"].item()
    for key in METRIC_KEYS:
        np.testing.assert_array_equal(np.asarray(info[key]), out[key][0].numpy(), err_msg=key)


def test_rgb_array_frames_show_the_map_and_work_with_sb3() -> None:
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env
    from stable_baselines3.common.env_util import make_vec_env

    vec = make_vec_env(ENV_ID, n_envs=3, seed=0)  # SB3 makes each env with render_mode="rgb_array"
    vec.reset()
    vec.step(np.zeros((3, 3), dtype=np.float32))
    frames = vec.get_images()
    assert len(frames) == 3 and all(f.shape == (256, 256, 3) and f.dtype == np.uint8 for f in frames)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(gymnasium.make(ENV_ID, render_mode="rgb_array").unwrapped)

    env = gymnasium.make(
        ENV_ID, render_mode="rgb_array", config=EnvConfig(n_sensors=1, sensor_positions_m=[[100.0, 100.0]])
    )
    env.reset(seed=1)
    frame = env.render()
    # the UAV starts at (100, 100), on its one sensor: black in the middle of a blue coverage disc
    center = (round(255 - 100 * 255 / 400), round(100 * 255 / 400))
    assert tuple(frame[center]) == (0, 0, 0)
    assert tuple(frame[center[0], center[1] + 20]) == (200, 225, 255)  # 31 m east: inside the 65.6 m reach
    assert tuple(frame[5, 250]) == (255, 255, 255)  # the far corner is outside it
    with pytest.raises(ValueError, match="render_mode='ansi' is not supported"):
        UavBlsGymEnv(render_mode="ansi")  # ("human" is served by gymnasium's HumanRendering over rgb_array)


def test_record_video_writes_an_episode(tmp_path) -> None:
    pytest.importorskip("moviepy", reason="gymnasium's RecordVideo needs moviepy (pip install 'gymnasium[other]')")
    env = gymnasium.wrappers.RecordVideo(
        gymnasium.make(ENV_ID, render_mode="rgb_array", config=EnvConfig(horizon_slots=10)),
        str(tmp_path),
        episode_trigger=lambda _: True,
    )
    env.reset(seed=0)
    for _ in range(10):
        env.step(env.action_space.sample())
    env.close()
    assert list(tmp_path.glob("*.mp4"))
