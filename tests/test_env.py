"""Tests of the batched TorchRL env ``UavBlsEnv`` (CPU, seeded, fast)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest
import reference_model
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import Compose, InitTracker, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from uavbls.config.validation import ConfigError
from uavbls.envs import EnvConfig, ObservationLayout, UavBlsEnv, physics
from uavbls.envs.config import AreaConfig, ChannelConfig, TrafficConfig, UavConfig, WptConfig

STATE = ("uav_xy_m", "sensor_xy_m", "queue_bits", "harvested_J", "collected_total_bits", "generated_total_bits", "slot")
DETERMINISTIC = (
    "uav_position",
    "energy_J",
    "energy_propulsion_J",
    "energy_charging_J",
    "tx_power_W",
    "out_of_area",
    "harvested_power_W",
)
HOVER_J = 168.48421774108203  # P(0) t_d with the default rotor, computed from Zeng et al.'s formula


def action_td(env: UavBlsEnv, action: torch.Tensor | list[float]) -> TensorDict:
    action = torch.as_tensor(action, dtype=torch.float32).expand(*env.batch_size, 3).clone()
    return TensorDict({"action": action}, batch_size=env.batch_size)


def step(env: UavBlsEnv, action: torch.Tensor | list[float]) -> TensorDictBase:
    """One public ``env.step``; returns the ``next`` tensordict."""
    return env.step(action_td(env, action))["next"]


def state_of(env: UavBlsEnv) -> dict[str, torch.Tensor]:
    return {name: getattr(env, name).clone() for name in STATE}


def seeded_policy(seed: int, batch: int) -> Callable[[TensorDictBase], TensorDictBase]:
    generator = torch.Generator().manual_seed(seed)

    def policy(td: TensorDictBase) -> TensorDictBase:
        return td.set("action", torch.rand(batch, 3, generator=generator) * 2 - 1)

    return policy


# --------------------------------------------------------------------------- specs


@pytest.mark.parametrize("batch", [1, 64])
@pytest.mark.parametrize("wrapped", [False, True], ids=["raw", "transformed"])
def test_check_env_specs(batch: int, wrapped: bool) -> None:
    env = UavBlsEnv(batch_size=batch, seed=1)
    if wrapped:
        env = TransformedEnv(env, Compose(StepCounter(), RewardSum(), InitTracker()))
    check_env_specs(env, seed=3)


def test_check_env_specs_rich_resample_sampled() -> None:
    config = EnvConfig(observation="rich", layout="resample", channel=ChannelConfig(fading="sampled"))
    check_env_specs(UavBlsEnv(config, batch_size=8), seed=3)


def test_invalid_batch_size() -> None:
    with pytest.raises(ValueError, match="batch_size"):
        UavBlsEnv(batch_size=0)


# --------------------------------------------------------------------------- properties under random and extreme actions

SMALL_AREA = EnvConfig(
    area=AreaConfig(size_x_m=60.0, size_y_m=40.0, start_x_m=30.0, start_y_m=20.0), n_sensors=6, horizon_slots=1000
)
# Huge, tiny, boundary and out-of-range actions, each an exact float32 value: hypothesis (since 6.175)
# refuses an element that changes when cast to the array's dtype, and 1e30 is not a float32.
F32 = np.finfo(np.float32)
EXTREMES = st.sampled_from(
    [
        float(np.float32(x))
        for x in (
            -1.0,
            1.0,
            0.0,
            -0.0,
            -3.5,
            2.0,
            -1e6,
            1e6,
            -1e30,
            1e30,
            F32.max,
            -F32.max,
            F32.tiny,
            F32.smallest_subnormal,
        )
    ]
)
ACTIONS = arrays(
    np.float32,
    st.tuples(st.integers(5, 30), st.just(4), st.just(3)),
    elements=st.one_of(st.floats(-1.5, 1.5, width=32), EXTREMES),
)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    actions=ACTIONS,
    seed=st.integers(0, 2**31 - 1),
    config=st.sampled_from([SMALL_AREA, EnvConfig()]),
    access=st.sampled_from(["ofdma", "tdma", "noma"]),
)
def test_invariants_under_random_and_extreme_actions(
    actions: np.ndarray, seed: int, config: EnvConfig, access: str
) -> None:
    config = dataclasses.replace(config, channel=ChannelConfig(access=access))
    env = UavBlsEnv(config, batch_size=actions.shape[1], seed=seed)
    env.reset()
    area = torch.tensor([config.area.size_x_m, config.area.size_y_m])
    generated_sum = torch.zeros(env.batch_size)
    collected_sum = torch.zeros(env.batch_size)
    for action in torch.from_numpy(actions):
        before = env.uav_xy_m.clone()
        out = step(env, action)
        for key in out.keys():
            if out.get(key).is_floating_point():
                assert torch.isfinite(out.get(key)).all(), key
        pos = out["uav_position"]
        assert torch.all((pos >= 0) & (pos <= area))
        # C3–C4: no axis moves more than x_max / y_max.
        assert torch.all(
            (pos - before).abs() <= torch.tensor([config.uav.max_move_x_m, config.uav.max_move_y_m]) + 1e-4
        )
        for key in ("energy_J", "energy_propulsion_J", "energy_charging_J", "data_bits", "generated_bits"):
            assert torch.all(out[key] >= 0), key
        for key in ("harvested_power_W", "rate_bps", "pending_bits", "collected_bits"):
            assert torch.all(out[key] >= 0), key
        assert torch.all((out["fairness"] >= 0) & (out["fairness"] <= 1))
        p_min, p_max = config.uav.tx_power_min_W, config.uav.tx_power_max_W
        assert torch.all((out["tx_power_W"] >= p_min) & (out["tx_power_W"] <= p_max))
        obs = out["observation"]
        assert torch.all((obs >= 0) & (obs <= 1))
        # Conservation per sensor: generated = collected + pending (env state) ...
        torch.testing.assert_close(
            env.generated_total_bits, env.collected_total_bits + env.queue_bits, rtol=1e-5, atol=1.0
        )
        torch.testing.assert_close(out["pending_bits"], env.queue_bits)
        # ... and from the returned metrics alone.
        generated_sum += out["generated_bits"]
        collected_sum += out["collected_bits"].sum(-1)
        torch.testing.assert_close(out["collected_bits"].sum(-1), out["data_bits"])
        torch.testing.assert_close(generated_sum, collected_sum + out["pending_bits"].sum(-1), rtol=1e-5, atol=1.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_action_raises(bad: float) -> None:
    env = UavBlsEnv(batch_size=3)
    env.reset()
    action = torch.zeros(3, 3)
    action[1, 2] = bad
    message = r"^UavBlsEnv received a non-finite action \(NaN or inf\); actions must be finite numbers in \[-1, 1\]$"
    with pytest.raises(ValueError, match=message):
        env.step(TensorDict({"action": action}, batch_size=[3]))
    with pytest.raises(ValueError, match=message):
        env._step(TensorDict({"action": action}, batch_size=[3]))


def test_extreme_moves_are_clipped_penalised_and_cost_only_the_flown_distance() -> None:
    env = UavBlsEnv(batch_size=4)
    env.reset()
    actions = torch.tensor([[1.0, 1.0, -1.0], [-1.0, -1.0, -1.0], [1e6, -1e6, -1.0], [-5.0, 3.0, 1e9]])
    for _ in range(45):  # 100 m to the nearest wall at 10 m per slot: every row ends pinned
        out = step(env, actions)
    torch.testing.assert_close(
        out["uav_position"], torch.tensor([[400.0, 400.0], [0.0, 0.0], [400.0, 0.0], [0.0, 400.0]])
    )
    torch.testing.assert_close(out["out_of_area"], torch.ones(4))
    # Pinned in a corner the UAV flies nowhere: it pays hover power, not the commanded speed.
    torch.testing.assert_close(out["energy_propulsion_J"], torch.full((4,), HOVER_J))
    torch.testing.assert_close(out["tx_power_W"], torch.tensor([0.0, 0.0, 0.0, 10.0]))
    # The corners hold no sensor in range, so nothing is collected: r = −E/E_ref + F − 1.
    assert out["data_bits"].sum().item() == 0.0
    expected = -(HOVER_J + torch.tensor([0.0, 0.0, 0.0, 10.0])) / HOVER_J + out["fairness"] - 1.0
    torch.testing.assert_close(out["reward"].squeeze(-1), expected)


def test_move_inside_the_area_is_not_penalised_and_costs_its_speed() -> None:
    env = UavBlsEnv(batch_size=2)
    env.reset()
    out = step(env, torch.tensor([[0.6, -0.8, 0.0], [0.0, 0.0, 0.0]]))
    torch.testing.assert_close(out["uav_position"], torch.tensor([[106.0, 92.0], [100.0, 100.0]]))
    torch.testing.assert_close(out["out_of_area"], torch.zeros(2))
    speed = torch.tensor([10.0, 0.0])  # |(6, −8)| m in 1 s
    expected = physics.rotary_wing_power_W(speed, **env.config.uav.propulsion_kwargs())
    torch.testing.assert_close(out["energy_propulsion_J"], expected)
    torch.testing.assert_close(out["energy_charging_J"], torch.tensor([5.0, 5.0]))  # action 0 → mid power


# --------------------------------------------------------------------------- rows are independent


def test_rows_are_independent_under_permutation() -> None:
    batch, perm = 6, torch.tensor([3, 0, 5, 1, 4, 2])
    generator = torch.Generator().manual_seed(11)
    env_a, env_b = UavBlsEnv(batch_size=batch, seed=5), UavBlsEnv(batch_size=batch, seed=5)
    env_a.reset()
    env_b.reset()
    for _ in range(40):
        actions = torch.rand(batch, 3, generator=generator) * 2.4 - 1.2
        out_a, out_b = step(env_a, actions), step(env_b, actions[perm])
        for key in DETERMINISTIC:
            torch.testing.assert_close(out_b[key], out_a[key][perm], msg=key)


def test_rows_are_independent_with_deterministic_traffic() -> None:
    batch, perm = 5, torch.tensor([4, 2, 0, 1, 3])
    config = EnvConfig(traffic=TrafficConfig(arrival_probability=1.0, volume_std_bits=0.0))
    generator = torch.Generator().manual_seed(12)
    env_a, env_b = UavBlsEnv(config, batch_size=batch, seed=1), UavBlsEnv(config, batch_size=batch, seed=2)
    env_a.reset()
    env_b.reset()
    for _ in range(60):
        actions = torch.rand(batch, 3, generator=generator) * 2 - 1
        out_a, out_b = step(env_a, actions), step(env_b, actions[perm])
        for key in out_a.keys():
            torch.testing.assert_close(out_b[key], out_a[key][perm], msg=key)
    assert out_a["collected_bits"].sum() > 0  # the comparison covered the uplink, not only zeros


@pytest.mark.parametrize("layout", ["fixed", "resample"])
def test_partial_reset_touches_only_masked_rows(layout: str) -> None:
    batch = 8
    env = UavBlsEnv(EnvConfig(layout=layout), batch_size=batch, seed=4)
    env.reset()
    policy = seeded_policy(0, batch)
    for _ in range(6):
        last = env.step(policy(TensorDict({}, batch_size=[batch])))["next"]
    before = state_of(env)
    mask = torch.tensor([True, False, False, True, False, True, False, False])
    # As a collector does: the current data plus the mask; TorchRL keeps the unmasked rows' data.
    out = env.reset(last.select("observation").set("_reset", mask.unsqueeze(-1)))
    after = state_of(env)
    for name in STATE:
        assert torch.equal(after[name][~mask], before[name][~mask]), name
    torch.testing.assert_close(after["uav_xy_m"][mask], torch.tensor([[100.0, 100.0]]).expand(3, 2))
    for name in ("queue_bits", "harvested_J", "collected_total_bits", "generated_total_bits", "slot"):
        assert torch.all(after[name][mask] == 0), name
        assert torch.any(before[name][mask] != 0), name  # the reset changed something
    if layout == "resample":
        assert not torch.equal(after["sensor_xy_m"][mask], before["sensor_xy_m"][mask])
    else:
        assert torch.equal(after["sensor_xy_m"], before["sensor_xy_m"])
    assert torch.equal(out["observation"], env._observation())


# --------------------------------------------------------------------------- seeding


def rollout(env: UavBlsEnv, seed: int, steps: int = 40) -> TensorDictBase:
    env.set_seed(seed)
    return env.rollout(steps, policy=seeded_policy(99, env.batch_size[0]))


@pytest.mark.parametrize("fading", ["expected", "sampled"])
def test_same_seed_same_episode_different_seed_different_traffic(fading: str) -> None:
    config = EnvConfig(channel=ChannelConfig(fading=fading))
    env = UavBlsEnv(config, batch_size=4)
    first, again, other = rollout(env, 7), rollout(env, 7), rollout(env, 8)
    assert (first == again).all()
    assert not torch.equal(first["next", "generated_bits"], other["next", "generated_bits"])
    # A fresh env seeded the same way reproduces the episode too.
    assert (rollout(UavBlsEnv(config, batch_size=4), 7) == first).all()


# --------------------------------------------------------------------------- the scenario is not degenerate


def test_sensor_below_uav_harvests_and_reaches_threshold_far_sensor_gets_nothing() -> None:
    config = EnvConfig(
        n_sensors=3,
        sensor_positions_m=[[100.0, 100.0], [300.0, 300.0], [100.0, 100.0 + 0.99 * math.sqrt(82.45**2 - 50.0**2)]],
        traffic=TrafficConfig(arrival_probability=1.0),
    )
    env = UavBlsEnv(config, batch_size=1)
    env.reset()
    out = step(env, [0.0, 0.0, 1.0])  # hover, full power
    harvested, rate = out["harvested_power_W"][0], out["rate_bps"][0]
    assert rate[0].item() >= config.channel.rate_threshold_bps
    assert out["collected_bits"][0, 0].item() > 0
    assert harvested[1].item() == 0.0 and rate[1].item() == 0.0  # beyond D_max
    assert out["collected_bits"][0, 1].item() == 0.0
    assert harvested[2].item() > 0.0  # just inside D_max
    # Sensors 0 and 2 share the band (OFDMA: half each, half the noise); values from the
    # independent implementation, at θ = 90° for sensor 0 and θ ≈ 37° for sensor 2.
    scenario = reference_model.Scenario()
    distances = [50.0, math.hypot(0.99 * math.sqrt(82.45**2 - 50.0**2), 50.0)]
    harvest = [reference_model.harvested_W(scenario, 10.0, d) for d in distances]
    assert harvest[0] == pytest.approx(3.2605e-7, rel=1e-3)  # −25.66 dBm received, η ≈ 12 %
    assert harvested[0].item() == pytest.approx(harvest[0], rel=1e-5)
    assert harvested[2].item() == pytest.approx(harvest[1], rel=1e-5)
    gains = [reference_model.gain(scenario, d) for d in distances]
    expected = reference_model.rates(scenario, [True, True], harvest, gains)
    assert rate[0].item() == pytest.approx(expected[0], rel=1e-4)
    assert rate[2].item() == pytest.approx(expected[1] if expected[1] >= 1e5 else 0.0, rel=1e-4)
    assert expected[0] == pytest.approx(0.5e6 * math.log2(1 + 2 * 3.2605e-7 * 1.8284e-7 / 1e-14), rel=1e-3)


def test_zero_power_harvests_nothing() -> None:
    config = EnvConfig(n_sensors=1, sensor_positions_m=[[100.0, 100.0]], traffic=TrafficConfig(arrival_probability=1.0))
    env = UavBlsEnv(config, batch_size=1)
    env.reset()
    out = step(env, [0.0, 0.0, -1.0])
    assert out["harvested_power_W"].sum().item() == 0.0
    assert out["data_bits"].item() == 0.0


def test_random_policy_collects_data() -> None:
    env = UavBlsEnv(batch_size=4, seed=0)
    td = rollout(env, 0, steps=env.config.horizon_slots)
    assert td["next", "truncated"][:, -1].all() and not td["next", "truncated"][:, :-1].any()
    collected = td["next", "data_bits"].sum(-1)
    assert torch.all(collected > 0)
    energy = td["next", "energy_J"].sum(-1)
    assert torch.all((energy > 20e3) & (energy < 40e3))  # ≈ 25–36 kJ per episode (parameters.md)


def test_hovering_far_from_every_sensor_collects_nothing() -> None:
    positions = [[385.0 + i, 390.0 - (i % 3)] for i in range(10)]
    env = UavBlsEnv(EnvConfig(n_sensors=10, sensor_positions_m=positions), batch_size=2)
    env.reset()
    total, harvested = torch.zeros(2), torch.zeros(2)
    for _ in range(env.config.horizon_slots):
        out = step(env, [0.0, 0.0, 1.0])
        total += out["data_bits"]
        harvested += out["harvested_power_W"].sum(-1)
    assert torch.all(total == 0) and torch.all(harvested == 0)
    assert torch.all(out["fairness"] == 0)  # nothing harvested: Jain's 0/0 is 0, not NaN
    torch.testing.assert_close(out["uav_position"], torch.tensor([[100.0, 100.0]]).expand(2, 2))
    assert torch.all(env.queue_bits > 0)  # data keeps arriving and waits


# --------------------------------------------------------------------------- config validation


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: EnvConfig(n_sensors=-3), "env.n_sensors"),
        (lambda: EnvConfig(n_sensors=0), "env.n_sensors"),
        (lambda: UavConfig(tx_power_min_W=10.0, tx_power_max_W=10.0), "env.uav.tx_power_min_W"),
        (lambda: UavConfig(tx_power_min_W=12.0), "env.uav.tx_power_min_W"),
        (lambda: AreaConfig(start_x_m=401.0), "env.area.start_x_m"),
        (lambda: AreaConfig(start_y_m=-1.0), "env.area.start_y_m"),
        (lambda: EnvConfig(wpt=WptConfig(coverage_m=50.0)), "env.wpt.coverage_m"),
        (lambda: EnvConfig(wpt=WptConfig(coverage_m=30.0)), "env.wpt.coverage_m"),
        (lambda: EnvConfig(area=AreaConfig(altitude_m=90.0)), "env.wpt.coverage_m"),  # derived D_max ≈ 82 m
        (lambda: EnvConfig(observation="image"), "env.observation"),
        (lambda: EnvConfig(layout="grid"), "env.layout"),
        (lambda: EnvConfig(n_sensors=3, sensor_positions_m=[[1.0, 2.0], [3.0, 4.0]]), "env.sensor_positions_m"),
        (lambda: EnvConfig(n_sensors=1, sensor_positions_m=[[1.0, 2.0, 3.0]]), "env.sensor_positions_m"),
        (lambda: EnvConfig(n_sensors=1, sensor_positions_m=[[500.0, 2.0]]), "env.sensor_positions_m"),
        (lambda: ChannelConfig(fading="rician"), "env.channel.fading"),
        (lambda: WptConfig(sensitivity_dBm=-10.0, saturation_dBm=-20.0), "env.wpt.sensitivity_dBm"),
    ],
)
def test_config_errors_name_the_field(build: Callable[[], object], field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace(".", r"\.") + "="):
        build()


def test_default_config_is_valid_and_a_config_error_is_a_value_error() -> None:
    EnvConfig()
    assert issubclass(ConfigError, ValueError)


# --------------------------------------------------------------------------- observations and layouts


def test_paper_observation_layout() -> None:
    config = EnvConfig(
        n_sensors=5,
        sensor_positions_m=[[0.0, 0.0], [400.0, 400.0], [100.0, 300.0], [50.0, 50.0], [200.0, 10.0]],
        observation="paper",
    )
    env = UavBlsEnv(config, batch_size=2)
    layout = ObservationLayout(5, rich=False)
    obs = env.reset()["observation"]
    assert obs.shape == (2, layout.size) == (2, 2 + 3 * 5)
    torch.testing.assert_close(obs[:, layout.uav], torch.tensor([[0.25, 0.25]]).expand(2, 2))
    expected_sensors = (torch.tensor(config.sensor_positions_m) / 400.0).flatten()
    torch.testing.assert_close(obs[:, layout.sensors], expected_sensors.expand(2, -1))
    assert torch.all(obs[:, layout.flags] == 1)  # empty queues at reset: every upload done


def test_rich_observation_size_values_and_features() -> None:
    config = EnvConfig(observation="rich", n_sensors=7, horizon_slots=50)
    env = UavBlsEnv(config, batch_size=4, seed=2)
    layout = env.layout
    assert layout == ObservationLayout(7, rich=True)
    assert env.observation_spec["observation"].shape == (4, layout.size) == (4, 2 + 5 * 7 + 1)
    td = rollout(env, 2, steps=50)
    obs = td["next", "observation"]
    assert obs.shape == (4, 50, layout.size)
    assert torch.all((obs >= 0) & (obs <= 1))
    torch.testing.assert_close(obs[:, :, layout.time_left].squeeze(-1), (1 - torch.arange(1, 51) / 50).expand(4, 50))
    pending = td["next", "pending_bits"]
    torch.testing.assert_close(obs[:, :, layout.queues], pending / (pending + 5e5))
    torch.testing.assert_close(obs[:, :, layout.flags], (pending <= 0).float())
    shares = obs[:, -1, layout.energy_shares]
    if env.harvested_J.amax() > 0:
        torch.testing.assert_close(
            shares.amax(-1)[env.harvested_J.amax(-1) > 0], torch.ones(int((env.harvested_J.amax(-1) > 0).sum()))
        )
    assert td["next", "harvested_power_W"].sum() > 0


def test_resample_layout_changes_across_episodes_fixed_layout_does_not() -> None:
    resample = UavBlsEnv(EnvConfig(layout="resample"), batch_size=3, seed=0)
    first = resample.reset()["observation"][:, resample.layout.sensors].clone()
    second = resample.reset()["observation"][:, resample.layout.sensors]
    assert not torch.allclose(first, second)
    assert not torch.allclose(first[0], first[1])  # each row draws its own map
    fixed_a = UavBlsEnv(EnvConfig(), batch_size=3, seed=0)
    fixed_b = UavBlsEnv(EnvConfig(), batch_size=3, seed=123)  # the episode seed does not move the map
    a1 = fixed_a.reset()["observation"][:, fixed_a.layout.sensors].clone()
    a2 = fixed_a.reset()["observation"][:, fixed_a.layout.sensors]
    b1 = fixed_b.reset()["observation"][:, fixed_b.layout.sensors]
    assert torch.equal(a1, a2) and torch.equal(a1, b1) and torch.equal(a1[0], a1[2])
    other_map = UavBlsEnv(EnvConfig(layout_seed=1), batch_size=3).reset()["observation"][:, fixed_a.layout.sensors]
    assert not torch.allclose(a1, other_map)
    torch.testing.assert_close(fixed_a.sensor_layout_m, a1[0].reshape(-1, 2) * 400.0)


def test_explicit_positions_are_used_even_with_resample() -> None:
    positions = [[10.0, 20.0], [390.0, 5.0], [200.0, 200.0]]
    env = UavBlsEnv(EnvConfig(n_sensors=3, sensor_positions_m=positions, layout="resample"), batch_size=2)
    for _ in range(2):
        env.reset()
        torch.testing.assert_close(env.sensor_xy_m, torch.tensor(positions).expand(2, 3, 2))


@pytest.mark.parametrize(("probability", "mean", "std"), [(1.0, 5e5, 1e5), (0.3, 4e5, 0.8e5), (0.0, 5e5, 1e5)])
def test_arrivals_are_bernoulli_times_a_normal_volume(probability: float, mean: float, std: float) -> None:
    # Sensors far outside coverage, so nothing is collected and each slot's queue growth is the arrival.
    n = 50
    config = EnvConfig(
        n_sensors=n,
        sensor_positions_m=[[390.0, 390.0]] * n,
        traffic=TrafficConfig(arrival_probability=probability, volume_mean_bits=mean, volume_std_bits=std),
    )
    env = UavBlsEnv(config, batch_size=40, seed=3)
    env.reset()
    before = env.queue_bits.clone()
    draws = []
    for _ in range(50):
        step(env, [0.0, 0.0, 1.0])
        draws.append(env.queue_bits - before)
        before = env.queue_bits.clone()
    volumes = torch.stack(draws).flatten().double()  # 100 000 sensor-slots
    arrived = volumes > 0
    assert arrived.double().mean().item() == pytest.approx(probability, abs=0.005)
    if probability > 0:  # N(mean, std) clipped at 0: mean is 5 σ from 0, so the clip does not show
        assert volumes[arrived].mean().item() == pytest.approx(mean, rel=0.01)
        assert volumes[arrived].std().item() == pytest.approx(std, rel=0.03)


# --------------------------------------------------------------------------- edges that mutation testing found untested


def test_default_seed_is_zero() -> None:
    def first_traffic(env: UavBlsEnv) -> torch.Tensor:
        env.reset()
        return step(env, [0.0, 0.0, 0.0])["generated_bits"]

    default, zero, one = UavBlsEnv(batch_size=8), UavBlsEnv(batch_size=8, seed=0), UavBlsEnv(batch_size=8, seed=1)
    torch.testing.assert_close(first_traffic(default), first_traffic(zero))
    assert not torch.equal(first_traffic(UavBlsEnv(batch_size=8)), first_traffic(one))


def test_done_spec_and_reset_carry_the_three_flags() -> None:
    env = UavBlsEnv(batch_size=3)
    assert set(env.full_done_spec.keys()) == {"done", "terminated", "truncated"}
    for key in ("done", "terminated", "truncated"):
        spec = env.full_done_spec[key]
        assert spec.shape == (3, 1) and spec.dtype == torch.bool and spec.space.n == 2
    td = env.reset()
    for key in ("done", "terminated", "truncated"):
        assert td[key].shape == (3, 1) and not td[key].any()


def test_coverage_includes_a_sensor_exactly_at_d_max() -> None:
    # 30 m off at 40 m altitude: exactly 50 m away (a 3-4-5 triangle, exact in float32), D_max = 50 m.
    config = EnvConfig(
        n_sensors=1,
        sensor_positions_m=[[130.0, 100.0]],
        area=AreaConfig(altitude_m=40.0),
        wpt=WptConfig(coverage_m=50.0),
    )
    env = UavBlsEnv(config, batch_size=1)
    env.reset()
    assert step(env, [0.0, 0.0, 1.0])["harvested_power_W"].item() > 0


def one_slot_rates(queues: list[float], positions: list[list[float]]) -> TensorDictBase:
    config = EnvConfig(
        n_sensors=len(queues), sensor_positions_m=positions, traffic=TrafficConfig(arrival_probability=0.0)
    )
    env = UavBlsEnv(config, batch_size=1)
    env.reset()
    env.queue_bits[:] = torch.tensor([queues])
    return step(env, [0.0, 0.0, 1.0])


def test_a_sensor_with_an_empty_queue_takes_no_band_and_any_data_is_served() -> None:
    below = [100.0, 100.0]
    alone = one_slot_rates([1e9], [below])["rate_bps"][0, 0].item()
    with_empty = one_slot_rates([1e9, 0.0], [below, below])
    assert with_empty["rate_bps"][0].tolist() == pytest.approx([alone, 0.0])  # the empty one is not served
    half_bit = one_slot_rates([0.5], [below])
    assert half_bit["rate_bps"][0, 0].item() == pytest.approx(alone) and half_bit["collected_bits"][0, 0].item() == 0.5
    far = one_slot_rates([0.5], [[390.0, 390.0]])  # out of range: the half bit waits, and its flag says so
    assert far["observation"][0, 2 + 2].item() == 0.0


def test_rich_queue_feature_uses_at_least_one_bit_as_the_volume_scale() -> None:
    config = EnvConfig(
        n_sensors=1,
        sensor_positions_m=[[390.0, 390.0]],
        observation="rich",
        traffic=TrafficConfig(arrival_probability=0.0, volume_mean_bits=0.0, volume_std_bits=0.0),
    )
    env = UavBlsEnv(config, batch_size=1)
    env.reset()
    env.queue_bits[:] = 1.0
    obs = step(env, [0.0, 0.0, 1.0])["observation"][0]
    assert obs[env.layout.queues].item() == pytest.approx(0.5)  # q / (q + max(mean volume, 1 bit))


def test_zero_volume_arrivals_add_nothing() -> None:
    config = EnvConfig(traffic=TrafficConfig(arrival_probability=1.0, volume_mean_bits=0.0, volume_std_bits=0.0))
    env = UavBlsEnv(config, batch_size=4)
    env.reset()
    assert step(env, [0.0, 0.0, -1.0])["generated_bits"].sum().item() == 0.0


def test_sampled_fading_has_the_expected_gain_on_average() -> None:
    # One sensor below the UAV, alone on the band, no rate threshold: the gain is recovered from the
    # rate, g = (2^(R/B) − 1) σ² / P^H, and its mean over many slots is E|h|² of eq. 5.
    config = EnvConfig(
        n_sensors=1,
        sensor_positions_m=[[100.0, 100.0]],
        traffic=TrafficConfig(arrival_probability=1.0, volume_mean_bits=1e9),
        channel=ChannelConfig(fading="sampled", rate_threshold_bps=0.0),
    )
    env = UavBlsEnv(config, batch_size=2000, seed=5)
    env.reset()
    out = step(env, [0.0, 0.0, 1.0])
    rate, power = out["rate_bps"][:, 0].double(), out["harvested_power_W"][:, 0].double()
    gains = (torch.pow(2.0, rate / 1e6) - 1.0) * 1e-14 / power
    expected = reference_model.gain(reference_model.Scenario(), 50.0)
    assert gains.mean().item() == pytest.approx(expected, rel=0.03)
