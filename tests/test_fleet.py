"""The fleet simulator (uavbls.envs.fleet): K = 1 is the single-UAV env bit for bit, TorchRL's
multi-agent specs hold, and each fleet rule matches a computation written here from docs/fleet.md."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from uavbls.envs import physics
from uavbls.envs.config import ChannelConfig, ConfigError, EnvConfig, FleetConfig
from uavbls.envs.fleet import FleetEnv, start_positions_m
from uavbls.envs.uav_bls import UavBlsEnv


def random_actions(steps: int, batch: int, k: int, seed: int = 0) -> list[torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return [torch.rand(batch, k, 3, generator=generator) * 2.4 - 1.2 for _ in range(steps)]  # some outside [-1, 1]


@pytest.mark.parametrize("observation", ["rich", "paper"])
@pytest.mark.parametrize("access", ["ofdma", "tdma", "noma"])
@pytest.mark.parametrize("fading", ["expected", "sampled"])
def test_one_uav_fleet_is_the_single_uav_env_bit_for_bit(observation, access, fading):
    config = EnvConfig(observation=observation, layout="resample", channel=ChannelConfig(access=access, fading=fading))
    single, fleet = UavBlsEnv(config, batch_size=5, seed=7), FleetEnv(config, batch_size=5, seed=7)
    td_single, td_fleet = single.reset(), fleet.reset()
    assert torch.equal(td_single["observation"], td_fleet["agents", "observation"][:, 0])
    for action in random_actions(80, 5, 1):
        td_single = single.step(td_single.set("action", action[:, 0]))["next"]
        td_fleet = fleet.step(td_fleet.set(("agents", "action"), action))["next"]
        assert torch.equal(td_single["observation"], td_fleet["agents", "observation"][:, 0])
        assert torch.equal(td_single["reward"], td_fleet["agents", "reward"][:, 0])
        assert torch.equal(td_single["uav_position"], td_fleet["uav_position"][:, 0])
        for key in td_single.keys():
            if key not in ("observation", "reward", "uav_position"):
                assert torch.equal(td_single[key], td_fleet[key]), key


@pytest.mark.parametrize("k", [1, 2, 4])
def test_multi_agent_specs(k):
    env = FleetEnv(EnvConfig(n_uavs=k, n_sensors=6, horizon_slots=5), batch_size=3, seed=0)
    check_env_specs(env)
    assert env.group_map == {"agents": [f"uav_{i}" for i in range(k)]}
    assert env.action_keys == [("agents", "action")] and env.reward_keys == [("agents", "reward")]
    rollout = env.rollout(5)
    assert rollout["agents", "observation"].shape == (3, 5, k, env.layout.size)
    assert env.layout.size == 2 + 5 * 6 + 1 + 2 * (k - 1)
    assert rollout["next", "done"][:, -1].all() and not rollout["next", "done"][:, :-1].any()


def test_default_starts_turn_the_paper_start_about_the_centre():
    # 400 m square, paper start (100, 100): the four corners' quarter points in turn
    starts = start_positions_m(EnvConfig(n_uavs=4))
    np.testing.assert_allclose(starts, [[100, 100], [300, 100], [300, 300], [100, 300]], atol=1e-9)
    assert start_positions_m(EnvConfig(n_uavs=1)) == [[100.0, 100.0]]
    explicit = EnvConfig(n_uavs=2, fleet=FleetConfig(start_positions_m=[[0, 0], [400, 400]]))
    env = FleetEnv(explicit, batch_size=2)
    assert env.reset()["uav_position"].tolist() == [[[0.0, 0.0], [400.0, 400.0]]] * 2


def numpy_harvested_W(received_W: np.ndarray, config: EnvConfig) -> np.ndarray:
    """Eq. 2 written out: zero below P_min, η(P) P with η a polynomial in dBm, saturated at P_max."""
    wpt = config.wpt
    clipped = np.minimum(received_W, wpt.saturation_W)
    dbm = 10 * np.log10(np.maximum(clipped, 1e-30) * 1e3)
    eta = sum(c * dbm**i for i, c in enumerate(wpt.efficiency_poly_dBm))
    return np.where(received_W >= wpt.sensitivity_W, eta * clipped, 0.0)


def test_rectifier_sees_the_sum_of_both_uavs_power():
    config = EnvConfig(
        n_uavs=2,
        n_sensors=3,
        sensor_positions_m=[[150.0, 200.0], [170.0, 200.0], [390.0, 390.0]],
        fleet=FleetConfig(start_positions_m=[[130.0, 200.0], [190.0, 200.0]]),
    )
    env = FleetEnv(config, batch_size=1, seed=0)
    td = env.reset()
    power = torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, 0.2]]])  # hover; two transmit powers
    out = env.step(td.set(("agents", "action"), power))["next"]
    uav = config.uav
    tx = uav.tx_power_min_W + np.array([2.0, 1.2]) / 2 * (uav.tx_power_max_W - uav.tx_power_min_W)
    uavs = np.array([[130.0, 200.0], [190.0, 200.0]])
    sensors = np.array(config.sensor_positions_m)
    dist = np.sqrt(((sensors[None] - uavs[:, None]) ** 2).sum(-1) + config.area.altitude_m**2)  # [K, N]
    wpt = config.wpt
    gains = 10 ** ((wpt.gain_tx_dBi + wpt.gain_rx_dBi) / 10)
    received = tx[:, None] * gains * wpt.wavelength_m**2 / ((4 * math.pi) ** 2 * dist**wpt.path_loss_exponent)
    total = (received * (dist <= config.coverage_m)).sum(0)
    expected = numpy_harvested_W(total, config)
    assert expected[0] > 0 and expected[2] == 0.0  # the far sensor is out of both UAVs' range
    np.testing.assert_allclose(out["harvested_power_W"][0].numpy(), expected, rtol=1e-5)
    # the rectifier is non-linear: the sum's output is not the sum of each UAV's output
    separate = numpy_harvested_W(received[0], config) + numpy_harvested_W(received[1], config)
    assert not np.allclose(separate[:2], expected[:2], rtol=1e-3)


def test_each_sensor_uploads_to_its_strongest_uav_only():
    gain = torch.tensor([[[3.0, 1.0, 5.0, 2.0], [2.0, 4.0, 5.0, 9.0]]])
    in_range = torch.tensor([[[True, True, True, True], [True, True, True, False]]])
    chosen = physics.strongest_association(gain, in_range)
    # sensor 0: UAV 0 (3 > 2); 1: UAV 1; 2: a tie goes to the lower index; 3: UAV 1 is out of range
    assert chosen.tolist() == [[[True, False, True, True], [False, True, False, False]]]
    nobody = physics.strongest_association(gain, torch.zeros_like(in_range))
    assert not nobody.any()
    # many sensors, four UAVs, ties: numpy's argmax (the first maximum) picks the same UAV
    generator = torch.Generator().manual_seed(0)
    gain = torch.randint(0, 3, (64, 4, 30), generator=generator).float()
    in_range = torch.rand(64, 4, 30, generator=generator) < 0.7
    masked = np.where(in_range.numpy(), gain.numpy(), -1.0)
    expected = np.zeros(masked.shape, dtype=bool)
    np.put_along_axis(expected, masked.argmax(axis=1)[:, None, :], True, axis=1)
    chosen = physics.strongest_association(gain, in_range)
    np.testing.assert_array_equal(chosen.numpy(), expected & in_range.numpy())


def test_collisions_flag_both_uavs_closer_than_the_separation():
    xy = torch.tensor([[[0.0, 0.0], [6.0, 8.0], [100.0, 100.0]]])  # 10 m apart, and a third far away
    assert physics.collisions(xy, 10.5).tolist() == [[True, True, False]]
    assert physics.collisions(xy, 10.0).tolist() == [[False, False, False]]  # strictly closer


def fleet_of_two(reward: str, **fleet) -> tuple[FleetEnv, EnvConfig]:
    config = EnvConfig(
        n_uavs=2,
        n_sensors=4,
        sensor_positions_m=[[60.0, 60.0], [80.0, 60.0], [340.0, 340.0], [320.0, 340.0]],
        fleet=FleetConfig(start_positions_m=[[70.0, 60.0], [330.0, 340.0]], reward=reward, **fleet),
    )
    return FleetEnv(config, batch_size=2, seed=1), config


def run(env: FleetEnv, steps: int, action: torch.Tensor) -> list:
    td, outs = env.reset(), []
    for _ in range(steps):
        td = env.step(td.set(("agents", "action"), action.expand(2, 2, 3)))["next"]
        outs.append(td)
    return outs


def test_team_reward_is_the_papers_terms_over_the_fleet():
    env, config = fleet_of_two("team")
    hover_full = torch.tensor([0.0, 0.0, 1.0])
    for out in run(env, 30, hover_full):
        rw = config.reward
        expected = (
            -rw.alpha * out["agents", "energy_J"].sum(-1) / config.energy_ref_J
            + rw.beta * out["data_bits"] / rw.data_ref_bits
            + rw.gamma * out["fairness"]
        )
        torch.testing.assert_close(out["agents", "reward"][..., 0], expected.unsqueeze(-1).expand(2, 2))
        # each UAV collects only from the sensors under it; the fleet's data is their sum
        torch.testing.assert_close(out["agents", "data_bits"].sum(-1), out["data_bits"])
        assert torch.equal(out["energy_J"], out["agents", "energy_J"].sum(-1))
    assert (out["collected_bits"] > 0).any()


def test_individual_rewards_count_each_uavs_own_data_and_energy():
    env, config = fleet_of_two("individual")
    for out in run(env, 30, torch.tensor([0.0, 0.0, 1.0])):
        rw = config.reward
        expected = (
            -rw.alpha * out["agents", "energy_J"] / config.energy_ref_J
            + rw.beta * out["agents", "data_bits"] / rw.data_ref_bits
            + rw.gamma * out["fairness"].unsqueeze(-1)
        )
        torch.testing.assert_close(out["agents", "reward"][..., 0], expected)


def test_a_collision_costs_each_uav_its_penalty():
    env, _ = fleet_of_two("team", min_separation_m=1000.0, collision_penalty=-2.5)
    out = run(env, 1, torch.tensor([0.0, 0.0, -1.0]))[0]
    assert out["agents", "collision"].tolist() == [[1.0, 1.0]] * 2 and out["collisions"].tolist() == [2.0, 2.0]
    calm, _ = fleet_of_two("team", min_separation_m=1000.0, collision_penalty=0.0)
    calm_out = run(calm, 1, torch.tensor([0.0, 0.0, -1.0]))[0]
    torch.testing.assert_close(out["agents", "reward"], calm_out["agents", "reward"] - 5.0)


def test_save_and_load_state_replays_the_fleet():
    env = FleetEnv(EnvConfig(n_uavs=3, channel=ChannelConfig(fading="sampled")), batch_size=4, seed=2)
    td = env.reset()
    actions = random_actions(20, 4, 3, seed=5)
    for action in actions[:5]:
        td = env.step(td.set(("agents", "action"), action))["next"]
    state = env.save_state()
    first = [env.step(td.clone().set(("agents", "action"), a))["next"] for a in actions[5:8]]
    env.load_state(state)
    second = [env.step(td.clone().set(("agents", "action"), a))["next"] for a in actions[5:8]]
    for a, b in zip(first, second, strict=True):
        assert torch.equal(a["agents", "reward"], b["agents", "reward"])


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"n_uavs": 0}, "env.n_uavs"),
        ({"n_uavs": 2, "fleet": FleetConfig(start_positions_m=[[0.0, 0.0]])}, "env.fleet.start_positions_m"),
        ({"n_uavs": 1, "fleet": FleetConfig(start_positions_m=[[900.0, 0.0]])}, "env.fleet.start_positions_m"),
    ],
)
def test_bad_fleet_config_names_the_field(overrides, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        EnvConfig(**overrides)


def test_bad_fleet_settings_name_the_field():
    with pytest.raises(ConfigError, match=r"env\.fleet\.collision_penalty"):
        FleetConfig(collision_penalty=1.0)
    with pytest.raises(ConfigError, match=r"env\.fleet\.min_separation_m"):
        FleetConfig(min_separation_m=-1.0)


# ------------------------------------------------------------------ fleet baselines


def test_one_uav_fleet_baselines_fly_the_single_baselines_exactly():
    from uavbls.policies.fleet import make_fleet_baseline
    from uavbls.policies.registry import make_baseline
    from uavbls.policies.scoring import rollout

    config = EnvConfig(n_sensors=8, horizon_slots=60, layout="resample")
    single, fleet = UavBlsEnv(config, batch_size=3), FleetEnv(config, batch_size=3)
    for name, kwargs in (("tour", {}), ("greedy", {"power": "full"})):
        one = rollout(single, make_baseline(name, single, **kwargs), seed=11)
        many = rollout(fleet, make_fleet_baseline(name, fleet), seed=11)
        assert torch.equal(one["action"], many["agents", "action"][:, :, 0]), name
        assert torch.equal(one["next", "reward"], many["next", "agents", "reward"][:, :, 0]), name


def test_balanced_partition_gives_every_sensor_to_one_uav():
    from uavbls.policies.fleet import balanced_partition

    rng = np.random.default_rng(0)
    for n, k in ((20, 3), (7, 4), (3, 5)):
        points = rng.uniform(0, 400, size=(n, 2))
        starts = np.array(start_positions_m(EnvConfig(n_uavs=k)))
        groups = balanced_partition(points, starts, np.array([200.0, 200.0]))
        assert sorted(i for g in groups for i in g) == list(range(n))
        assert max(map(len, groups)) - min(map(len, groups)) <= 1


def test_split_tour_uavs_visit_disjoint_sensors_and_claimed_greedy_never_shares_a_target():
    from uavbls.policies.fleet import make_fleet_baseline
    from uavbls.policies.scoring import rollout

    config = EnvConfig(n_sensors=12, n_uavs=3, horizon_slots=120)
    env = FleetEnv(config, batch_size=2)
    trajectory = rollout(env, make_fleet_baseline("tour", env), seed=3)
    sensors = env.sensor_xy_m[0]
    visited = [set() for _ in range(3)]
    for t in range(120):
        for k in range(3):
            here = torch.linalg.vector_norm(sensors - trajectory["next", "uav_position"][0, t, k], dim=-1) < 0.5
            visited[k] |= set(torch.nonzero(here).flatten().tolist())
    assert all(visited) and not (visited[0] & visited[1] or visited[0] & visited[2] or visited[1] & visited[2])
    greedy = make_fleet_baseline("greedy", env)
    td = env.reset()
    for _ in range(40):
        td = greedy(td)
        positions = env.uav_xy_m.clone()
        td = env.step(td)["next"]
        # the UAVs head for distinct sensors: no two end a move on the same one
        arrived = [torch.linalg.vector_norm(sensors - env.uav_xy_m[0, k], dim=-1).argmin() for k in range(3)]
        on_sensor = [
            bool(torch.linalg.vector_norm(sensors[i] - env.uav_xy_m[0, k]) < 0.5) for k, i in enumerate(arrived)
        ]
        hovering = [bool(torch.equal(positions[0, k], env.uav_xy_m[0, k])) for k in range(3)]
        targets = [int(i) for i, on, still in zip(arrived, on_sensor, hovering, strict=True) if on and not still]
        assert len(targets) == len(set(targets))


def test_the_bound_of_a_fleet_charges_every_uav_its_least_energy():
    from uavbls.policies.scoring import reward_upper_bound

    generated = torch.tensor([4e8])
    one, three = reward_upper_bound(EnvConfig(), generated), reward_upper_bound(EnvConfig(n_uavs=3), generated)
    # the same data and fairness; two more UAVs' least energy a slot, over the episode
    config = EnvConfig()
    speeds = np.linspace(0, math.hypot(config.uav.max_move_x_m, config.uav.max_move_y_m), 100_001)
    least = min(float(physics.rotary_wing_power_W(torch.tensor(speeds), **config.uav.propulsion_kwargs()).min()), 1e9)
    per_uav = (least + config.uav.tx_power_min_W) * config.slot_s / config.energy_ref_J * config.horizon_slots
    np.testing.assert_allclose(float(one - three), 2 * per_uav, rtol=1e-6)


# ------------------------------------------------------------------ the planner over the joint action

FLEET_SMALL = EnvConfig(n_sensors=6, n_uavs=2, horizon_slots=40)


def test_the_one_uav_fleet_planner_plans_exactly_as_the_single_uav_planner():
    from uavbls.policies.registry import make_baseline
    from uavbls.policies.scoring import rollout

    config = EnvConfig(n_sensors=6, horizon_slots=25, layout="resample")
    single, fleet = UavBlsEnv(config, batch_size=2), FleetEnv(config, batch_size=2)
    settings = {"horizon": 5, "samples": 6, "elites": 2}
    for seed_policy in (None, "tour"):
        one = rollout(single, make_baseline("mpc", single, seed_policy=seed_policy, **settings), seed=4)
        many = rollout(fleet, make_baseline("mpc", fleet, seed_policy=seed_policy, **settings), seed=4)
        assert torch.equal(one["action"], many["agents", "action"][:, :, 0]), seed_policy
        assert torch.equal(one["next", "reward"], many["next", "agents", "reward"][:, :, 0]), seed_policy


def test_the_fleet_planner_on_the_true_future_with_only_the_split_tour_to_choose_flies_the_split_tour():
    """Its planning fleet simulates the evaluated episodes exactly: with hindsight, no noise and the
    split Tour carrying every candidate to the end, the joint plan is the split Tour's own."""
    from uavbls.policies.registry import make_baseline
    from uavbls.policies.scoring import rollout

    env = FleetEnv(FLEET_SMALL, batch_size=3, seed=0)
    tour = rollout(env, make_baseline("tour", env), seed=11)
    planner = make_baseline(
        "mpc",
        env,
        seed_policy="tour",
        horizon=6,
        samples=2,
        iterations=1,
        elites=1,
        noise_std=0.0,
        tail=40,
        hindsight=True,
    )
    planned = rollout(env, planner, seed=11)
    assert planned["agents", "action"].shape == tour["agents", "action"].shape == (3, 40, 2, 3)
    torch.testing.assert_close(planned["agents", "action"], tour["agents", "action"])
    torch.testing.assert_close(planned["next", "agents", "reward"], tour["next", "agents", "reward"])


