"""The paper's system model (section II) as pure, batched torch functions in SI units.

Every function broadcasts over leading dimensions (environments, sensors) and has no state.
Equation numbers follow the order of the equations in the paper's LaTeX source
(``docs/model.md`` lists them next to each function); "inline" marks formulas the paper gives
in running text. Powers are in W, distances in m, angles in degrees, rates in bit/s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

SPEED_OF_LIGHT_M_S = 299_792_458.0


def db_to_linear(value_dB: float | Tensor) -> float | Tensor:
    """Power ratio from decibels: 10^(x/10) [dB → linear]."""
    if isinstance(value_dB, Tensor):
        return torch.pow(10.0, value_dB / 10.0)
    return 10.0 ** (value_dB / 10.0)


def dbm_to_watt(power_dBm: float | Tensor) -> float | Tensor:
    """Power from dBm: 10^(x/10) mW [dBm → W]."""
    if isinstance(power_dBm, Tensor):
        return torch.pow(10.0, power_dBm / 10.0) * 1e-3
    return 10.0 ** (power_dBm / 10.0) * 1e-3


def watt_to_dbm(power_W: Tensor) -> Tensor:
    """Power in dBm: 10 log10(P / 1 mW) [W → dBm]; −inf for zero power."""
    return 10.0 * torch.log10(power_W / 1e-3)


def wavelength_m(carrier_Hz: float) -> float:
    """Carrier wavelength λ = c / f [Hz → m]."""
    return SPEED_OF_LIGHT_M_S / carrier_Hz


def distance_m(uav_xy_m: Tensor, sensor_xy_m: Tensor, altitude_m: float) -> Tensor:
    """UAV–sensor distance d_i = ‖c^U − c_i^SN‖ (section II-A) of a UAV at ``altitude_m`` over sensors
    on the ground: sqrt(h_i² + z²) from the horizontal offset h_i [m]; (..., 2) and (..., N, 2) → (..., N)."""
    offset_m = sensor_xy_m - uav_xy_m.unsqueeze(-2)
    return torch.sqrt((offset_m * offset_m).sum(dim=-1) + altitude_m**2)


def friis_received_power_W(
    tx_power_W: Tensor,
    distance_m: Tensor,
    *,
    wavelength_m: float,
    gain_tx_dBi: float = 0.0,
    gain_rx_dBi: float = 0.0,
    path_loss_exponent: float = 2.0,
) -> Tensor:
    """Received RF power P^r = P_w G_T G_R λ² / ((4π)² d^α) (eq. 1) [W]."""
    gains = db_to_linear(gain_tx_dBi + gain_rx_dBi)
    return tx_power_W * gains * wavelength_m**2 / ((4.0 * math.pi) ** 2 * distance_m**path_loss_exponent)


def rectifier_efficiency(received_power_W: Tensor, poly_coeffs_dBm: Sequence[float]) -> Tensor:
    """Rectifier efficiency η(P^r) = Σ_k c_k x^k with x = P^r in dBm (eq. 2's η(·)) [dimensionless]."""
    x = watt_to_dbm(received_power_W.clamp_min(1e-30))
    efficiency = torch.zeros_like(x)
    for coeff in reversed(poly_coeffs_dBm):  # Horner's rule
        efficiency = efficiency * x + coeff
    return efficiency


def harvested_power_W(
    received_power_W: Tensor,
    *,
    sensitivity_W: float,
    saturation_W: float,
    poly_coeffs_dBm: Sequence[float],
) -> Tensor:
    """Non-linear rectifier output P^H: 0 below P_min, η(P^r)P^r up to P_max, then saturated (eq. 2) [W]."""
    clipped = received_power_W.clamp(max=saturation_W)
    harvested = rectifier_efficiency(clipped, poly_coeffs_dBm) * clipped
    return torch.where(received_power_W >= sensitivity_W, harvested, torch.zeros_like(harvested))


def elevation_angle_deg(altitude_m: float | Tensor, distance_m: Tensor) -> Tensor:
    """Elevation angle θ = (180/π) asin(z / d) (text of eq. 4) [deg]."""
    return torch.rad2deg(torch.asin((altitude_m / distance_m).clamp(max=1.0)))


def los_probability(elevation_deg: Tensor, *, C: float, D: float) -> Tensor:
    """Probability of a line-of-sight link P_LoS = 1 / (1 + C exp(−D(θ − C))) (eq. 4) [probability]."""
    return torch.sigmoid(D * (elevation_deg - C) - math.log(C))


def large_scale_gain(
    distance_m: Tensor, is_los: Tensor, *, beta0: float, path_loss_exponent: float, nlos_kappa: float
) -> Tensor:
    """Large-scale channel gain β_i = β0 d^−α (LoS) or κ β0 d^−α (NLoS) (eq. 3) [linear power gain]."""
    los_gain = beta0 * distance_m ** (-path_loss_exponent)
    return torch.where(is_los, los_gain, nlos_kappa * los_gain)


def expected_channel_gain(
    distance_m: Tensor,
    los_prob: Tensor,
    *,
    beta0: float,
    path_loss_exponent: float,
    nlos_kappa: float,
) -> Tensor:
    """Expected channel power gain E|h|² = (P_LoS + P_NLoS κ) β0 d^−α (eq. 5) [linear power gain]."""
    return (los_prob + (1.0 - los_prob) * nlos_kappa) * beta0 * distance_m ** (-path_loss_exponent)


def sample_small_scale_power(is_los: Tensor, *, rician_K: float, generator: torch.Generator | None = None) -> Tensor:
    """Small-scale fading power |h̃|² with E = 1, drawn: Rician(K) for LoS, Rayleigh for NLoS (section II-C) [linear]."""
    shape, device = is_los.shape, is_los.device
    real = torch.randn(shape, generator=generator, device=device)
    imag = torch.randn(shape, generator=generator, device=device)
    return small_scale_power(is_los, real, imag, rician_K=rician_K)


def small_scale_power(is_los: Tensor, real: Tensor, imag: Tensor, *, rician_K: float) -> Tensor:
    """|h̃|² from two standard normal draws per link: Rician(K) for LoS, Rayleigh for NLoS (section II-C) [linear]."""
    # Rician: deterministic LoS component of power K/(K+1) plus scattered power 1/(K+1).
    los_amp = math.sqrt(rician_K / (rician_K + 1.0))
    scatter = math.sqrt(0.5 / (rician_K + 1.0))
    rician = (los_amp + scatter * real) ** 2 + (scatter * imag) ** 2
    rayleigh = 0.5 * (real**2 + imag**2)
    return torch.where(is_los, rician, rayleigh)


# ------------------------------------------------------------------ uplink multiple access (eq. 6)
# Every scheme has the same interface: the served mask (..., N), each sensor's transmit power
# P^H (..., N) [W] and channel power gain |h|² (..., N), the total band B [Hz] and the noise power
# σ² over that band [W] (noise density σ²/B); it returns R_i (..., N) [bit/s], 0 where unserved.


def ofdma_bandwidth_Hz(served: Tensor, total_bandwidth_Hz: float) -> Tensor:
    """Equal OFDMA split B_i = B / |served| among the served sensors, 0 for the others (eq. 6's B_i) [Hz]."""
    n_served = served.sum(dim=-1, keepdim=True).clamp_min(1)
    return torch.where(
        served, total_bandwidth_Hz / n_served, torch.zeros((), dtype=torch.get_default_dtype(), device=served.device)
    )


def uplink_rate_bps(
    bandwidth_Hz: Tensor, tx_power_W: Tensor, channel_gain: Tensor, *, noise_W: float | Tensor
) -> Tensor:
    """Shannon rate R = B_i log2(1 + P^H |h|² / σ_i²) on a band B_i with noise σ_i² (eq. 6) [bit/s]."""
    return bandwidth_Hz * torch.log2(1.0 + tx_power_W * channel_gain / noise_W)


def ofdma_rates_bps(
    served: Tensor, tx_power_W: Tensor, channel_gain: Tensor, *, bandwidth_Hz: float, noise_W: float
) -> Tensor:
    """OFDMA: sub-band B_i = B/K each, noise σ² B_i / B in it (eq. 6 with per-sub-band noise) [bit/s]."""
    band = ofdma_bandwidth_Hz(served, bandwidth_Hz).to(tx_power_W.dtype)
    noise = noise_W * band / bandwidth_Hz
    rate = uplink_rate_bps(band, tx_power_W, channel_gain, noise_W=noise.clamp_min(torch.finfo(noise.dtype).tiny))
    return torch.where(served, rate, torch.zeros_like(rate))


def tdma_rates_bps(
    served: Tensor, tx_power_W: Tensor, channel_gain: Tensor, *, bandwidth_Hz: float, noise_W: float
) -> Tensor:
    """TDMA: the whole band for 1/K of the slot, R_i = (B/K) log2(1 + P^H |h|² / σ²); also the paper's
    literal eq. 6 (sub-band B/K with the full-band noise σ²) [bit/s]."""
    share = 1.0 / served.sum(dim=-1, keepdim=True).clamp_min(1).to(tx_power_W.dtype)
    rate = share * uplink_rate_bps(torch.full_like(tx_power_W, bandwidth_Hz), tx_power_W, channel_gain, noise_W=noise_W)
    return torch.where(served, rate, torch.zeros_like(rate))


def noma_rates_bps(
    served: Tensor, tx_power_W: Tensor, channel_gain: Tensor, *, bandwidth_Hz: float, noise_W: float
) -> Tensor:
    """Uplink NOMA with successive interference cancellation: all served sensors share the whole
    band; the UAV decodes them in decreasing channel gain, each against the sensors not yet
    decoded, R_k = B log2(1 + P_k|h_k|² / (σ² + Σ_{j after k} P_j|h_j|²)) (Ding et al., IEEE JSAC
    2017, eq. 3; Zhang et al., IEEE Commun. Lett. 2016) [bit/s]."""
    # Unserved sensors transmit nothing, so where they fall in the order does not matter.
    received = torch.where(served, tx_power_W * channel_gain, torch.zeros_like(tx_power_W))
    order = torch.argsort(channel_gain, dim=-1, descending=True, stable=True)
    received_sorted = received.gather(-1, order)
    # Σ_{j after k}: a reversed cumulative sum shifted by one (no subtraction, so no cancellation).
    from_k = received_sorted.flip(-1).cumsum(-1).flip(-1)
    later = torch.cat([from_k[..., 1:], torch.zeros_like(from_k[..., :1])], dim=-1)
    rate_sorted = bandwidth_Hz * torch.log2(1.0 + received_sorted / (noise_W + later))
    rate = torch.empty_like(rate_sorted).scatter_(-1, order, rate_sorted)
    return torch.where(served, rate, torch.zeros_like(rate))


ACCESS_SCHEMES = {"ofdma": ofdma_rates_bps, "tdma": tdma_rates_bps, "noma": noma_rates_bps}


def apply_rate_threshold(rate_bps: Tensor, threshold_bps: float) -> Tensor:
    """Minimum-rate constraint C6: a link below R_th carries nothing (eq. 8g) [bit/s]."""
    return torch.where(rate_bps >= threshold_bps, rate_bps, torch.zeros_like(rate_bps))


def rotary_wing_power_W(
    speed_m_s: Tensor,
    *,
    blade_profile_W: float,
    induced_W: float,
    tip_speed_m_s: float,
    induced_velocity_m_s: float,
    fuselage_drag_ratio: float,
    air_density_kg_m3: float,
    rotor_solidity: float,
    rotor_disc_area_m2: float,
) -> Tensor:
    """Rotary-wing propulsion power P(V) of Zeng, Xu & Zhang (TWC 2019, eq. 12) (section II-D, inline) [W]."""
    v2 = speed_m_s**2
    v0_2 = induced_velocity_m_s**2
    blade = blade_profile_W * (1.0 + 3.0 * v2 / tip_speed_m_s**2)
    induced = induced_W * torch.sqrt(torch.sqrt(1.0 + v2**2 / (4.0 * v0_2**2)) - v2 / (2.0 * v0_2))
    parasite = 0.5 * fuselage_drag_ratio * air_density_kg_m3 * rotor_solidity * rotor_disc_area_m2 * speed_m_s**3
    return blade + induced + parasite


def charging_energy_J(tx_power_W: Tensor, slot_s: float) -> Tensor:
    """WPT energy spent by the UAV E^C = P_w t_d (section II-D, inline) [J]."""
    return tx_power_W * slot_s


def propulsion_energy_J(propulsion_power_W: Tensor, slot_s: float) -> Tensor:
    """Propulsion energy of one slot E^P = P(V) t_d at constant speed V (section II-D, inline) [J]."""
    return propulsion_power_W * slot_s


def uav_energy_J(charging_J: Tensor, propulsion_J: Tensor) -> Tensor:
    """Total UAV energy of a slot E = E^C + E^P (section II-D, inline) [J]."""
    return charging_J + propulsion_J


def collected_bits(rate_bps: Tensor, queue_bits: Tensor, slot_s: float) -> Tensor:
    """Bits uploaded in a slot: min(queue, R_i t_d), the per-sensor term of D[t] (section II-C, inline) [bit]."""
    return torch.minimum(queue_bits, rate_bps * slot_s)


def jain_fairness(amounts: Tensor) -> Tensor:
    """Jain's index (Σx)² / (N Σx²) over the last dim, 0 when every x is 0 (eq. 7) [dimensionless]."""
    # Scale by the largest share first: harvested energies are µJ and their squares would underflow.
    largest = amounts.amax(dim=-1, keepdim=True)
    shares = amounts / largest.clamp_min(torch.finfo(amounts.dtype).tiny)
    squares = (shares**2).sum(dim=-1)
    # The largest share is 1 whenever any is positive, so the clamp acts only when all are 0: then
    # the index is 0/N = 0 (0/0 defined as 0: nobody has been served, so no fairness is earned).
    return shares.sum(dim=-1) ** 2 / (amounts.shape[-1] * squares.clamp_min(1.0))


def normalised_reward(
    energy_J: Tensor,
    data_bits: Tensor,
    fairness: Tensor,
    out_of_area: Tensor,
    *,
    alpha: float,
    beta: float,
    gamma: float,
    energy_ref_J: float,
    data_ref_bits: float,
    out_of_area_penalty: float,
) -> Tensor:
    """Slot reward r = −α E/E_ref + β D/D_ref + γ F + r^P (eq. 11, each term normalised) [dimensionless]."""
    return (
        -alpha * energy_J / energy_ref_J
        + beta * data_bits / data_ref_bits
        + gamma * fairness
        + out_of_area_penalty * out_of_area
    )


# ------------------------------------------------------------------ a fleet of K UAVs (docs/fleet.md)
# Tensors carry the UAVs on the second-to-last dim: (..., K, N) for a UAV–sensor quantity.


def combined_received_power_W(received_W: Tensor, in_range: Tensor) -> Tensor:
    """RF power at each sensor from all UAVs within D_max, carriers added incoherently,
    P^r_i = Σ_k 1[d_ik ≤ D_max] P^r_ik (docs/fleet.md, eq. F1); (..., K, N) → (..., N) [W]."""
    return (received_W * in_range).sum(dim=-2)


def strongest_association(channel_gain: Tensor, in_range: Tensor) -> Tensor:
    """Each sensor uploads to the UAV in range with the largest |h_ik|² this slot (the lowest index
    on a tie), a_ik ∈ {0, 1} (docs/fleet.md, eq. F2); (..., K, N) → bool (..., K, N)."""
    masked = torch.where(in_range, channel_gain, torch.full_like(channel_gain, -1.0))
    # The first UAV at the maximum, found by comparing with amax UAV by UAV: argmax over a middle
    # dimension is ≈ 20× slower on CPU (12 ms a slot at B = 4096) and was most of a fleet step's time.
    top = masked.amax(dim=-2)
    taken = torch.zeros_like(top, dtype=torch.bool)
    chosen = []
    for k in range(masked.shape[-2]):
        first = (masked[..., k, :] == top) & ~taken
        taken |= first
        chosen.append(first)
    return torch.stack(chosen, dim=-2) & in_range


def collisions(uav_xy_m: Tensor, min_separation_m: float) -> Tensor:
    """UAV k collides when another UAV is closer than d_min horizontally (one altitude),
    c_k = 1[min_{j≠k} ‖c_k − c_j‖ < d_min] (docs/fleet.md, eq. F3); (..., K, 2) → bool (..., K)."""
    offset_m = uav_xy_m.unsqueeze(-2) - uav_xy_m.unsqueeze(-3)  # (..., K, K, 2)
    gap_m = torch.linalg.vector_norm(offset_m, dim=-1)
    k = uav_xy_m.shape[-2]
    others = ~torch.eye(k, dtype=torch.bool, device=uav_xy_m.device)
    return ((gap_m < min_separation_m) & others).any(dim=-1)
