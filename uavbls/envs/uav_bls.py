"""The UAV–BLS system as a natively batched TorchRL environment.

All state lives in tensors of leading size ``B`` on one device; ``_step`` is a fixed sequence of
vectorised physics calls (``uavbls.envs.physics``) with no Python loop over environments or sensors.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from uavbls.envs import physics
from uavbls.envs.config import EnvConfig

# Per-slot metrics every step returns, in SI units (scalars per env unless noted).
SCALAR_METRICS = (
    "data_bits",
    "energy_J",
    "energy_propulsion_J",
    "energy_charging_J",
    "fairness",
    "generated_bits",
    "tx_power_W",
    "out_of_area",
)
PER_SENSOR_METRICS = ("harvested_power_W", "rate_bps", "pending_bits", "collected_bits")
METRIC_KEYS = (*SCALAR_METRICS, *PER_SENSOR_METRICS, "uav_position")


@dataclass(frozen=True)
class ObservationLayout:
    """Where each part of the flat ``observation`` vector lies (all entries normalised to [0, 1]).

    In a fleet (``n_uavs`` > 1, :class:`~uavbls.envs.fleet.FleetEnv`) this is one UAV's
    observation: ``uav`` is its own position, and the other UAVs' positions follow the rest."""

    n_sensors: int
    rich: bool
    n_uavs: int = 1

    @property
    def uav(self) -> slice:
        return slice(0, 2)

    @property
    def sensors(self) -> slice:  # x_1, y_1, x_2, y_2, ...
        return slice(2, 2 + 2 * self.n_sensors)

    @property
    def flags(self) -> slice:
        start = 2 + 2 * self.n_sensors
        return slice(start, start + self.n_sensors)

    @property
    def queues(self) -> slice:  # rich only: q / (q + mean arrival volume)
        start = 2 + 3 * self.n_sensors
        return slice(start, start + self.n_sensors)

    @property
    def energy_shares(self) -> slice:  # rich only: cumulative harvested energy / its maximum
        start = 2 + 4 * self.n_sensors
        return slice(start, start + self.n_sensors)

    @property
    def time_left(self) -> slice:  # rich only: 1 − t / T
        start = 2 + 5 * self.n_sensors
        return slice(start, start + 1)

    @property
    def others(self) -> slice:  # fleet only: the other UAVs' positions, x, y each, in cyclic order after this one
        start = 2 + 3 * self.n_sensors + (2 * self.n_sensors + 1 if self.rich else 0)
        return slice(start, start + 2 * (self.n_uavs - 1))

    @property
    def size(self) -> int:
        return self.others.stop

    @property
    def per_sensor_features(self) -> int:
        """Features per sensor token: relative x, y, flag (+ queue, energy share when rich)."""
        return 5 if self.rich else 3


# The per-row state of a batch: everything a slot reads or writes, besides the random stream.
STATE_KEYS = (
    "uav_xy_m",
    "sensor_xy_m",
    "queue_bits",
    "harvested_J",
    "collected_total_bits",
    "generated_total_bits",
    "slot",
)


@dataclass(frozen=True)
class SimulatorState:
    """A batch's whole simulator state, as data (``UavBlsEnv.save_state`` / ``load_state``).

    ``rows`` holds the per-row tensors of ``STATE_KEYS`` (UAV and sensor positions, so each row's
    layout, queues, harvested energy, collected and generated totals, slot); ``rng`` the random
    stream's state; ``noise_group`` how many consecutive rows share each random draw (1: every row
    draws its own). :meth:`fork` copies each row into ``k`` rows that share its draws, so a
    planner's ``k`` samples of one episode meet the same arrivals and fading (common random
    numbers); with the same ``rng`` they meet exactly the future the original batch would.
    """

    rows: TensorDict
    rng: torch.Tensor
    noise_group: int = 1

    def fork(self, k: int) -> SimulatorState:
        if not isinstance(k, int) or k < 1:
            raise ValueError(f"k={k!r} is invalid: must be an integer >= 1")
        rows = self.rows.apply(lambda t: t.repeat_interleave(k, dim=0), batch_size=[self.rows.batch_size[0] * k])
        return SimulatorState(rows, self.rng.clone(), self.noise_group * k)

    def with_rng(self, rng: torch.Tensor) -> SimulatorState:
        """The same rows, with another random stream (a planner's own, that cannot see the future)."""
        return SimulatorState(self.rows, rng.clone(), self.noise_group)