def test_the_fleet_rollout_planner_on_the_true_future_improves_on_the_split_tour():
    from uavbls.policies.registry import make_baseline
    from uavbls.policies.scoring import evaluate

    env = FleetEnv(FLEET_SMALL, batch_size=3, seed=0)
    tour = evaluate(env, make_baseline("tour", env), seed=11)[1]["episode_reward"]
    settings = {"seed_policy": "tour", "horizon": 6, "samples": 12, "iterations": 2, "tail": 40, "noise_std": 0.3}
    planned = evaluate(env, make_baseline("mpc", env, **settings, hindsight=True), seed=11)[1]["episode_reward"]
    # the rollout algorithm on the true future never does worse than its base policy, episode by episode
    assert all(p >= t - 1e-3 for p, t in zip(planned, tour, strict=True)) and sum(planned) > sum(tour) + 1.0


def test_the_planner_is_in_a_fleets_reference_table_on_request():
    from uavbls.policies.scoring import reference_summaries

    env = FleetEnv(EnvConfig(n_sensors=4, n_uavs=2, horizon_slots=6), batch_size=2, seed=0)
    assert set(reference_summaries(env, seed=1)) == {"random", "greedy_full", "tour"}
    assert set(reference_summaries(env, seed=1, planner=True)) == {"random", "greedy_full", "tour", "mpc"}


