"""Simulator state as data (save, restore, fork) and the model-predictive planner built on it."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from uavbls.envs import EnvConfig, UavBlsEnv
from uavbls.envs.config import AreaConfig, ChannelConfig
from uavbls.policies.registry import make_baseline
from uavbls.policies.scoring import evaluate

# Sampled fading and resampled layouts: every random draw of the simulator is exercised.
RANDOM = EnvConfig(n_sensors=6, horizon_slots=40, layout="resample", channel=ChannelConfig(fading="sampled"))


def actions(steps: int, batch: int, seed: int) -> torch.Tensor:
    return torch.rand(steps, batch, 3, generator=torch.Generator().manual_seed(seed)) * 2 - 1


def trajectory(env: UavBlsEnv, moves: torch.Tensor) -> list[TensorDict]:
    return [env._step(TensorDict({"action": a}, batch_size=env.batch_size)) for a in moves]


def test_restoring_a_saved_state_and_replaying_the_actions_reproduces_the_trajectory_bit_for_bit():
    env = UavBlsEnv(RANDOM, batch_size=5, seed=3)
    env.reset()
    trajectory(env, actions(12, 5, 0))
    state = env.save_state()
    later = actions(20, 5, 1)
    first = trajectory(env, later)
    env.load_state(state)
    again = trajectory(env, later)
    for a, b in zip(first, again, strict=True):
        for key in a.keys():
            assert torch.equal(a[key], b[key]), key
    # the state is a copy: stepping on does not change what was saved
    assert int(state.rows["slot"][0]) == 12 and torch.equal(env.slot, torch.full((5,), 32))


def test_a_fork_copies_each_row_into_k_rows_that_meet_its_exact_future():
    env = UavBlsEnv(RANDOM, batch_size=3, seed=7)
    env.reset()
    trajectory(env, actions(5, 3, 2))
    state = env.save_state()
    later = actions(15, 3, 3)
    original = trajectory(env, later)
    forked = UavBlsEnv(RANDOM, batch_size=12, seed=99)
    forked.load_state(state.fork(4))
    copies = trajectory(forked, later.repeat_interleave(4, dim=1))
    for a, b in zip(original, copies, strict=True):
        for key in ("reward", "data_bits", "collected_bits", "uav_position", "observation"):
            assert torch.equal(a[key].repeat_interleave(4, dim=0), b[key]), key
    # with another stream the copies meet another future, common to the copies of a row
    forked.load_state(state.fork(4).with_rng(torch.Generator().manual_seed(5).get_state()))
    other = trajectory(forked, later.repeat_interleave(4, dim=1))
    generated = torch.stack([o["generated_bits"] for o in other]).view(15, 3, 4)
    assert torch.equal(generated, generated[..., :1].expand_as(generated))
    assert not torch.equal(generated[..., 0], torch.stack([o["generated_bits"] for o in original]))


def test_a_state_of_another_batch_size_is_refused_with_the_sizes():
    env = UavBlsEnv(RANDOM, batch_size=3)
    with pytest.raises(ValueError, match="3 rows cannot be loaded into an env of 6"):
        UavBlsEnv(RANDOM, batch_size=6).load_state(env.save_state())
    with pytest.raises(ValueError, match="k=0"):
        env.save_state().fork(0)


@pytest.mark.parametrize("bad", [{"horizon": 0}, {"elites": 99}, {"method": "pso"}, {"noise_smoothing": 1.0}])
def test_bad_planner_settings_are_refused_by_name(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        make_baseline("mpc", UavBlsEnv(RANDOM, batch_size=2), **bad)


SMALL = EnvConfig(n_sensors=5, horizon_slots=40, area=AreaConfig(size_x_m=200.0, size_y_m=200.0))


def test_planning_on_the_true_future_with_only_the_tour_to_choose_reproduces_the_tour_exactly():
    """The planning env simulates the evaluated episodes exactly: with hindsight, no noise and
    the Tour carrying every candidate to the episode's end, the plan is the Tour's own."""
    env = UavBlsEnv(SMALL, batch_size=4, seed=0)
    tour = evaluate(env, make_baseline("tour", env), seed=11)[1]["episode_reward"]
    planner = make_baseline(
        "mpc",
        env,
        seed_policy="tour",
        horizon=8,
        samples=2,
        iterations=1,
        elites=1,
        noise_std=0.0,
        tail=40,
        hindsight=True,
    )
    planned = evaluate(env, planner, seed=11)[1]["episode_reward"]
    assert planned == pytest.approx(tour, abs=1e-4)
    compute = planner.compute()
    assert compute["decisions"] == 40 and compute["seconds_per_decision"] > 0
    assert 4 * 2 * 8 < compute["slots_per_decision"] <= 4 * (2 * 48 + 8)  # candidates, their tails, the seed


def test_the_rollout_planner_on_the_true_future_improves_on_the_tour_and_the_causal_one_on_the_tour_too():
    env = UavBlsEnv(SMALL, batch_size=4, seed=0)
    tour = evaluate(env, make_baseline("tour", env), seed=11)[0]["eval/episode_reward"]
    settings = {"seed_policy": "tour", "horizon": 8, "samples": 16, "iterations": 2, "tail": 40, "noise_std": 0.3}
    hindsight = evaluate(env, make_baseline("mpc", env, **settings, hindsight=True), seed=11)[0]
    causal = evaluate(env, make_baseline("mpc", env, **settings), seed=11)[0]
    assert hindsight["eval/episode_reward"] > tour + 1.0  # measured +26.2 against +24.3
    assert causal["eval/episode_reward"] > tour  # measured +25.6


def test_a_trained_policy_can_seed_the_planner():
    env = UavBlsEnv(SMALL, batch_size=2, seed=0)
    greedy = make_baseline("greedy", env, power="full")  # any TensorDict policy stands for a trained one
    planner = make_baseline("mpc", env, seed_policy=greedy, horizon=4, samples=4, iterations=1, elites=2)
    result = evaluate(env, planner, seed=3)[0]
    assert planner.settings.seed_policy == "custom" and result["eval/episode_reward"] == result["eval/episode_reward"]


def test_the_reward_bound_is_above_every_policy_and_exact_where_it_can_be():
    from uavbls.envs.config import RewardConfig
    from uavbls.policies.scoring import reward_upper_bound

    env = UavBlsEnv(SMALL, batch_size=4, seed=0)
    for policy in (make_baseline("tour", env), make_baseline("mpc", env, horizon=6, samples=8, hindsight=True)):
        _, per_episode, _ = evaluate(env, policy, seed=11)
        bound = reward_upper_bound(SMALL, torch.tensor(per_episode["generated_bits"]))
        assert torch.all(torch.tensor(per_episode["episode_reward"], dtype=torch.float64) < bound)
    # Without the energy term the bound is T·γ + β·(generated data)/D_ref, whatever the UAV does.
    free = EnvConfig(n_sensors=5, horizon_slots=40, reward=RewardConfig(alpha=0.0, beta=2.0, gamma=0.5))
    generated = torch.tensor([1e6, 3e6])
    assert reward_upper_bound(free, generated).tolist() == pytest.approx([40 * 0.5 + 2.0, 40 * 0.5 + 6.0])


def test_the_planner_is_one_flag_away_in_every_reference_table():
    from uavbls.policies.scoring import reference_summaries

    env = UavBlsEnv(EnvConfig(n_sensors=4, horizon_slots=6), batch_size=2, seed=0)
    assert "mpc" not in reference_summaries(env, seed=1)
    with_planner = reference_summaries(env, seed=1, planner=True)
    assert {"random", "greedy_full", "tour", "mpc"} == set(with_planner)
