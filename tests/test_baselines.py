"""Non-learning baselines: each does what its name says, runs through ``evaluate``, and the
planned ones collect more than acting at random."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

from uavbls.envs import EnvConfig, UavBlsEnv
from uavbls.envs.config import TrafficConfig, UavConfig
from uavbls.policies.baselines import (
    BASELINES,
    GreedyPolicy,
    cruise_speed_m_s,
    horizontal_coverage_m,
    min_power_speed_m_s,
    plan_tour,
    tour_length_m,
)
from uavbls.policies.registry import make_baseline
from uavbls.policies.scoring import evaluate, rollout

torch.set_num_threads(1)


def positions(env: UavBlsEnv, trajectory) -> torch.Tensor:
    """(B, T + 1, 2) UAV path including the start."""
    path = trajectory["next", "uav_position"]
    return torch.cat([env._start_m.expand(path.shape[0], 1, 2), path], dim=1)


def test_min_power_speed_minimises_the_propulsion_power():
    uav = UavConfig()
    speed = min_power_speed_m_s(uav)
    assert 9.5 < speed < 11.0  # ≈ 10.2 m/s for Zeng et al.'s rotary-wing UAV
    from uavbls.envs import physics

    power = physics.rotary_wing_power_W(
        torch.tensor([speed - 1.0, speed, speed + 1.0], dtype=torch.float64), **uav.propulsion_kwargs()
    )
    assert power[1] < power[0] and power[1] < power[2]
    assert cruise_speed_m_s(EnvConfig()) == pytest.approx(min(speed, 10.0))  # capped by x_max, y_max


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_every_baseline_acts_in_bounds_and_evaluates_to_finite_metrics(name):
    env = UavBlsEnv(EnvConfig(n_sensors=6, horizon_slots=40), batch_size=3, seed=1)
    policy = make_baseline(name, env)
    trajectory = rollout(env, policy, seed=3)
    action = trajectory["action"]
    assert action.shape == (3, 40, 3)
    assert torch.isfinite(action).all() and action.abs().max() <= 1.0
    summary, per_episode, record = evaluate(env, policy, seed=3)
    assert all(math.isfinite(v) for v in summary.values())
    assert len(per_episode["data_bits"]) == 3 and len(record["uav_position_m"]) == 41


def test_unknown_baseline_is_refused_with_the_choices():
    env = UavBlsEnv(EnvConfig(n_sensors=2), batch_size=1)
    with pytest.raises(ValueError, match="greedy"):
        make_baseline("oracle", env)


def test_hover_never_moves_and_radiates_full_power():
    env = UavBlsEnv(EnvConfig(n_sensors=5, horizon_slots=30), batch_size=2)
    trajectory = rollout(env, make_baseline("hover", env), seed=0)
    assert torch.equal(trajectory["next", "uav_position"], env._start_m.expand(2, 30, 2))
    assert torch.allclose(trajectory["next", "tx_power_W"], torch.full((2, 30), env.config.uav.tx_power_max_W))


@pytest.mark.parametrize("pattern", ["lawnmower", "circle"])
def test_sweep_stays_in_the_area_at_the_min_power_speed(pattern):
    env = UavBlsEnv(EnvConfig(horizon_slots=300), batch_size=2)
    trajectory = rollout(env, make_baseline("sweep", env, pattern=pattern), seed=0)
    path = positions(env, trajectory)
    assert (path >= 0).all() and (path <= env._area_m).all()
    assert trajectory["next", "out_of_area"].sum() == 0
    speed = torch.linalg.vector_norm(path[:, 1:] - path[:, :-1], dim=-1) / env.config.slot_s
    target = cruise_speed_m_s(env.config)
    assert speed.mean().item() == pytest.approx(target, rel=0.03)  # corners shorten a few steps slightly
    assert speed.max().item() <= target + 1e-3


def test_lawnmower_lanes_cover_the_whole_area():
    config = EnvConfig()
    env = UavBlsEnv(config, batch_size=1)
    trajectory = rollout(env, make_baseline("sweep", env), seed=0)
    path = positions(env, trajectory)[0]
    grid = torch.stack(
        torch.meshgrid(torch.linspace(0, 400, 41), torch.linspace(0, 400, 41), indexing="ij"), -1
    ).reshape(-1, 2)
    nearest = torch.cdist(grid, path).min(dim=1).values
    # every ground point comes within the coverage radius (plus the corner cut of a diagonal)
    assert nearest.max().item() <= horizontal_coverage_m(config) * math.sqrt(2)


def greedy_with_one_loaded_sensor(target: str):
    """One sensor far from the start holds (lots of) data and no data ever arrives elsewhere."""
    sensors = [[300.0, 320.0], [60.0, 350.0], [350.0, 40.0], [20.0, 20.0]]
    config = EnvConfig(
        n_sensors=4, horizon_slots=200, sensor_positions_m=sensors, traffic=TrafficConfig(arrival_probability=0.0)
    )
    env = UavBlsEnv(config, batch_size=2)
    policy = GreedyPolicy(env, target=target)
    td = env.reset()
    env.queue_bits[:, 0] = 1e12  # far more than can be collected in the episode
    td["observation"] = env._observation()
    td["pending_bits"] = env.queue_bits.clone()
    xy, powers = [], []
    for _ in range(60):
        td = env.step(policy(td))
        xy.append(td["next", "uav_position"])
        powers.append(td["next", "tx_power_W"])
        td = step_mdp(td, keep_other=True)
    return env, torch.stack(xy, 1), torch.stack(powers, 1), sensors[0]


@pytest.mark.parametrize("target", ["nearest", "most_data"])
def test_greedy_reaches_the_sensor_holding_data_and_hovers_over_it(target):
    env, path, power, goal = greedy_with_one_loaded_sensor(target)
    goal = torch.tensor(goal)
    distance = torch.linalg.vector_norm(path - goal, dim=-1)
    assert distance[:, -1].max() < 2.0
    arrival = int((distance[0] < 2.0).nonzero()[0])
    assert (distance[:, arrival:] < 2.0).all(), "it overshoots or leaves the target"
    # 200 m / 10 m/s ≈ 28 slots: it flies straight at the cruise speed
    assert arrival <= math.ceil(torch.linalg.vector_norm(goal - env._start_m).item() / cruise_speed_m_s(env.config)) + 1
    # hovering straight above: the served sensor is at the altitude, so P_w = P_min (4π z)² / λ²
    wpt = env.config.wpt
    expected = wpt.sensitivity_W * (4 * math.pi * env.config.area.altitude_m) ** 2 / wpt.wavelength_m**2
    assert power[:, -1] == pytest.approx(torch.full((2,), expected), rel=0.01)


def test_greedy_cover_power_just_reaches_the_farthest_served_sensor():
    from uavbls.envs import physics

    env = UavBlsEnv(EnvConfig(n_sensors=3), batch_size=1)
    policy = GreedyPolicy(env)
    uav = torch.tensor([[100.0, 100.0]])
    sensors = torch.tensor([[[100.0, 100.0], [140.0, 100.0], [300.0, 300.0]]])  # the last one is out of range
    served = torch.ones(1, 3, dtype=torch.bool)
    power = policy.cover_power_W(uav, sensors, served)
    wpt = env.config.wpt
    received = physics.friis_received_power_W(
        power, torch.tensor(math.hypot(40.0, 50.0)), wavelength_m=wpt.wavelength_m
    )
    assert received.item() == pytest.approx(wpt.sensitivity_W, rel=0.01) and received.item() >= wpt.sensitivity_W
    assert (
        policy.cover_power_W(uav, sensors, torch.zeros(1, 3, dtype=torch.bool)).item() == env.config.uav.tx_power_min_W
    )


def test_tour_plan_is_short():
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 400, size=(12, 2))
    order = plan_tour(points, np.array([100.0, 100.0]))
    assert sorted(order) == list(range(12))
    # no two edges of a 2-opt tour can be swapped for a shorter pair
    n = len(order)
    for i in range(n):
        for j in range(i + 2, n):
            trial = order[: i + 1] + order[i + 1 : j + 1][::-1] + order[j + 1 :]
            assert tour_length_m(points, trial) >= tour_length_m(points, order) - 1e-6
    square = np.array([[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]])
    assert tour_length_m(square, plan_tour(square, np.zeros(2))) == pytest.approx(40.0)


def test_tour_visits_every_sensor():
    config = EnvConfig(horizon_slots=400)
    env = UavBlsEnv(config, batch_size=2)
    policy = make_baseline("tour", env)
    trajectory = rollout(env, policy, seed=0)
    path = positions(env, trajectory)
    closest = torch.cdist(path, env.sensor_layout_m.expand(2, -1, -1)).min(dim=1).values
    assert (closest <= horizontal_coverage_m(config)).all(), closest
    assert (trajectory["next", "collected_bits"].sum(1) > 0).all(), "some sensor was never served"


def test_tour_plans_each_rows_own_map_on_resampled_layouts():
    """On env.layout=resample every row plans a tour of the map it observes, and visits all of it."""
    config = EnvConfig(n_sensors=6, layout="resample", horizon_slots=300)
    env = UavBlsEnv(config, batch_size=3, seed=0)
    policy = make_baseline("tour", env)
    trajectory = rollout(env, policy, seed=5)
    maps = trajectory["observation"][:, 0, env.layout.sensors].unflatten(-1, (6, 2)) * policy.area_m
    assert not torch.allclose(maps[0], maps[1]), "the rows should hold different maps"
    start = env.start_m.double().numpy()
    for row in range(3):
        # The row's tour is the planner's tour of its own map, computed here from the positions.
        expected = plan_tour(maps[row].double().numpy(), start)
        assert trajectory[row, 0]["baseline", "tour_order"].tolist() == expected
    path = positions(env, trajectory)
    closest = torch.cdist(path, maps).min(dim=1).values
    assert (closest <= horizontal_coverage_m(config)).all(), closest


def test_random_policy_is_reproducible_from_its_seed():
    env = UavBlsEnv(EnvConfig(n_sensors=3, horizon_slots=10), batch_size=2)
    td = TensorDict({"observation": torch.zeros(2, env.layout.size)}, batch_size=[2])
    first = make_baseline("random", env, seed=4)(td.clone())["action"]
    again = make_baseline("random", env, seed=4)(td.clone())["action"]
    assert torch.equal(first, again) and first.abs().max() <= 1


@pytest.mark.parametrize("name", ["greedy", "tour"])
def test_planned_baselines_collect_more_data_than_random_on_the_default_scenario(name):
    env = UavBlsEnv(EnvConfig(), batch_size=8)
    random_summary, _, _ = evaluate(env, make_baseline("random", env, seed=0), seed=11)
    summary, _, _ = evaluate(env, make_baseline(name, env), seed=11)
    assert summary["eval/data_bits"] > 1.5 * random_summary["eval/data_bits"]


def test_reference_summaries_are_seeded_and_name_the_policies():
    from uavbls.policies.scoring import reference_summaries

    env = UavBlsEnv(EnvConfig(), batch_size=4, seed=0)
    first = reference_summaries(env, seed=11)
    torch.manual_seed(12345)  # whatever the global stream did before, the references act the same
    torch.rand(1000)
    second = reference_summaries(env, seed=11)
    assert first == second and sorted(first) == ["greedy_full", "random", "tour"]
    assert (
        first["tour"]["eval/episode_reward"]
        > first["greedy_full"]["eval/episode_reward"]
        > first["random"]["eval/episode_reward"]
    )
    resampled = reference_summaries(UavBlsEnv(EnvConfig(layout="resample"), batch_size=2, seed=0), seed=11)
    assert resampled["tour"]["eval/episode_reward"] > resampled["random"]["eval/episode_reward"]
