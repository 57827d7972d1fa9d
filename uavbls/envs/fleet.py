"""A fleet of K UAVs over the same batteryless sensors, in TorchRL's multi-agent layout.

``FleetEnv`` keeps the single-UAV simulator's books (``UavBlsEnv``: sensors, traffic, channel
draws, save/load of the state, one random stream) and changes the phases a second UAV changes
(docs/fleet.md states each rule and its source):

- **charging**: every sensor's rectifier sees the RF power of all UAVs within D_max, added
  incoherently (:func:`uavbls.envs.physics.combined_received_power_W`), and the non-linear
  rectifier of eq. 2 applies once, to that total;
- **association**: a sensor uploads to the one UAV in range with the strongest channel this slot
  (:func:`uavbls.envs.physics.strongest_association`);
- **spectrum**: every UAV has a band of its own (the configured B, on its own carrier), so there
  is no interference between UAVs; within its band the configured access scheme (OFDMA, TDMA or
  NOMA) shares it among the sensors associated with it;
- **flight**: each UAV moves, is clipped to the area (r^P) and pays its own propulsion and
  charging energy; two UAVs closer than ``env.fleet.min_separation_m`` collide and each pays
  ``env.fleet.collision_penalty`` (:func:`uavbls.envs.physics.collisions`);
- **reward**: the paper's terms over the fleet (data and fairness over all sensors, energy summed
  over the UAVs), every UAV the same (``env.fleet.reward=team``), or each its own
  (``individual``).

Keys follow TorchRL's multi-agent convention (the layout of VMAS and BenchMARL): per-UAV entries
under the ``"agents"`` group with an agent dimension, ``("agents", "observation")`` ``[B, K, O]``,
``("agents", "action")`` ``[B, K, 3]``, ``("agents", "reward")`` ``[B, K, 1]``; the shared done flags
and the fleet's metrics at the root; ``group_map = {"agents": ["uav_0", ..., "uav_{K-1}"]}``. With
K = 1, ``("agents", ...)[:, 0]`` is the single-UAV env's step, bit for bit (tests/test_fleet.py).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from uavbls.envs import physics
from uavbls.envs.config import EnvConfig
from uavbls.envs.uav_bls import PER_SENSOR_METRICS, SCALAR_METRICS, ObservationLayout, UavBlsEnv, tx_power_from_action

GROUP = "agents"  # the one group of UAVs (every UAV plays the same role)
# What each UAV reports besides its reward, under ("agents", key): [B, K].
AGENT_METRICS = ("data_bits", "energy_J", "tx_power_W", "out_of_area", "collision")
FLEET_METRICS = (*SCALAR_METRICS, "collisions")  # at the root: fleet totals (counts for the flags)


def start_positions_m(config: EnvConfig) -> list[list[float]]:
    """Each UAV's start [m]: ``env.fleet.start_positions_m``, or the paper's start turned by
    k · 360°/K about the area's centre for UAV k (UAV 0 starts where the single UAV does)."""
    if config.fleet.start_positions_m is not None:
        return [list(map(float, xy)) for xy in config.fleet.start_positions_m]
    area, k_total = config.area, config.n_uavs
    centre_x, centre_y = area.size_x_m / 2, area.size_y_m / 2
    dx, dy = area.start_x_m - centre_x, area.start_y_m - centre_y
    starts = []
    for k in range(k_total):
        turn = 2 * math.pi * k / k_total
        x = centre_x + dx * math.cos(turn) - dy * math.sin(turn)
        y = centre_y + dx * math.sin(turn) + dy * math.cos(turn)
        starts.append([min(max(x, 0.0), area.size_x_m), min(max(y, 0.0), area.size_y_m)])
    return starts