# ------------------------------------------------------------------ fleet learners through the CLI


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["mappo", "ippo", "masac", "isac", "masac-performer"])
def test_a_fleet_learner_trains_and_is_evaluated_through_the_cli(tmp_path, algo):
    import json

    from conftest import REPO, run_cli, tiny_overrides

    algo, _, actor = algo.partition("-")
    actor_args = ["model.actor=performer", "model.tokens=sensors"] if actor else []
    run_dir = tmp_path / "run"
    args = [*tiny_overrides(algo), *actor_args, "env.n_uavs=2", "train.plots=true", f"hydra.run.dir={run_dir}"]
    result = run_cli("uavbls.train", args, cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((run_dir / "eval_summary.json").read_text())
    assert summary["algo"] == algo and set(summary["reference_policies"]) == {"random", "greedy_full", "tour"}
    assert summary["actor"] == (actor or "mlp")
    assert len(summary["trajectory"]["uav_position_m"][0]) == 2  # both UAVs' paths are recorded
    assert (run_dir / "plots" / "trajectory.png").exists()
    again = run_cli("uavbls.evaluate", [f"run_dir={run_dir}", "episodes=2", "seed=5"], cwd=REPO)
    assert again.returncode == 0, again.stderr[-3000:]
    if algo == "mappo":  # its MLPs read the other UAVs as a fixed-width vector: another K is refused by name
        other = run_cli("uavbls.evaluate", [f"run_dir={run_dir}", "episodes=2", "env.n_uavs=3"], cwd=REPO)
        assert other.returncode != 0 and "Traceback" not in other.stderr
        assert "env.n_uavs=3 differs from env.n_uavs=2" in other.stderr, other.stderr[-2000:]
        assert not (run_dir / "evaluation_n_uavs=3").exists()


def test_a_single_uav_learner_refuses_a_fleet_by_name(compose_config):
    from uavbls.config.schema import to_config
    from uavbls.training.builders import resolve_choices

    config = to_config(compose_config(["algo=sac_pp", "env.n_uavs=3"]))
    with pytest.raises(ConfigError, match=r"env\.n_uavs=3 is invalid for algo=sac_pp: .*algo=mappo\|ippo"):
        resolve_choices(config)


def test_the_fleet_learners_refuse_what_their_replay_cannot_do_by_name(compose_config):
    from uavbls.config.schema import to_config
    from uavbls.training.builders import resolve_choices

    config = to_config(compose_config(["algo=mappo", "replay=prioritized"]))
    with pytest.raises(ConfigError, match=r"replay\.kind='prioritized' is invalid for algo=mappo: it is on-policy"):
        resolve_choices(config)


def test_the_fleet_sac_on_prioritized_replay_stores_each_transitions_largest_uav_td_error(compose_config):
    from conftest import tiny_overrides

    from uavbls.config.schema import to_config
    from uavbls.training.builders import make_agent, make_collector, make_env, resolve_choices

    config = to_config(compose_config([*tiny_overrides("masac"), "env.n_uavs=3", "replay=prioritized"]))
    choices = resolve_choices(config)
    env = make_env(config, choices, batch_size=config.train.n_envs, device=torch.device("cpu"), seed=0)
    agent = make_agent(config, choices, env, torch.device("cpu"))
    collector = make_collector(config, env, agent, torch.device("cpu"))
    for i, batch in enumerate(collector):
        agent.store(batch)
        if i == 2:
            break
    collector.shutdown()
    stored = []
    agent.buffer.update_tensordict_priority = lambda sample: stored.append(sample.get("td_error").clone())
    sample = agent.buffer.sample()
    agent.buffer.sample = lambda: sample
    written, update = [], agent.update
    agent.update = lambda s: (update(s), written.append(s.get("td_error").clone()))[0]
    agent.gradient_step()
    per_uav = written[0]  # what SACLoss wrote: one TD error per UAV
    assert sample.get("priority_weight").shape == (config.algo.batch_size, 3)  # each UAV's loss weighted
    assert per_uav.shape[:2] == (config.algo.batch_size, 3) and stored[0].shape == (config.algo.batch_size,)
    torch.testing.assert_close(stored[0], per_uav.reshape(config.algo.batch_size, -1).max(dim=1).values)


def fleet_batch(agent, steps: int, start: int, episode_end: int | None):
    """Two envs × ``steps`` slots from slot ``start`` of a fleet of two: UAV k earns (k + 1) · t
    in slot t, so each UAV's n-step sum is told apart; the episode ends after slot ``episode_end``."""
    k, width = agent.n_agents, agent.layout.size
    t = torch.arange(start, start + steps, dtype=torch.float32).expand(2, steps)
    done = (t == episode_end).unsqueeze(-1) if episode_end is not None else torch.zeros(2, steps, 1, dtype=torch.bool)
    obs = t.reshape(2, steps, 1, 1).expand(2, steps, k, width) / 100
    reward = t.reshape(2, steps, 1, 1) * torch.arange(1, k + 1, dtype=torch.float32).reshape(1, 1, k, 1)
    agents = {"observation": obs.clone(), "action": torch.zeros(2, steps, k, 3)}
    return TensorDict(
        {
            "agents": agents,
            "next": {
                "agents": {"observation": obs + 0.01, "reward": reward},
                "done": done,
                "terminated": torch.zeros_like(done),
                "truncated": done.clone(),
            },
        },
        batch_size=[2, steps],
    )


def test_the_fleet_sac_sums_each_uavs_n_step_rewards_and_discounts_its_bootstrap_to_match(compose_config):
    from conftest import tiny_overrides

    from uavbls.algos.masac import STEPS_TO_NEXT_OBS
    from uavbls.config.schema import to_config
    from uavbls.training.builders import make_agent, make_env, resolve_choices

    gamma, n = 0.5, 3
    overrides = [*tiny_overrides("masac"), "env.n_uavs=2", f"algo.n_step={n}", f"algo.gamma={gamma}"]
    config = to_config(compose_config([*overrides, "algo.init_random_frames=1000000"]))
    choices = resolve_choices(config)
    env = make_env(config, choices, batch_size=2, device=torch.device("cpu"), seed=0)
    agent = make_agent(config, choices, env, torch.device("cpu"))
    agent.store(fleet_batch(agent, 6, 0, None))
    agent.store(fleet_batch(agent, 6, 6, episode_end=9))  # slots 10, 11 belong to the next episode
    assert agent.stored == agent.frames - 2 * n  # each env holds its last n steps back
    stored = agent.buffer.storage.get(torch.arange(agent.stored))
    env0 = torch.cat([torch.arange(0, 3), torch.arange(6, 12)])  # each store writes env 0's steps, then env 1's
    # by hand: R_t = Σ_j γ^j r_{t+j} over at most n slots, never past slot 9, for UAV k: (k + 1) times UAV 0's
    uav0 = [t + gamma * (t + 1) + gamma**2 * (t + 2) for t in range(8)] + [8 + gamma * 9]
    rewards = stored["next", "agents", "reward"][env0]
    for k in range(2):
        assert rewards[:, k, 0].tolist() == pytest.approx([(k + 1) * r for r in uav0])
    steps = stored[STEPS_TO_NEXT_OBS][env0]
    assert steps.shape == rewards.shape and steps[:, 0, 0].tolist() == [3] * 8 + [2]
    # the loss's bootstrap: r + γ^steps · (1 − terminated) · V(next), each UAV's own
    estimator = agent.loss_module.value_estimator
    sample = stored.clone()
    next_value = torch.randn(stored["next", "agents", "reward"].shape, generator=torch.Generator().manual_seed(0))
    sample.set(("next", estimator.tensor_keys.value), next_value)
    target = estimator.value_estimate(sample)
    alive = 1.0 - stored["next", "agents", "terminated"].float()
    expected = stored["next", "agents", "reward"] + gamma ** stored[STEPS_TO_NEXT_OBS].float() * alive * next_value
    torch.testing.assert_close(target, expected)
    agent.gradient_step()  # the loss takes the n-step batch as it is stored
    # the held-back steps travel with a checkpoint: a resumed fleet stores what the original stores
    resumed = make_agent(config, choices, env, torch.device("cpu"))
    resumed.load_state_dict(agent.state_dict())
    for copy in (agent, resumed):
        copy.store(fleet_batch(copy, 6, 12, None))
    fresh = resumed.buffer.storage.get(torch.arange(len(resumed.buffer)))["next", "agents", "reward"]
    torch.testing.assert_close(
        fresh, agent.buffer.storage.get(torch.arange(agent.stored))["next", "agents", "reward"][-len(fresh) :]
    )


# ------------------------------------------------------------------ the paper's Performer per UAV


def test_fleet_tokens_are_each_sensor_and_other_uav_relative_to_the_uav_then_itself():
    from uavbls.envs.uav_bls import ObservationLayout
    from uavbls.models.networks import FleetTokens

    layout = ObservationLayout(3, rich=False, n_uavs=3)
    own, sensors, flags, others = [0.5, 0.25], [0.1, 0.2, 0.9, 0.8, 0.5, 0.5], [1.0, 0.0, 1.0], [0.0, 1.0, 0.75, 0.5]
    observation = torch.tensor([own + sensors + flags + others])
    assert observation.shape[-1] == layout.size
    tokens = FleetTokens(layout)(observation)[0]  # (N + K, 3 + 2)
    expected = [
        [0.1 - 0.5, 0.2 - 0.25, 1.0, 0.0, 0.0],  # sensors: position relative to the UAV, flag, not a UAV
        [0.9 - 0.5, 0.8 - 0.25, 0.0, 0.0, 0.0],
        [0.5 - 0.5, 0.5 - 0.25, 1.0, 0.0, 0.0],
        [0.0 - 0.5, 1.0 - 0.25, 0.0, 0.0, 1.0],  # the other UAVs: relative position, "another UAV"
        [0.75 - 0.5, 0.5 - 0.25, 0.0, 0.0, 1.0],
        [0.5, 0.25, 0.0, 1.0, 0.0],  # itself, last: its position, "is UAV"
    ]
    torch.testing.assert_close(tokens, torch.tensor(expected))


def test_one_performer_policy_fits_a_fleet_of_any_size_over_any_number_of_sensors(compose_config):
    from uavbls.config.schema import to_config
    from uavbls.models.fleet import make_fleet_actor

    model = to_config(compose_config(["algo=masac", "model.actor=performer", "model.tokens=sensors"])).model
    actors = {}
    for k, n in ((1, 5), (2, 5), (3, 8)):
        env = FleetEnv(EnvConfig(n_sensors=n, n_uavs=k), batch_size=2)
        actors[k] = (make_fleet_actor(env.layout, env.action_spec, model, k, "performer"), env)
    trained = actors[2][0].state_dict()
    for actor, env in actors.values():
        actor.load_state_dict(trained)  # strict: every parameter has the same shape at every K and N
        action = actor(env.reset())["agents", "action"]
        assert action.shape == (2, env.n_uavs, 3) and bool(action.abs().max() <= 1.0)


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        (["model.critic=set"], r"model\.critic='set' is invalid for algo=masac: .*model\.critic=mlp"),
        (["algo.warmup_policy=sweep"], r"algo\.warmup_policy='sweep' is invalid for algo=masac: .*tour"),
    ],
)
def test_what_a_fleet_learner_cannot_do_is_refused_by_name(compose_config, overrides, named):
    from uavbls.config.schema import to_config
    from uavbls.training.builders import resolve_choices

    config = to_config(compose_config(["algo=masac", "env.n_uavs=2", *overrides]))
    with pytest.raises(ConfigError, match=named):
        resolve_choices(config)


