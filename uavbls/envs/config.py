"""Typed schema of the simulator's parameters: the defaults are the scenario of
``shared/reference/parameters.md`` (documented with sources in ``docs/model.md``).

Each group is a dataclass; Hydra stores them in its ConfigStore (``uavbls.config.schema``), so a
misspelled key or a wrongly typed value fails when the config is composed, and
``__post_init__`` rejects out-of-range or inconsistent values with a message naming the field.
A field with a closed set of string choices is typed with a :class:`~uavbls.config.validation.Choice`
enum, so a value outside it fails at composition too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from uavbls.config.validation import Choice, ConfigError, convert_choices, require, require_positive
from uavbls.envs import physics

__all__ = [
    "Access",
    "ConfigError",
    "EnvConfig",
    "Fading",
    "FairnessOver",
    "FleetConfig",
    "FleetReward",
    "Layout",
    "Observation",
]


class Access(Choice):
    """``env.channel.access``: the multiple-access scheme, a key of ``physics.ACCESS_SCHEMES``."""

    ofdma = "ofdma"
    tdma = "tdma"
    noma = "noma"


class Fading(Choice):
    """``env.channel.fading``."""

    expected = "expected"
    sampled = "sampled"


class FairnessOver(Choice):
    """``env.reward.fairness_over``."""

    energy = "energy"
    data = "data"


class Layout(Choice):
    """``env.layout``."""

    fixed = "fixed"
    resample = "resample"


class FleetReward(Choice):
    """``env.fleet.reward``: what each UAV of a fleet is rewarded with."""

    team = "team"
    individual = "individual"


class Observation(Choice):
    """``env.observation``."""

    paper = "paper"
    rich = "rich"


assert set(Access) == set(physics.ACCESS_SCHEMES), "Access must name every scheme of physics.ACCESS_SCHEMES"


@dataclass
class AreaConfig:
    """Monitoring area, UAV altitude and start (constraints C1–C2; section IV-A)."""

    size_x_m: float = 400.0  # X_max − X_min; origin at the bottom-left corner
    size_y_m: float = 400.0  # Y_max − Y_min
    altitude_m: float = 50.0  # fixed flight altitude z^U
    start_x_m: float = 100.0  # initial UAV position (paper: (100, 100))
    start_y_m: float = 100.0

    def __post_init__(self) -> None:
        require_positive("env.area", size_x_m=self.size_x_m, size_y_m=self.size_y_m, altitude_m=self.altitude_m)
        require(
            0 <= self.start_x_m <= self.size_x_m,
            "env.area.start_x_m",
            self.start_x_m,
            f"must lie in [0, {self.size_x_m}]",
        )
        require(
            0 <= self.start_y_m <= self.size_y_m,
            "env.area.start_y_m",
            self.start_y_m,
            f"must lie in [0, {self.size_y_m}]",
        )


@dataclass
class UavConfig:
    """UAV action limits (constraints C3–C5) and rotary-wing propulsion (Zeng et al. 2019, Table I)."""

    max_move_x_m: float = 10.0  # x_max: largest |a^x| per slot
    max_move_y_m: float = 10.0  # y_max: largest |a^y| per slot
    tx_power_min_W: float = 0.0  # P_min^U
    tx_power_max_W: float = 10.0  # P_max^U
    weight_N: float = 20.0  # W, aircraft weight
    air_density_kg_m3: float = 1.225  # ρ
    rotor_radius_m: float = 0.4  # R
    rotor_disc_area_m2: float = 0.503  # A
    blade_angular_velocity_rad_s: float = 300.0  # Ω
    tip_speed_m_s: float = 120.0  # U_tip
    rotor_solidity: float = 0.05  # s
    profile_drag_coefficient: float = 0.012  # δ
    induced_power_correction: float = 0.1  # k
    fuselage_drag_ratio: float = 0.6  # d0

    def __post_init__(self) -> None:
        require_positive(
            "env.uav",
            max_move_x_m=self.max_move_x_m,
            max_move_y_m=self.max_move_y_m,
            tx_power_max_W=self.tx_power_max_W,
            weight_N=self.weight_N,
            air_density_kg_m3=self.air_density_kg_m3,
            rotor_radius_m=self.rotor_radius_m,
            rotor_disc_area_m2=self.rotor_disc_area_m2,
            blade_angular_velocity_rad_s=self.blade_angular_velocity_rad_s,
            tip_speed_m_s=self.tip_speed_m_s,
            rotor_solidity=self.rotor_solidity,
            profile_drag_coefficient=self.profile_drag_coefficient,
        )
        require(self.tx_power_min_W >= 0, "env.uav.tx_power_min_W", self.tx_power_min_W, "must be >= 0")
        require(
            self.tx_power_min_W < self.tx_power_max_W,
            "env.uav.tx_power_min_W",
            self.tx_power_min_W,
            f"must be < env.uav.tx_power_max_W={self.tx_power_max_W}",
        )
        require(
            self.induced_power_correction >= 0,
            "env.uav.induced_power_correction",
            self.induced_power_correction,
            "must be >= 0",
        )
        require(self.fuselage_drag_ratio >= 0, "env.uav.fuselage_drag_ratio", self.fuselage_drag_ratio, "must be >= 0")

    @property
    def blade_profile_W(self) -> float:
        """P0 = δ/8 ρ s A Ω³ R³ (Zeng et al. 2019, eq. 64)."""
        c = self
        return (
            c.profile_drag_coefficient
            / 8
            * c.air_density_kg_m3
            * c.rotor_solidity
            * c.rotor_disc_area_m2
            * (c.blade_angular_velocity_rad_s * c.rotor_radius_m) ** 3
        )

    @property
    def induced_W(self) -> float:
        """Pi = (1 + k) W^1.5 / sqrt(2 ρ A) (Zeng et al. 2019, eq. 64)."""
        return (
            (1 + self.induced_power_correction)
            * self.weight_N**1.5
            / math.sqrt(2 * self.air_density_kg_m3 * self.rotor_disc_area_m2)
        )

    @property
    def hover_power_W(self) -> float:
        """P(0) = P0 + Pi, the propulsion power in hover (Zeng et al. 2019, eq. 12 at V = 0)."""
        return self.blade_profile_W + self.induced_W

    @property
    def induced_velocity_m_s(self) -> float:
        """v0 = sqrt(W / (2 ρ A)), mean rotor induced velocity in hover."""
        return math.sqrt(self.weight_N / (2 * self.air_density_kg_m3 * self.rotor_disc_area_m2))

    def propulsion_kwargs(self) -> dict[str, float]:
        """Keyword arguments of :func:`uavbls.envs.physics.rotary_wing_power_W`."""
        return {
            "blade_profile_W": self.blade_profile_W,
            "induced_W": self.induced_W,
            "tip_speed_m_s": self.tip_speed_m_s,
            "induced_velocity_m_s": self.induced_velocity_m_s,
            "fuselage_drag_ratio": self.fuselage_drag_ratio,
            "air_density_kg_m3": self.air_density_kg_m3,
            "rotor_solidity": self.rotor_solidity,
            "rotor_disc_area_m2": self.rotor_disc_area_m2,
        }


@dataclass
class WptConfig:
    """Downlink WPT (eq. 1) and the non-linear rectifier (eq. 2)."""

    carrier_Hz: float = 915e6  # ISM band of common RF harvesters; λ = 0.328 m
    gain_tx_dBi: float = 0.0  # G_T, omnidirectional (paper, section II-A)
    gain_rx_dBi: float = 0.0  # G_R
    path_loss_exponent: float = 2.0  # Friis exponent (free space)
    sensitivity_dBm: float = -30.0  # P_min: ultra-low-power rectenna sensitivity (our assumption)
    saturation_dBm: float = -10.0  # P_max: rectifier saturation (our assumption)
    # η(x) = Σ c_k x^k with x in dBm: a quadratic fit through 3 % at −30 dBm, 22 % at −20 dBm and
    # 35 % at −10 dBm (our assumption, in the range reported for ultra-low-power rectennas).
    efficiency_poly_dBm: list[float] = field(default_factory=lambda: [0.42, 0.004, -0.0003])
    # D_max; None derives it as the slant distance where P_max^U just reaches P_min (≈ 82.4 m).
    coverage_m: float | None = None

    def __post_init__(self) -> None:
        require_positive("env.wpt", carrier_Hz=self.carrier_Hz, path_loss_exponent=self.path_loss_exponent)
        require(
            self.sensitivity_dBm < self.saturation_dBm,
            "env.wpt.sensitivity_dBm",
            self.sensitivity_dBm,
            f"must be < env.wpt.saturation_dBm={self.saturation_dBm}",
        )
        require(
            len(self.efficiency_poly_dBm) > 0,
            "env.wpt.efficiency_poly_dBm",
            self.efficiency_poly_dBm,
            "needs at least one coefficient",
        )
        if self.coverage_m is not None:
            require_positive("env.wpt", coverage_m=self.coverage_m)
        # η must be a valid efficiency over the rectifier's operating range.
        for p_dBm in (self.sensitivity_dBm, self.saturation_dBm):
            eta = sum(c * p_dBm**k for k, c in enumerate(self.efficiency_poly_dBm))
            require(
                0.0 <= eta <= 1.0,
                "env.wpt.efficiency_poly_dBm",
                self.efficiency_poly_dBm,
                f"η({p_dBm} dBm)={eta:.3f} must lie in [0, 1]",
            )

    @property
    def wavelength_m(self) -> float:
        return physics.wavelength_m(self.carrier_Hz)

    @property
    def sensitivity_W(self) -> float:
        return float(physics.dbm_to_watt(self.sensitivity_dBm))

    @property
    def saturation_W(self) -> float:
        return float(physics.dbm_to_watt(self.saturation_dBm))

    def derived_coverage_m(self, tx_power_max_W: float) -> float:
        """Slant distance at which eq. 1 with P_max^U equals P_min."""
        gains = float(physics.db_to_linear(self.gain_tx_dBi + self.gain_rx_dBi))
        ratio = tx_power_max_W * gains * self.wavelength_m**2 / ((4 * math.pi) ** 2 * self.sensitivity_W)
        return ratio ** (1.0 / self.path_loss_exponent)


@dataclass
class ChannelConfig:
    """Uplink air-to-ground channel (eqs. 3–6) and constraint C6."""

    los_C: float = 9.61  # Al-Hourani et al. 2014, urban S-curve parameter C
    los_D: float = 0.16  # urban S-curve parameter D
    nlos_kappa: float = 0.2  # κ, extra NLoS attenuation (−7 dB)
    beta0_dB: float = -30.0  # β0, path loss at 1 m
    path_loss_exponent: float = 2.2  # α of the uplink
    noise_dBm: float = -110.0  # σ² over the whole uplink band B (a sub-band of width B_i carries σ² B_i / B)
    bandwidth_Hz: float = 1e6  # total uplink bandwidth B
    # Multiple access among the served sensors (docs/model.md §1): "ofdma" (equal sub-bands, noise
    # per sub-band), "tdma" (equal time shares of the whole band; also the paper's literal eq. 6,
    # which keeps the full-band noise on each sub-band), "noma" (whole band, SIC by channel gain).
    access: Access = Access.ofdma
    rate_threshold_bps: float = 1e5  # R_th (C6)
    # "expected": E|h|² of eq. 5 (the paper's model); "sampled": per-slot LoS draw with P_LoS plus
    # Rician(K) small-scale fading for LoS and Rayleigh for NLoS.
    fading: Fading = Fading.expected
    rician_K_dB: float = 10.0  # K-factor of the LoS Rician fading, used when fading="sampled"

    def __post_init__(self) -> None:
        convert_choices(self, "env.channel")
        require_positive(
            "env.channel",
            los_C=self.los_C,
            los_D=self.los_D,
            path_loss_exponent=self.path_loss_exponent,
            bandwidth_Hz=self.bandwidth_Hz,
        )
        require(0 < self.nlos_kappa <= 1, "env.channel.nlos_kappa", self.nlos_kappa, "must lie in (0, 1]")
        require(self.rate_threshold_bps >= 0, "env.channel.rate_threshold_bps", self.rate_threshold_bps, "must be >= 0")

    @property
    def beta0(self) -> float:
        return float(physics.db_to_linear(self.beta0_dB))

    @property
    def noise_W(self) -> float:
        return float(physics.dbm_to_watt(self.noise_dBm))

    @property
    def rician_K(self) -> float:
        return float(physics.db_to_linear(self.rician_K_dB))


@dataclass
class TrafficConfig:
    """Data arrivals at each BLS (section IV-A): Bernoulli occurrence, normal volume clipped at 0."""

    arrival_probability: float = 0.3  # chance a BLS generates new data in a slot
    volume_mean_bits: float = 5e5  # mean of the normal data volume
    volume_std_bits: float = 1e5  # standard deviation of the data volume

    def __post_init__(self) -> None:
        require(
            0 <= self.arrival_probability <= 1,
            "env.traffic.arrival_probability",
            self.arrival_probability,
            "must lie in [0, 1]",
        )
        require(self.volume_mean_bits >= 0, "env.traffic.volume_mean_bits", self.volume_mean_bits, "must be >= 0")
        require(self.volume_std_bits >= 0, "env.traffic.volume_std_bits", self.volume_std_bits, "must be >= 0")


@dataclass
class RewardConfig:
    """r = −α E/E_ref + β D/D_ref + γ F + r^P (the paper's eq. 11, normalised)."""

    alpha: float = 1.0  # weight of the UAV energy term
    beta: float = 1.0  # weight of the collected-data term
    gamma: float = 1.0  # weight of the fairness term
    energy_ref_J: float | None = None  # E_ref; None = one slot of hovering, P(0) t_d, of the configured UAV (168.48 J)
    data_ref_bits: float = 1e6  # D_ref
    out_of_area_penalty: float = -1.0  # r^P for an action that would leave the area
    # "energy": the harvested energy (the paper's eq. 7); "data": the cumulative collected bits
    fairness_over: FairnessOver = FairnessOver.energy

    def __post_init__(self) -> None:
        convert_choices(self, "env.reward")
        for name in ("alpha", "beta", "gamma"):
            value = getattr(self, name)
            require(math.isfinite(value) and value >= 0, f"env.reward.{name}", value, "must be a finite number >= 0")
        require_positive("env.reward", data_ref_bits=self.data_ref_bits)
        if self.energy_ref_J is not None:
            require_positive("env.reward", energy_ref_J=self.energy_ref_J)
        require(
            self.out_of_area_penalty <= 0,
            "env.reward.out_of_area_penalty",
            self.out_of_area_penalty,
            "must be <= 0 (a penalty)",
        )


@dataclass
class FleetConfig:
    """A fleet of ``env.n_uavs`` UAVs over the same sensors (docs/fleet.md); with one UAV none of
    these fields has any effect."""

    # [[x, y], ...] one start per UAV [m]; None: the paper's start (env.area.start_*) turned by
    # k · 360°/K about the area's centre for UAV k, so UAV 0 starts where the single UAV does.
    start_positions_m: list[list[float]] | None = None
    # Two UAVs closer than this (horizontally; they fly at one altitude) collide: each is
    # penalised by collision_penalty in that slot. Penalised, not prevented, so that an action's
    # effect on the position stays the single UAV's (a clipped move), and the learners see the cost.
    min_separation_m: float = 10.0
    collision_penalty: float = -1.0  # r^C per UAV per slot in a collision (the size of r^P)
    # "team": every UAV gets the fleet's reward (the paper's terms over the fleet: data and fairness
    # over all sensors, energy summed over the UAVs); "individual": UAV k gets −α E_k/E_ref +
    # β D_k/D_ref + γ F + its own penalties, D_k the bits it collected.
    reward: FleetReward = FleetReward.team

    def __post_init__(self) -> None:
        convert_choices(self, "env.fleet")
        require(
            math.isfinite(self.min_separation_m) and self.min_separation_m >= 0,
            "env.fleet.min_separation_m",
            self.min_separation_m,
            "must be a finite number >= 0",
        )
        require(
            self.collision_penalty <= 0,
            "env.fleet.collision_penalty",
            self.collision_penalty,
            "must be <= 0 (a penalty)",
        )


@dataclass
class EnvConfig:
    """The UAV–BLS scenario: every parameter of the simulator."""

    n_sensors: int = 20  # N_SN
    slot_s: float = 1.0  # t_d
    horizon_slots: int = 200  # T; the episode truncates after T slots
    # "fixed": one layout drawn from layout_seed for the env's lifetime; "resample": a new uniform
    # layout for every episode of every batch row.
    layout: Layout = Layout.fixed
    layout_seed: int = 0  # seed of the fixed layout, separate from the episode seed so that
    # evaluation on held-out seeds keeps the sensor map and varies only the traffic and fading
    sensor_positions_m: list[list[float]] | None = None  # explicit [[x, y], ...]; overrides layout
    # "rich": the paper's state + each sensor's queue and harvested-energy share and the time left
    # (docs/model.md §3.1). The default because the paper's state ("paper": UAV, sensor positions,
    # flags) omits what the reward's fairness term is computed from, so it is not Markov, and with
    # "rich" SAC-PP, PPO and TD3 learned far more in the same time (docs/algorithms.md).
    observation: Observation = Observation.rich
    n_uavs: int = 1  # K, UAVs flying over the same sensors (docs/fleet.md); 1 = the paper's system
    fleet: FleetConfig = field(default_factory=FleetConfig)
    area: AreaConfig = field(default_factory=AreaConfig)
    uav: UavConfig = field(default_factory=UavConfig)
    wpt: WptConfig = field(default_factory=WptConfig)
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)

    def _require_points_in_area(self, name: str, points, count_field: str, count: int, each: str) -> None:
        """``points`` is a list of ``count`` [x, y] pairs, each inside the area; else an error naming ``name``."""
        require(
            len(points) == count and all(len(p) == 2 for p in points),
            name,
            points,
            f"must be a list of {count_field}={count} [x, y] pairs",
        )
        inside = all(0 <= x <= self.area.size_x_m and 0 <= y <= self.area.size_y_m for x, y in points)
        require(inside, name, points, f"{each} inside the area")

    def __post_init__(self) -> None:
        convert_choices(self, "env")
        require(self.n_sensors >= 1, "env.n_sensors", self.n_sensors, "must be an integer >= 1")
        require_positive("env", slot_s=self.slot_s)
        require(self.horizon_slots >= 1, "env.horizon_slots", self.horizon_slots, "must be an integer >= 1")
        if self.sensor_positions_m is not None:
            positions = self.sensor_positions_m
            self._require_points_in_area(
                "env.sensor_positions_m", positions, "env.n_sensors", self.n_sensors, "every sensor must lie"
            )
        require(self.n_uavs >= 1, "env.n_uavs", self.n_uavs, "must be an integer >= 1")
        starts = self.fleet.start_positions_m
        if starts is not None:
            self._require_points_in_area(
                "env.fleet.start_positions_m", starts, "env.n_uavs", self.n_uavs, "every UAV must start"
            )
        coverage = self.coverage_m
        require(
            coverage > self.area.altitude_m,
            "env.wpt.coverage_m",
            coverage,
            f"D_max must exceed env.area.altitude_m={self.area.altitude_m}, or no sensor is ever in range",
        )

    @property
    def energy_ref_J(self) -> float:
        """E_ref of the reward: the configured value, or one slot of hovering P(0) t_d [J]."""
        if self.reward.energy_ref_J is not None:
            return self.reward.energy_ref_J
        return self.uav.hover_power_W * self.slot_s

    @property
    def coverage_m(self) -> float:
        """D_max: the configured value or the one derived from P_max^U and P_min."""
        if self.wpt.coverage_m is not None:
            return self.wpt.coverage_m
        return self.wpt.derived_coverage_m(self.uav.tx_power_max_W)


def env_config_from_dict(fields: dict) -> EnvConfig:
    """An :class:`EnvConfig` from plain fields (nested groups as dicts, a record's ``config.env``),
    checked by its schema as Hydra would: an unknown or mistyped field is an error naming it."""
    from omegaconf import OmegaConf

    typed = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(EnvConfig), fields))
    assert isinstance(typed, EnvConfig)
    return typed