class FleetEnv(UavBlsEnv):
    """``env.n_uavs`` = K UAVs charging and collecting from ``n_sensors`` sensors, ``batch_size=[B]``.

    Each UAV's action in [-1, 1]³ is the single UAV's (move x, move y, transmit power); its
    observation is the single UAV's, with its own position first and the other UAVs' positions
    (cyclic order after it) appended (:class:`~uavbls.envs.uav_bls.ObservationLayout` with ``n_uavs``).
    """

    def __init__(
        self,
        config: EnvConfig | None = None,
        *,
        batch_size: int = 1,
        device: str | torch.device = "cpu",
        seed: int | None = None,
    ):
        config = config if config is not None else EnvConfig()
        super().__init__(config, batch_size=batch_size, device=device, seed=seed)
        self.n_uavs = config.n_uavs
        self.layout = ObservationLayout(config.n_sensors, rich=config.observation == "rich", n_uavs=config.n_uavs)
        self._make_spec()  # again: the layout now counts the other UAVs
        self.group_map = {GROUP: [f"uav_{k}" for k in range(self.n_uavs)]}
        # Others in cyclic order after each UAV: row k lists k+1, ..., K-1, 0, ..., k-1.
        order = (torch.arange(self.n_uavs).unsqueeze(1) + torch.arange(1, self.n_uavs).unsqueeze(0)) % self.n_uavs
        self._others_index = order.to(self.device)

    # ------------------------------------------------------------------ specs and state
    def _make_spec(self) -> None:
        b, n, dev = self.batch_size, self.n_sensors, self.device
        k = self.config.n_uavs
        layout = ObservationLayout(n, rich=self.config.observation == "rich", n_uavs=k)
        metric = {key: Unbounded(shape=(*b,), device=dev) for key in FLEET_METRICS}
        metric.update({key: Unbounded(shape=(*b, n), device=dev) for key in PER_SENSOR_METRICS})
        metric["uav_position"] = Unbounded(shape=(*b, k, 2), device=dev)
        agents = Composite(
            observation=Bounded(0.0, 1.0, shape=(*b, k, layout.size), device=dev),
            **{key: Unbounded(shape=(*b, k), device=dev) for key in AGENT_METRICS},
            shape=(*b, k),
            device=dev,
        )
        self.observation_spec = Composite({GROUP: agents, **metric}, shape=b, device=dev)
        self.action_spec = Composite(
            {GROUP: Composite(action=Bounded(-1.0, 1.0, shape=(*b, k, 3), device=dev), shape=(*b, k), device=dev)},
            shape=b,
            device=dev,
        )
        self.reward_spec = Composite(
            {GROUP: Composite(reward=Unbounded(shape=(*b, k, 1), device=dev), shape=(*b, k), device=dev)},
            shape=b,
            device=dev,
        )
        flag = Categorical(2, shape=(*b, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=b, device=dev)

    def _allocate_state(self) -> None:
        super()._allocate_state()
        self.uav_xy_m = torch.zeros(self.batch_size[0], self.config.n_uavs, 2, device=self.device)
        self._start_m = torch.tensor(start_positions_m(self.config), device=self.device)

    @property
    def start_m(self) -> torch.Tensor:
        """Each UAV's start position (K, 2) [m]."""
        return self._start_m

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        single = super()._reset(tensordict, **kwargs)  # the books; its flat observation is not used
        b, k = self.batch_size, self.n_uavs
        out = single.exclude("observation", "uav_position")
        zeros_b = torch.zeros(b, device=self.device)
        out.set("collisions", zeros_b)
        out.set("uav_position", self.uav_xy_m.clone())
        agents = {"observation": self._observation()}
        agents.update({key: torch.zeros(*b, k, device=self.device) for key in AGENT_METRICS})
        out.set(GROUP, TensorDict(agents, batch_size=(*b, k), device=self.device))
        return out

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        """One slot of the fleet, phase by phase (the single UAV's phases, each over K UAVs)."""
        action = self._checked_action(tensordict.get((GROUP, "action")))  # [B, K, 3]
        new_xy, speed_m_s, out_of_area = self._move(action)
        collision = physics.collisions(new_xy, self.config.fleet.min_separation_m)
        uav = self.config.uav
        tx_power_W = tx_power_from_action(action[..., 2], uav.tx_power_min_W, uav.tx_power_max_W)  # [B, K]
        dist_m, in_range, harvested_W = self._charge(new_xy, tx_power_W)
        generated = self._arrivals()
        rate_bps, collected, collected_by_uav = self._fleet_uplink(dist_m, in_range, harvested_W)
        charging_J, propulsion_J, energy_J = self._energy(tx_power_W, speed_m_s)  # [B, K] each
        fairness, data_bits = self._fairness_and_data(collected)
        rewards = self._fleet_rewards(energy_J, data_bits, collected_by_uav, fairness, out_of_area, collision)
        self.slot += 1
        truncated = (self.slot >= self.config.horizon_slots).unsqueeze(-1)
        b, k = self.batch_size, self.n_uavs
        agents = TensorDict(
            {
                "observation": self._observation(),
                "reward": rewards.unsqueeze(-1),
                "data_bits": collected_by_uav.sum(dim=-1),
                "energy_J": energy_J,
                "tx_power_W": tx_power_W,
                "out_of_area": out_of_area.float(),
                "collision": collision.float(),
            },
            batch_size=(*b, k),
            device=self.device,
        )
        return TensorDict(
            {
                GROUP: agents,
                "done": truncated.clone(),
                "terminated": torch.zeros_like(truncated),
                "truncated": truncated,
                "data_bits": data_bits,
                "energy_J": energy_J.sum(dim=-1),
                "energy_propulsion_J": propulsion_J.sum(dim=-1),
                "energy_charging_J": charging_J.sum(dim=-1),
                "fairness": fairness,
                "generated_bits": generated.sum(dim=-1),
                "tx_power_W": tx_power_W.sum(dim=-1),
                "out_of_area": out_of_area.float().sum(dim=-1),
                "collisions": collision.float().sum(dim=-1),
                "harvested_power_W": harvested_W,
                "rate_bps": rate_bps,
                "pending_bits": self.queue_bits.clone(),
                "collected_bits": collected,
                "uav_position": new_xy.clone(),
            },
            batch_size=b,
            device=self.device,
        )

    # _move and _energy are the single UAV's: they broadcast over the agent dimension.

    def _charge(
        self, uav_xy_m: torch.Tensor, tx_power_W: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """WPT from every UAV within D_max (eqs. 1–2 over the fleet). Returns the slant distances
        [B, K, N] [m], the in-range mask [B, K, N] and the harvested power [B, N] [W]."""
        dist_m = physics.distance_m(uav_xy_m, self.sensor_xy_m.unsqueeze(1), self.config.area.altitude_m)
        in_range = dist_m <= self.coverage_m
        received_W = physics.combined_received_power_W(self._received_W(tx_power_W, dist_m), in_range)
        harvested_W = self._rectified_W(received_W)
        self.harvested_J += harvested_W * self.config.slot_s
        return dist_m, in_range, harvested_W

    def _fleet_uplink(
        self, dist_m: torch.Tensor, in_range: torch.Tensor, harvested_W: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Uplink (eq. 6, C6) to the associated UAV, each UAV on its own band. Returns the sensors'
        rates [B, N] [bit/s], the bits collected per sensor [B, N] and per UAV and sensor [B, K, N];
        drains the queues."""
        channel = self.config.channel
        gain = self._channel_gain(dist_m)  # [B, K, N]
        associated = physics.strongest_association(gain, in_range)
        served = associated & (harvested_W > 0).unsqueeze(1) & (self.queue_bits > 0).unsqueeze(1)
        rates = self._access(
            served,
            harvested_W.unsqueeze(1).expand_as(gain),
            gain,
            bandwidth_Hz=channel.bandwidth_Hz,
            noise_W=channel.noise_W,
        )
        rate_by_uav = physics.apply_rate_threshold(rates, channel.rate_threshold_bps)
        rate_bps = rate_by_uav.sum(dim=1)  # one UAV at most serves each sensor
        collected = physics.collected_bits(rate_bps, self.queue_bits, self.config.slot_s)
        self.queue_bits = (self.queue_bits - collected).clamp_min(0.0)
        self.collected_total_bits += collected
        return rate_bps, collected, collected.unsqueeze(1) * served

    def _fleet_rewards(
        self,
        energy_J: torch.Tensor,
        data_bits: torch.Tensor,
        collected_by_uav: torch.Tensor,
        fairness: torch.Tensor,
        out_of_area: torch.Tensor,
        collision: torch.Tensor,
    ) -> torch.Tensor:
        """Each UAV's reward [B, K]: the fleet's eq. 11 (``team``) or its own share (``individual``)."""
        fleet = self.config.fleet
        penalties = out_of_area.to(energy_J.dtype)
        if fleet.reward == "team":
            team = self._reward(energy_J.sum(dim=-1), data_bits, fairness, penalties.sum(dim=-1))
            if self.n_uavs > 1:  # (with one UAV no collision can happen: the single env's sum, bit for bit)
                team = team + fleet.collision_penalty * collision.to(team.dtype).sum(dim=-1)
            return team.unsqueeze(-1).expand(-1, self.n_uavs).clone()
        own = self._reward(energy_J, collected_by_uav.sum(dim=-1), fairness.unsqueeze(-1), penalties)
        return own + fleet.collision_penalty * collision.to(own.dtype)

    # ------------------------------------------------------------------ observation
    def _observation(self) -> torch.Tensor:
        """Each UAV's observation [B, K, O]: its position, the sensors (as the single UAV sees them)
        and the other UAVs' positions."""
        area = self._area_m
        own = self.uav_xy_m / area  # [B, K, 2]
        parts = [own, self._sensor_obs.unsqueeze(1).expand(-1, self.n_uavs, -1)]
        shared = [(self.queue_bits <= 0).float()]
        if self.layout.rich:
            mean_volume = max(self.config.traffic.volume_mean_bits, 1.0)
            largest = self.harvested_J.amax(dim=-1, keepdim=True).clamp_min(1e-30)
            shared += [
                self.queue_bits / (self.queue_bits + mean_volume),
                self.harvested_J / largest,
                (1.0 - self.slot.float() / self.config.horizon_slots).unsqueeze(-1),
            ]
        parts.append(torch.cat(shared, dim=-1).unsqueeze(1).expand(-1, self.n_uavs, -1))
        if self.n_uavs > 1:
            others = own[:, self._others_index]  # [B, K, K-1, 2]
            parts.append(others.flatten(-2))
        return torch.cat(parts, dim=-1)