def tx_power_from_action(action: torch.Tensor, power_min_W: float, power_max_W: float) -> torch.Tensor:
    """The env's power action in [-1, 1] → transmit power P_w^U in [P_min^U, P_max^U] [W]."""
    return power_min_W + (action + 1.0) * 0.5 * (power_max_W - power_min_W)


def action_from_tx_power(power_W: torch.Tensor, power_min_W: float, power_max_W: float) -> torch.Tensor:
    """Transmit power [W] → the env's power action, clipped to [-1, 1]: the inverse of :func:`tx_power_from_action`."""
    return (2.0 * (power_W - power_min_W) / (power_max_W - power_min_W) - 1.0).clamp(-1.0, 1.0)


def unwrap(env: EnvBase) -> UavBlsEnv:
    """The simulator under any TorchRL transforms (``TransformedEnv.base_env``), or ``env`` itself."""
    base = getattr(env, "base_env", env)
    if not isinstance(base, UavBlsEnv):
        raise TypeError(f"expected a UavBlsEnv or a TransformedEnv around one, got {type(base).__name__}")
    return base


class UavBlsEnv(EnvBase):
    """A UAV charging and collecting from ``n_sensors`` batteryless sensors, ``batch_size=[B]``.

    Action in [-1, 1]³: (a^x, a^y) scaled to ±(x_max, y_max) metres and the transmit power scaled
    to [P_min^U, P_max^U] (:func:`tx_power_from_action`). Actions outside [-1, 1] are clipped;
    non-finite actions raise.
    """

    batch_locked = True

    def __init__(
        self,
        config: EnvConfig | None = None,
        *,
        batch_size: int = 1,
        device: str | torch.device = "cpu",
        seed: int | None = None,
    ):
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size={batch_size!r} is invalid: must be an integer >= 1")
        super().__init__(device=device, batch_size=torch.Size([batch_size]))
        self.config = config = config if config is not None else EnvConfig()
        self.n_sensors = config.n_sensors
        self.layout = ObservationLayout(config.n_sensors, rich=config.observation == "rich")
        self.coverage_m = config.coverage_m
        self._propulsion = config.uav.propulsion_kwargs()
        self._access = physics.ACCESS_SCHEMES[config.channel.access]
        self._generator = torch.Generator(device=self.device)
        self.noise_group = 1  # consecutive rows that share each random draw (SimulatorState.fork)
        self._make_spec()
        self._allocate_state()
        self._fixed_sensor_xy = self._initial_layout()
        self.sensor_xy_m[:] = self._fixed_sensor_xy
        self._sensor_obs = (self.sensor_xy_m / self._area_m).flatten(-2)  # static within an episode
        self.set_seed(0 if seed is None else seed)

    # ------------------------------------------------------------------ specs and state
    def _make_spec(self) -> None:
        b, n, dev = self.batch_size, self.n_sensors, self.device
        metric = {key: Unbounded(shape=(*b,), device=dev) for key in SCALAR_METRICS}
        metric.update({key: Unbounded(shape=(*b, n), device=dev) for key in PER_SENSOR_METRICS})
        metric["uav_position"] = Unbounded(shape=(*b, 2), device=dev)
        self.observation_spec = Composite(
            observation=Bounded(0.0, 1.0, shape=(*b, self.layout.size), device=dev),
            **metric,
            shape=b,
            device=dev,
        )
        self.action_spec = Bounded(-1.0, 1.0, shape=(*b, 3), device=dev)
        self.reward_spec = Unbounded(shape=(*b, 1), device=dev)
        flag = Categorical(2, shape=(*b, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=b, device=dev)

    def _allocate_state(self) -> None:
        b, n, dev = self.batch_size[0], self.n_sensors, self.device
        self.uav_xy_m = torch.zeros(b, 2, device=dev)
        self.sensor_xy_m = torch.zeros(b, n, 2, device=dev)
        self.queue_bits = torch.zeros(b, n, device=dev)
        self.harvested_J = torch.zeros(b, n, device=dev)  # cumulative, drives the fairness of eq. 7
        self.collected_total_bits = torch.zeros(b, n, device=dev)
        self.generated_total_bits = torch.zeros(b, n, device=dev)
        self.slot = torch.zeros(b, dtype=torch.long, device=dev)
        cfg = self.config
        self._area_m = torch.tensor([cfg.area.size_x_m, cfg.area.size_y_m], device=dev)
        self._start_m = torch.tensor([cfg.area.start_x_m, cfg.area.start_y_m], device=dev)
        self._max_move_m = torch.tensor([cfg.uav.max_move_x_m, cfg.uav.max_move_y_m], device=dev)

    def _initial_layout(self) -> torch.Tensor:
        cfg = self.config
        if cfg.sensor_positions_m is not None:
            return torch.tensor(cfg.sensor_positions_m, dtype=torch.float32, device=self.device)
        layout_generator = torch.Generator(device=self.device).manual_seed(cfg.layout_seed)
        return torch.rand(self.n_sensors, 2, generator=layout_generator, device=self.device) * self._area_m

    @property
    def generator(self) -> torch.Generator:
        """The env's random stream (traffic, fading, resampled layouts), for checkpoints to save and restore."""
        return self._generator

    def save_state(self) -> SimulatorState:
        """A copy of the batch's whole state (see :class:`SimulatorState`)."""
        rows = TensorDict({key: getattr(self, key).clone() for key in STATE_KEYS}, batch_size=self.batch_size)
        return SimulatorState(rows, self._generator.get_state(), self.noise_group)

    def load_state(self, state: SimulatorState) -> None:
        """Continue from ``state`` (of this batch size): stepping with the same actions then
        reproduces the saved batch's trajectory bit for bit."""
        rows = state.rows
        if rows.batch_size != self.batch_size:
            raise ValueError(
                f"a state of {rows.batch_size[0]} rows cannot be loaded into an env of {self.batch_size[0]}"
            )
        if self.batch_size[0] % state.noise_group:
            raise ValueError(f"noise_group={state.noise_group} does not divide the batch of {self.batch_size[0]}")
        for key in STATE_KEYS:
            getattr(self, key).copy_(rows[key].to(self.device))
        self._sensor_obs = (self.sensor_xy_m / self._area_m).flatten(-2)
        self._generator.set_state(state.rng.clone())
        self.noise_group = state.noise_group

    def observe(self) -> torch.Tensor:
        """The observation of the current state (what the last reset or step returned)."""
        return self._observation()

    def _rand(self, shape: torch.Size) -> torch.Tensor:
        """Uniform draws of ``shape`` (leading dim the batch), shared by each noise group of rows."""
        return self._grouped(torch.rand, shape)

    def _randn(self, shape: torch.Size) -> torch.Tensor:
        return self._grouped(torch.randn, shape)

    def _grouped(self, draw, shape: torch.Size) -> torch.Tensor:
        group = self.noise_group
        if group == 1:
            return draw(shape, generator=self._generator, device=self.device)
        out = draw((shape[0] // group, *shape[1:]), generator=self._generator, device=self.device)
        return out.repeat_interleave(group, dim=0)

    @property
    def start_m(self) -> torch.Tensor:
        """The UAV's start position (2,) [m]."""
        return self._start_m

    @property
    def area_m(self) -> torch.Tensor:
        """The area's size (X_max − X_min, Y_max − Y_min) [m]."""
        return self._area_m

    @property
    def sensor_layout_m(self) -> torch.Tensor:
        """The fixed sensor map, (N, 2) metres (per-row maps live in ``sensor_xy_m``)."""
        return self._fixed_sensor_xy

    def _set_seed(self, seed: int | None) -> None:
        self._generator.manual_seed(int(seed) if seed is not None else torch.seed())

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        rows = None if tensordict is None else tensordict.get("_reset", None)
        mask = (
            torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
            if rows is None
            else rows.reshape(self.batch_size)
        )
        self.uav_xy_m[mask] = self._start_m
        self.queue_bits[mask] = 0.0
        self.harvested_J[mask] = 0.0
        self.collected_total_bits[mask] = 0.0
        self.generated_total_bits[mask] = 0.0
        self.slot[mask] = 0
        if self.config.layout == "resample" and self.config.sensor_positions_m is None:
            fresh = self._rand(self.sensor_xy_m.shape) * self._area_m
            self.sensor_xy_m[mask] = fresh[mask]
            self._sensor_obs = (self.sensor_xy_m / self._area_m).flatten(-2)
        zeros_b = torch.zeros(self.batch_size, device=self.device)
        zeros_bn = torch.zeros(*self.batch_size, self.n_sensors, device=self.device)
        out = {key: zeros_b for key in SCALAR_METRICS}
        out.update({key: zeros_bn for key in PER_SENSOR_METRICS})
        out["pending_bits"] = self.queue_bits.clone()
        out["uav_position"] = self.uav_xy_m.clone()
        out["observation"] = self._observation()
        not_done = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        out.update(done=not_done, terminated=not_done.clone(), truncated=not_done.clone())
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        """One slot, phase by phase; a variant of the model changes one phase."""
        action = self._checked_action(tensordict.get("action"))
        new_xy, speed_m_s, out_of_area = self._move(action)
        uav = self.config.uav
        tx_power_W = tx_power_from_action(action[..., 2], uav.tx_power_min_W, uav.tx_power_max_W)
        dist_m, in_range, harvested_W = self._charge(new_xy, tx_power_W)
        generated = self._arrivals()
        rate_bps, collected = self._uplink(dist_m, in_range, harvested_W)
        charging_J, propulsion_J, energy_J = self._energy(tx_power_W, speed_m_s)
        fairness, data_bits = self._fairness_and_data(collected)
        reward = self._reward(energy_J, data_bits, fairness, out_of_area)
        self.slot += 1
        truncated = (self.slot >= self.config.horizon_slots).unsqueeze(-1)
        return TensorDict(
            {
                "observation": self._observation(),
                "reward": reward.unsqueeze(-1),
                "done": truncated.clone(),
                "terminated": torch.zeros_like(truncated),
                "truncated": truncated,
                "data_bits": data_bits,
                "energy_J": energy_J,
                "energy_propulsion_J": propulsion_J,
                "energy_charging_J": charging_J,
                "fairness": fairness,
                "generated_bits": generated.sum(dim=-1),
                "tx_power_W": tx_power_W,
                "out_of_area": out_of_area.float(),
                "harvested_power_W": harvested_W,
                "rate_bps": rate_bps,
                "pending_bits": self.queue_bits.clone(),
                "collected_bits": collected,
                "uav_position": new_xy.clone(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _checked_action(self, action: torch.Tensor) -> torch.Tensor:
        if not torch.isfinite(action).all():
            raise ValueError(
                "UavBlsEnv received a non-finite action (NaN or inf); actions must be finite numbers in [-1, 1]"
            )
        return action.clamp(-1.0, 1.0)

    def _move(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Move (C1–C4): clip to the area; a move that would leave it earns r^P. Returns the new
        position [m], the speed flown [m/s] and whether the move was clipped."""
        target_xy = self.uav_xy_m + action[..., :2] * self._max_move_m
        new_xy = torch.minimum(torch.maximum(target_xy, torch.zeros_like(target_xy)), self._area_m)
        out_of_area = (new_xy != target_xy).any(dim=-1)
        speed_m_s = torch.linalg.vector_norm(new_xy - self.uav_xy_m, dim=-1) / self.config.slot_s
        self.uav_xy_m = new_xy
        return new_xy, speed_m_s, out_of_area

    def _charge(
        self, uav_xy_m: torch.Tensor, tx_power_W: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """WPT to the sensors within D_max (eqs. 1–2). Returns the slant distances [m], the in-range
        mask and the harvested power [W]; accumulates the harvested energy."""
        dist_m = physics.distance_m(uav_xy_m, self.sensor_xy_m, self.config.area.altitude_m)
        in_range = dist_m <= self.coverage_m
        harvested_W = self._rectified_W(self._received_W(tx_power_W, dist_m)) * in_range
        self.harvested_J += harvested_W * self.config.slot_s
        return dist_m, in_range, harvested_W

    def _received_W(self, tx_power_W: torch.Tensor, dist_m: torch.Tensor) -> torch.Tensor:
        """Friis (eq. 1) at each distance, the transmit power broadcast over the last dim [W]."""
        wpt = self.config.wpt
        return physics.friis_received_power_W(
            tx_power_W.unsqueeze(-1),
            dist_m,
            wavelength_m=wpt.wavelength_m,
            gain_tx_dBi=wpt.gain_tx_dBi,
            gain_rx_dBi=wpt.gain_rx_dBi,
            path_loss_exponent=wpt.path_loss_exponent,
        )

    def _rectified_W(self, received_W: torch.Tensor) -> torch.Tensor:
        """The non-linear rectifier (eq. 2) on the received RF power [W]."""
        wpt = self.config.wpt
        return physics.harvested_power_W(
            received_W,
            sensitivity_W=wpt.sensitivity_W,
            saturation_W=wpt.saturation_W,
            poly_coeffs_dBm=wpt.efficiency_poly_dBm,
        )

    def _arrivals(self) -> torch.Tensor:
        """Data arrivals: Bernoulli occurrence, normal volume clipped at zero. Returns the new bits per sensor."""
        traffic = self.config.traffic
        arrives = self._rand(self.queue_bits.shape) < traffic.arrival_probability
        volume = (traffic.volume_mean_bits + traffic.volume_std_bits * self._randn(self.queue_bits.shape)).clamp_min(
            0.0
        )
        generated = volume * arrives
        self.queue_bits += generated
        self.generated_total_bits += generated
        return generated

    def _channel_gain(self, dist_m: torch.Tensor) -> torch.Tensor:
        """|h_i|² of the uplink (eqs. 3–5): its expectation, or a per-slot draw with fading="sampled"."""
        cfg, channel = self.config, self.config.channel
        p_los = physics.los_probability(
            physics.elevation_angle_deg(cfg.area.altitude_m, dist_m), C=channel.los_C, D=channel.los_D
        )
        if channel.fading == "expected":
            return physics.expected_channel_gain(
                dist_m,
                p_los,
                beta0=channel.beta0,
                path_loss_exponent=channel.path_loss_exponent,
                nlos_kappa=channel.nlos_kappa,
            )
        is_los = self._rand(p_los.shape) < p_los
        large_scale = physics.large_scale_gain(
            dist_m,
            is_los,
            beta0=channel.beta0,
            path_loss_exponent=channel.path_loss_exponent,
            nlos_kappa=channel.nlos_kappa,
        )
        real, imag = self._randn(is_los.shape), self._randn(is_los.shape)
        return large_scale * physics.small_scale_power(is_los, real, imag, rician_K=channel.rician_K)

    def _uplink(
        self, dist_m: torch.Tensor, in_range: torch.Tensor, harvested_W: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Uplink (eq. 6, C6): harvest-then-transmit with the harvested power, among the sensors in
        range with energy and data, by the configured access scheme. Returns rates [bit/s] and the
        bits collected per sensor; drains the queues."""
        channel = self.config.channel
        gain = self._channel_gain(dist_m)
        served = in_range & (harvested_W > 0) & (self.queue_bits > 0)
        rates = self._access(served, harvested_W, gain, bandwidth_Hz=channel.bandwidth_Hz, noise_W=channel.noise_W)
        rate_bps = physics.apply_rate_threshold(rates, channel.rate_threshold_bps)
        collected = physics.collected_bits(rate_bps, self.queue_bits, self.config.slot_s)
        self.queue_bits = (self.queue_bits - collected).clamp_min(0.0)
        self.collected_total_bits += collected
        return rate_bps, collected

    def _energy(
        self, tx_power_W: torch.Tensor, speed_m_s: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The UAV's energy of the slot (section II-D): charging, propulsion and their sum [J]."""
        slot_s = self.config.slot_s
        charging_J = physics.charging_energy_J(tx_power_W, slot_s)
        propulsion_J = physics.propulsion_energy_J(physics.rotary_wing_power_W(speed_m_s, **self._propulsion), slot_s)
        return charging_J, propulsion_J, physics.uav_energy_J(charging_J, propulsion_J)

    def _fairness_and_data(self, collected: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Jain's fairness of the cumulative shares (eq. 7) and the slot's collected data D[t] [bit]."""
        shares = self.harvested_J if self.config.reward.fairness_over == "energy" else self.collected_total_bits
        return physics.jain_fairness(shares), collected.sum(dim=-1)

    def _reward(
        self, energy_J: torch.Tensor, data_bits: torch.Tensor, fairness: torch.Tensor, out_of_area: torch.Tensor
    ) -> torch.Tensor:
        """r = −α E/E_ref + β D/D_ref + γ F + r^P (eq. 11, normalised)."""
        rw = self.config.reward
        return physics.normalised_reward(
            energy_J,
            data_bits,
            fairness,
            out_of_area.to(energy_J.dtype),
            alpha=rw.alpha,
            beta=rw.beta,
            gamma=rw.gamma,
            energy_ref_J=self.config.energy_ref_J,
            data_ref_bits=rw.data_ref_bits,
            out_of_area_penalty=rw.out_of_area_penalty,
        )

    # ------------------------------------------------------------------ observation
    def _observation(self) -> torch.Tensor:
        area = self._area_m
        parts = [
            self.uav_xy_m / area,
            self._sensor_obs,
            (self.queue_bits <= 0).float(),  # f_i = 1 once all of sensor i's data is uploaded
        ]
        if self.layout.rich:
            mean_volume = max(self.config.traffic.volume_mean_bits, 1.0)
            largest = self.harvested_J.amax(dim=-1, keepdim=True).clamp_min(1e-30)
            parts += [
                self.queue_bits / (self.queue_bits + mean_volume),
                self.harvested_J / largest,
                (1.0 - self.slot.float() / self.config.horizon_slots).unsqueeze(-1),
            ]
        return torch.cat(parts, dim=-1)  # every part is a ratio in [0, 1] by construction