def test_a_bad_planner_setting_of_the_fleet_study_is_refused_by_name():
    from uavbls.study.config import FleetStudyConfig

    paths = {"store_dir": "s", "out": "o", "figures_dir": "f", "work_dir": "w"}
    with pytest.raises(ConfigError, match=r"planners\.mpc_typo=\{'sample': 8\} is invalid: is not a planner setting"):
        FleetStudyConfig(planners={"mpc_typo": {"sample": 8}}, baselines=["tour"], **paths)
    with pytest.raises(ConfigError, match=r"planners\.tour=.* must not take a fleet baseline's name"):
        FleetStudyConfig(planners={"tour": {}}, baselines=["tour"], **paths)


def test_a_fleet_performer_needs_sensor_tokens_by_name(compose_config):
    from uavbls.config.schema import to_config
    from uavbls.training.builders import resolve_choices

    config = to_config(compose_config(["algo=mappo", "model.actor=performer", "model.tokens=temporal"]))
    with pytest.raises(
        ConfigError, match=r"model\.tokens='temporal' is invalid for algo=mappo .*model\.tokens=sensors"
    ):
        resolve_choices(config)


# ------------------------------------------------------------------ the fleet study


@pytest.mark.slow
def test_the_fleet_study_keeps_every_cell_in_the_store_and_one_uav_is_the_single_tour(tmp_path):
    import json

    from conftest import REPO, run_cli

    from uavbls.policies.registry import make_baseline
    from uavbls.policies.scoring import evaluate

    paths = [f"store_dir={tmp_path / 'store'}", f"out={tmp_path / 'fleet.json'}", f"figures_dir={tmp_path / 'fig'}"]
    args = ["n_uavs=[1,2]", "n_sensors=[6]", "episodes=3", "baselines=[tour,greedy,random]", "learners=[]", *paths]
    result = run_cli("experiments.fleet_study", args, cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((tmp_path / "fleet.json").read_text())
    assert set(summary["cells"]["6"]) == {"1", "2"} and not summary["pending"]
    assert len(list((tmp_path / "store").glob("*.json"))) == 6 and (tmp_path / "fig" / "fleet_paths.png").exists()
    # K = 1 is the single UAV: the single env's Tour on the same episodes scores the same
    single = UavBlsEnv(EnvConfig(n_sensors=6), batch_size=3, seed=0)
    tour = evaluate(single, make_baseline("tour", single), seed=summary["eval_seed"])[0]
    assert summary["cells"]["6"]["1"]["tour"]["reward"] == pytest.approx(tour["eval/episode_reward"], abs=1e-9)
    again = run_cli("experiments.fleet_study", [*args, "store_only=true"], cwd=REPO)
    assert again.returncode == 0 and json.loads((tmp_path / "fleet.json").read_text())["cells"] == summary["cells"]
    bad = run_cli("experiments.fleet_study", ["n_uavs=[0]", *paths], cwd=REPO)
    assert bad.returncode != 0 and "n_uavs=[0] is invalid" in bad.stderr and "Traceback" not in bad.stderr


def test_a_planner_cell_is_keyed_by_its_settings_and_flies_the_planner_it_names(tmp_path):
    from uavbls.policies.registry import make_baseline
    from uavbls.policies.scoring import evaluate
    from uavbls.study.config import FleetStudyConfig
    from uavbls.study.fleet import cell_record

    config = EnvConfig(n_sensors=4, n_uavs=2, horizon_slots=6)
    fast = {"samples": 4, "elites": 2, "horizon": 3, "seed_policy": "tour"}
    cell = {"episodes": 2, "eval_seed": 5, "fingerprint": "f", "study": "s"}
    record = cell_record(tmp_path, config, "mpc_fast", planner=fast, **cell)
    env = FleetEnv(config, batch_size=2, seed=0)
    flown = evaluate(env, make_baseline("mpc", env, **fast), seed=5)[1]["episode_reward"]
    assert record["variant"] == "mpc_fast" and record["held_out"]["per_episode"]["episode_reward"] == flown
    assert cell_record(tmp_path, config, "mpc_fast", planner=fast, **cell)["key"] == record["key"]  # reused
    other = cell_record(tmp_path, config, "mpc_fast", planner={**fast, "samples": 5}, **cell)
    assert other["key"] != record["key"]  # another setting is another cell
    with pytest.raises(ValueError, match=r"baselines=\['mpc_slow'\] is invalid: must be among .*mpc_tour"):
        FleetStudyConfig(baselines=["mpc_slow"], store_dir="s", out="o", figures_dir="f", work_dir="w")


@pytest.mark.slow
def test_the_fleet_studys_learners_train_through_the_store_and_meet_the_baselines_episodes(tmp_path):
    import json

    from conftest import REPO, TINY, TINY_ALGO, run_cli

    budget = [o for o in TINY if not o.startswith("env.")] + TINY_ALGO["ppo"]
    work = tmp_path / "work"
    args = [
        "n_uavs=[2]",
        "n_sensors=[5]",
        "episodes=2",
        "baselines=[tour]",
        "learners=[mappo]",
        "learner_cells=[[2,5]]",
        "seeds=[0]",
        "train_overrides=[" + ",".join(f'"{o}"' for o in budget) + "]",  # quoted: each holds '='
        "allow_dirty=true",  # the test runs in a working tree that may hold changes
        f"work_dir={work}",
        f"store_dir={tmp_path / 'store'}",
        f"out={tmp_path / 'fleet.json'}",
        f"figures_dir={tmp_path / 'fig'}",
    ]
    result = run_cli("experiments.fleet_study", args, cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((tmp_path / "fleet.json").read_text())
    row = summary["learners"]["5"]["2"]["mappo"]
    record = json.loads((tmp_path / "store" / "mappo_k2_n5_s0.json").read_text())
    assert row["reward_per_seed"] == [record["held_out"]["metrics"]["eval/episode_reward"]] and row["seeds"] == [0]
    assert record["frames"] == 256 and record["golden"] and record["commit"]
    # scored on the cells' episodes: its held-out evaluation's own split Tour is the study's Tour cell
    folder = next((work / "runs").glob("mappo_k2_n5_s0-*"))
    scored = json.loads((folder / "evaluation" / "eval_summary.json").read_text())
    tour = summary["cells"]["5"]["2"]["tour"]["reward"]
    assert scored["reference_policies"]["tour"]["eval/episode_reward"] == pytest.approx(tour, abs=1e-9)
    assert row["tour_reward"] == tour and row["seeds_above_tour"] == int(row["reward"] > tour)
    again = run_cli("experiments.fleet_study", args, cwd=REPO)  # the record stands: nothing trains again
    assert again.returncode == 0 and "reusing its record" in again.stderr + again.stdout
    bad = run_cli("experiments.fleet_study", [*args, 'train_overrides=["env.n_sensors=9"]'], cwd=REPO)
    assert bad.returncode != 0 and "train_overrides" in bad.stderr and "Traceback" not in bad.stderr
