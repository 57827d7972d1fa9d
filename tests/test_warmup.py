"""algo.warmup_policy: a baseline's noisy episodes seed the replay buffer instead of random actions."""

from __future__ import annotations

import pytest
import torch
from conftest import tiny_overrides
from omegaconf import OmegaConf

from uavbls.algos.base import WARMUP_POLICIES
from uavbls.config.compose import compose_train_config
from uavbls.config.validation import ConfigError
from uavbls.envs import UavBlsEnv
from uavbls.policies.baselines import BASELINES
from uavbls.policies.registry import make_baseline
from uavbls.study.store import run_key
from uavbls.training.loop import Training
from uavbls.training.warmup import DEMO_SEED_OFFSET


def test_the_warmup_choices_are_random_and_every_baseline():
    assert set(WARMUP_POLICIES) == {"random", "mpc", *BASELINES}


def training(tmp_path, *extra: str) -> Training:
    # one-step transitions, so that the buffer holds every demonstrated frame as it was flown
    cfg = compose_train_config([*tiny_overrides("sac"), "algo.n_step=1", "device=cpu", *extra])
    return Training(cfg, tmp_path / "run")


def test_tour_demonstrations_fill_the_buffer_with_the_tours_whole_episodes(tmp_path):
    # 4 envs × 20 slots = 80 frames an episode: 100 warm-up frames round up to 2 episodes
    run = training(tmp_path, "algo.warmup_policy=tour", "algo.warmup_noise_std=0", "algo.init_random_frames=100")
    assert run.agent.frames == 160 and len(run.agent.buffer) == 160
    stored = run.agent.buffer.storage.get(torch.arange(160))
    # The Tour flown independently on the demonstrations' episodes (4 rows, seed 0 + offset)
    env = UavBlsEnv(run.config.env, batch_size=4, seed=DEMO_SEED_OFFSET)
    env.set_seed(DEMO_SEED_OFFSET)
    tour = make_baseline("tour", env)
    actions = [env.rollout(20, policy=tour, break_when_any_done=False)["action"] for _ in range(2)]
    # the buffer holds the episodes row by row: episode, env, slot
    expected = torch.stack(actions).reshape(-1, 3)
    torch.testing.assert_close(stored["action"], expected)
    assert stored[("next", "done")].reshape(2, 4, 20)[..., -1].all()
    # the collector takes over with the learner's own policy: no random frames are left
    assert run.collector.init_random_frames in (0, None)
    run.train()  # train.total_frames=256 counts the demonstrations: 96 frames are collected
    assert run.agent.frames == 256 and run.agent.updates > 0


def test_a_fleet_learner_warms_up_on_the_split_tours_whole_episodes(tmp_path):
    from uavbls.envs.fleet import FleetEnv

    fleet = ["env.n_uavs=2", "algo.warmup_policy=tour", "algo.warmup_noise_std=0", "algo.init_random_frames=80"]
    cfg = compose_train_config([*tiny_overrides("masac"), *fleet, "device=cpu"])
    run = Training(cfg, tmp_path / "run")
    assert run.agent.frames == 80 and len(run.agent.buffer) == 80
    stored = run.agent.buffer.storage.get(torch.arange(80))
    env = FleetEnv(run.config.env, batch_size=4, seed=DEMO_SEED_OFFSET)
    env.set_seed(DEMO_SEED_OFFSET)
    flown = env.rollout(20, policy=make_baseline("tour", env), break_when_any_done=False)  # the split Tour
    torch.testing.assert_close(stored["agents", "action"], flown["agents", "action"].reshape(-1, 2, 3))


def test_noise_perturbs_the_demonstrated_actions_within_the_box(tmp_path):
    run = training(tmp_path, "algo.warmup_policy=tour", "algo.warmup_noise_std=0.3", "algo.init_random_frames=160")
    exact = training(
        tmp_path / "exact", "algo.warmup_policy=tour", "algo.warmup_noise_std=0", "algo.init_random_frames=160"
    )
    noisy = run.agent.buffer.storage.get(torch.arange(160))["action"].reshape(2, 4, 20, 3)
    clean = exact.agent.buffer.storage.get(torch.arange(160))["action"].reshape(2, 4, 20, 3)
    assert noisy.abs().max() <= 1.0 and (noisy != clean).float().mean() > 0.5
    # each episode's first slot starts both runs from the same state: there the difference is the
    # noise alone, of the configured spread where the box does not clip it
    first, start = noisy[:, :, 0], clean[:, :, 0]
    inside = first.abs() < 1.0
    assert inside.sum() >= 8 and 0.15 < (first - start)[inside].std() < 0.45


@pytest.mark.parametrize(
    ("override", "field"),
    [("algo.warmup_policy=planner", "algo.warmup_policy"), ("algo.warmup_noise_std=-1", "algo.warmup_noise_std")],
)
def test_a_bad_warmup_setting_is_refused_by_name(tmp_path, override, field):
    with pytest.raises(ConfigError, match=field):
        training(tmp_path, override)


def test_the_default_warmup_keeps_the_key_of_records_made_before_it_existed():
    cfg = compose_train_config(tiny_overrides("sac"))
    # a record made before the settings existed: its config has no warm-up fields at all
    before = OmegaConf.to_container(cfg, resolve=True)
    del before["algo"]["warmup_policy"], before["algo"]["warmup_noise_std"]
    assert run_key(before) == run_key(cfg)
    assert run_key(compose_train_config([*tiny_overrides("sac"), "algo.warmup_policy=tour"])) != run_key(cfg)
    assert run_key(compose_train_config([*tiny_overrides("sac"), "algo.warmup_noise_std=0.5"])) != run_key(cfg)


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        (["algo.init_random_frames=0"], "algo.init_random_frames is 0"),
        # 4 envs × 20 slots: 200 warm-up frames are 3 episodes, 240 frames, of a 256-frame run
        (["algo.init_random_frames=200", "train.total_frames=240"], "not less than train.total_frames=240"),
    ],
)
def test_a_warmup_that_flies_nothing_or_everything_is_refused(tmp_path, overrides, named):
    with pytest.raises(ConfigError, match=named):
        training(tmp_path, "algo.warmup_policy=tour", *overrides)
