"""Each function of ``uavbls.envs.physics`` against values computed by hand from its formula.

Reference numbers come from ``shared/reference/parameters.md`` (derived checks) or are
recomputed here with ``math`` from the written formula, independently of the implementation.
"""

from __future__ import annotations

import math

import pytest
import torch

from uavbls.envs import physics
from uavbls.envs.config import ChannelConfig, EnvConfig, UavConfig, WptConfig

F64 = torch.float64
LAMBDA_915_M = 299_792_458.0 / 915e6  # 0.32764 m


def t64(*values: float) -> torch.Tensor:
    return torch.tensor(values, dtype=F64)


def propulsion_W(speed_m_s: torch.Tensor, uav: UavConfig | None = None) -> torch.Tensor:
    return physics.rotary_wing_power_W(speed_m_s, **(uav or UavConfig()).propulsion_kwargs())


# --------------------------------------------------------------------------- dB conversions


def test_db_conversions_floats_and_tensors() -> None:
    assert physics.db_to_linear(-30.0) == pytest.approx(1e-3)
    assert physics.db_to_linear(10.0) == pytest.approx(10.0)
    assert physics.dbm_to_watt(-30.0) == pytest.approx(1e-6)
    assert physics.dbm_to_watt(30.0) == pytest.approx(1.0)
    torch.testing.assert_close(physics.db_to_linear(t64(-7.0, 0.0, 3.0)), t64(0.19952623, 1.0, 1.99526231))
    torch.testing.assert_close(physics.dbm_to_watt(t64(-110.0, 0.0)), t64(1e-14, 1e-3))
    torch.testing.assert_close(physics.watt_to_dbm(t64(1e-3, 1.0, 1e-6)), t64(0.0, 30.0, -30.0))
    powers = t64(3.7e-7, 2.5e-2, 10.0)
    torch.testing.assert_close(physics.dbm_to_watt(physics.watt_to_dbm(powers)), powers)
    assert physics.watt_to_dbm(t64(0.0)).item() == -math.inf


def test_wavelength_and_distance() -> None:
    assert physics.wavelength_m(915e6) == pytest.approx(0.327642, abs=1e-6)
    uav = torch.tensor([[0.0, 0.0], [10.0, 0.0]], dtype=F64)  # (B=2, 2), one UAV per row, 50 m up
    sensors = torch.tensor([[[0.0, 0.0], [30.0, 40.0]], [[130.0, 0.0], [10.0, 0.0]]], dtype=F64)
    torch.testing.assert_close(
        physics.distance_m(uav, sensors, 50.0),
        torch.tensor([[50.0, math.sqrt(50.0**2 + 50.0**2)], [math.hypot(120.0, 50.0), 50.0]], dtype=F64),
    )


# --------------------------------------------------------------------------- propulsion (Zeng et al. 2019)


def test_derived_rotor_constants() -> None:
    uav = UavConfig()
    assert uav.blade_profile_W == pytest.approx(79.86, abs=0.01)
    assert uav.induced_W == pytest.approx(88.63, abs=0.01)
    assert uav.induced_velocity_m_s == pytest.approx(4.03, abs=0.01)


def test_hover_power() -> None:
    assert propulsion_W(t64(0.0)).item() == pytest.approx(168.48, abs=0.01)


def test_minimum_power_speed_and_power_at_20_m_s() -> None:
    speeds = torch.linspace(0.0, 30.0, 3001, dtype=F64)
    power = propulsion_W(speeds)
    best = int(power.argmin())
    assert speeds[best].item() == pytest.approx(10.2, abs=0.05)
    assert power[best].item() == pytest.approx(126.0, abs=0.05)
    assert propulsion_W(t64(20.0)).item() == pytest.approx(178.3, abs=0.05)


def test_propulsion_matches_formula_at_an_arbitrary_speed() -> None:
    uav, v = UavConfig(), 7.3
    p0, pi, v0 = uav.blade_profile_W, uav.induced_W, uav.induced_velocity_m_s
    expected = (
        p0 * (1 + 3 * v**2 / 120.0**2)
        + pi * math.sqrt(math.sqrt(1 + v**4 / (4 * v0**4)) - v**2 / (2 * v0**2))
        + 0.5 * 0.6 * 1.225 * 0.05 * 0.503 * v**3
    )
    assert propulsion_W(t64(v)).item() == pytest.approx(expected, rel=1e-12)


def test_energies() -> None:
    torch.testing.assert_close(physics.charging_energy_J(t64(0.0, 4.0, 10.0), 2.0), t64(0.0, 8.0, 20.0))
    torch.testing.assert_close(physics.propulsion_energy_J(t64(168.48), 0.5), t64(84.24))
    torch.testing.assert_close(physics.uav_energy_J(t64(10.0), t64(168.48)), t64(178.48))


# --------------------------------------------------------------------------- WPT (eqs. 1–2)


def test_friis_below_and_at_offset() -> None:
    distance = t64(50.0, math.hypot(50.0, 50.0))
    received = physics.friis_received_power_W(t64(10.0), distance, wavelength_m=LAMBDA_915_M)
    dbm = physics.watt_to_dbm(received)
    assert dbm[0].item() == pytest.approx(-25.65, abs=0.01)
    assert dbm[1].item() == pytest.approx(-28.66, abs=0.01)
    one_watt = physics.friis_received_power_W(t64(1.0), t64(50.0), wavelength_m=LAMBDA_915_M)
    assert physics.watt_to_dbm(one_watt).item() == pytest.approx(-35.65, abs=0.01)


def test_friis_gains_and_exponent() -> None:
    base = physics.friis_received_power_W(t64(1.0), t64(20.0), wavelength_m=LAMBDA_915_M)
    gained = physics.friis_received_power_W(
        t64(1.0), t64(20.0), wavelength_m=LAMBDA_915_M, gain_tx_dBi=3.0, gain_rx_dBi=7.0
    )
    torch.testing.assert_close(gained / base, t64(10.0))
    steep = physics.friis_received_power_W(t64(1.0), t64(20.0), wavelength_m=LAMBDA_915_M, path_loss_exponent=3.0)
    torch.testing.assert_close(base / steep, t64(20.0))


POLY = (0.42, 0.004, -0.0003)  # the default fit: 3 % at −30 dBm, 22 % at −20 dBm, 35 % at −10 dBm
RECT = {"sensitivity_W": 1e-6, "saturation_W": 1e-4, "poly_coeffs_dBm": POLY}


def test_rectifier_efficiency_polynomial() -> None:
    eta = physics.rectifier_efficiency(t64(1e-6, 1e-5, 1e-4), POLY)
    torch.testing.assert_close(eta, t64(0.03, 0.22, 0.35))


def test_rectifier_regions() -> None:
    received = t64(0.99e-6, 1e-6, 1e-5, 1e-4, 1e-3, 1.0)
    harvested = physics.harvested_power_W(received, **RECT)
    assert harvested[0].item() == 0.0  # below P_min
    assert harvested[1].item() == pytest.approx(0.03 * 1e-6, rel=1e-9)  # at P_min: η P
    assert harvested[2].item() == pytest.approx(0.22 * 1e-5, rel=1e-9)
    at_max = 0.35 * 1e-4
    for value in harvested[3:].tolist():  # saturated: the value at P_max
        assert value == pytest.approx(at_max, rel=1e-9)
    # Right below the UAV at 10 W: −25.66 dBm, η = 0.42 + 0.004 x − 0.0003 x² ≈ 0.12 → ≈ 0.33 µW.
    received_below = 10.0 * LAMBDA_915_M**2 / ((4 * math.pi) ** 2 * 50.0**2)
    x = 10 * math.log10(received_below / 1e-3)
    expected = (0.42 + 0.004 * x - 0.0003 * x * x) * received_below
    got = physics.harvested_power_W(t64(received_below), **RECT).item()
    assert got == pytest.approx(expected, rel=1e-9)
    assert 0.3e-6 < got < 0.5e-6


# --------------------------------------------------------------------------- channel (eqs. 3–5)


def test_elevation_angle() -> None:
    angles = physics.elevation_angle_deg(50.0, t64(50.0, 100.0, 50.0 * math.sqrt(2.0), 49.9999))
    torch.testing.assert_close(angles, t64(90.0, 30.0, 45.0, 90.0))  # d < z is clamped to 90°


def test_los_probability() -> None:
    C, D = 9.61, 0.16
    p = physics.los_probability(t64(90.0, 45.0, 9.61), C=C, D=D)
    assert p[0].item() == pytest.approx(1.0, abs=1e-4)
    assert p[1].item() == pytest.approx(1.0 / (1.0 + C * math.exp(-D * (45.0 - C))), rel=1e-12)  # 0.96769
    assert p[1].item() == pytest.approx(0.96769, abs=1e-5)
    assert p[2].item() == pytest.approx(1.0 / (1.0 + C), rel=1e-12)  # θ = C
    suburban = physics.los_probability(t64(20.0), C=4.88, D=0.43).item()
    assert suburban == pytest.approx(1.0 / (1.0 + 4.88 * math.exp(-0.43 * (20.0 - 4.88))), rel=1e-12)


def test_large_scale_gain() -> None:
    d = t64(100.0, 100.0)
    gain = physics.large_scale_gain(d, torch.tensor([True, False]), beta0=1e-3, path_loss_exponent=2.2, nlos_kappa=0.2)
    los = 1e-3 * 100.0**-2.2
    torch.testing.assert_close(gain, t64(los, 0.2 * los))


def test_expected_gain_mixes_los_and_nlos() -> None:
    d = t64(70.0, 70.0, 70.0)
    p = t64(1.0, 0.0, 0.3)
    gain = physics.expected_channel_gain(d, p, beta0=1e-3, path_loss_exponent=2.2, nlos_kappa=0.2)
    los = 1e-3 * 70.0**-2.2
    torch.testing.assert_close(gain, t64(los, 0.2 * los, 0.3 * los + 0.7 * 0.2 * los))


@pytest.mark.parametrize("is_los", [True, False], ids=["rician", "rayleigh"])
def test_small_scale_fading_has_unit_mean(is_los: bool) -> None:
    generator = torch.Generator().manual_seed(1234)
    mask = torch.full((400_000,), is_los)
    power = physics.sample_small_scale_power(mask, rician_K=ChannelConfig().rician_K, generator=generator)
    assert power.min().item() >= 0.0
    # 400k draws: the mean's standard error is ≈ 0.0007 (Rician) and 0.0016 (Rayleigh).
    assert power.mean().item() == pytest.approx(1.0, abs=0.005)
    # Rayleigh power is exponential(1), variance 1; Rician(K) power has variance (1 + 2K) / (K + 1)².
    variance = power.var().item()
    k = 10.0
    assert variance == pytest.approx((1 + 2 * k) / (k + 1) ** 2 if is_los else 1.0, abs=0.01 if is_los else 0.03)


# --------------------------------------------------------------------------- uplink (eq. 6, C6)


def test_ofdma_split_sums_to_bandwidth() -> None:
    served = torch.tensor([[True, False, True, True], [False, False, False, False], [False, True, False, False]])
    bandwidth = physics.ofdma_bandwidth_Hz(served, 1e6)
    torch.testing.assert_close(bandwidth.sum(dim=-1), torch.tensor([1e6, 0.0, 1e6]))
    assert torch.all(bandwidth[~served] == 0)
    torch.testing.assert_close(bandwidth[0], torch.tensor([1e6 / 3, 0.0, 1e6 / 3, 1e6 / 3]))


def test_uplink_rate() -> None:
    # SNR = 1e-6 W × 1e-7 / 1e-14 W = 10 → R = B log2(11).
    rate = physics.uplink_rate_bps(t64(1e6, 2.5e5), t64(1e-6, 1e-6), t64(1e-7, 1e-7), noise_W=1e-14)
    torch.testing.assert_close(rate, t64(1e6 * math.log2(11.0), 2.5e5 * math.log2(11.0)))
    zero_power = physics.uplink_rate_bps(t64(1e6), t64(0.0), t64(1e-7), noise_W=1e-14)
    assert zero_power.item() == 0.0


def test_rate_threshold_c6() -> None:
    rates = t64(0.0, 5e4, 99_999.9, 1e5, 2e5)
    torch.testing.assert_close(physics.apply_rate_threshold(rates, 1e5), t64(0.0, 0.0, 0.0, 1e5, 2e5))


def test_collected_bits_is_bounded_by_queue() -> None:
    got = physics.collected_bits(t64(1e6, 1e6, 0.0), t64(3e5, 2e6, 5e5), 1.0)
    torch.testing.assert_close(got, t64(3e5, 1e6, 0.0))
    torch.testing.assert_close(physics.collected_bits(t64(1e6), t64(2e6), 0.5), t64(5e5))


# --------------------------------------------------------------------------- Jain's fairness (eq. 7)


def test_jain_fairness_cases() -> None:
    n = 20
    equal = torch.full((n,), 3.0, dtype=F64)
    one = torch.zeros(n, dtype=F64)
    one[7] = 5.0
    zeros = torch.zeros(n, dtype=F64)
    got = physics.jain_fairness(torch.stack([equal, one, zeros]))
    torch.testing.assert_close(got, t64(1.0, 1.0 / n, 0.0))  # 0/0 is defined as 0
    assert physics.jain_fairness(t64(1.0, 2.0, 3.0)).item() == pytest.approx(36.0 / 42.0, rel=1e-12)


def test_jain_fairness_scale_invariance_and_tiny_values() -> None:
    x = torch.rand(5, 20, generator=torch.Generator().manual_seed(3), dtype=F64)
    x[:, ::3] = 0.0
    reference = x.sum(-1) ** 2 / (20 * (x**2).sum(-1))
    torch.testing.assert_close(physics.jain_fairness(x), reference)
    for scale in (1e-30, 1e-6, 1e9):
        torch.testing.assert_close(physics.jain_fairness(x * scale), reference)
    # µJ energies in float32 whose squares underflow still give the right index.
    tiny = (x * 1e-25).float()
    torch.testing.assert_close(physics.jain_fairness(tiny), reference.float(), rtol=1e-5, atol=1e-6)
    assert torch.all((physics.jain_fairness(x) >= 0) & (physics.jain_fairness(x) <= 1))


# --------------------------------------------------------------------------- derived coverage


def test_derived_coverage_d_max() -> None:
    config = EnvConfig()
    # (10 W λ² / ((4π)² 1 µW))^(1/2) = 82.45 m.
    expected = math.sqrt(10.0 * LAMBDA_915_M**2 / ((4 * math.pi) ** 2 * 1e-6))
    assert config.coverage_m == pytest.approx(expected, rel=1e-9)
    assert config.coverage_m == pytest.approx(82.45, abs=0.01)
    assert math.sqrt(config.coverage_m**2 - 50.0**2) == pytest.approx(65.6, abs=0.1)  # horizontal reach
    # P_max^U at D_max lands exactly on the rectifier's sensitivity.
    at_edge = physics.friis_received_power_W(t64(10.0), t64(config.coverage_m), wavelength_m=config.wpt.wavelength_m)
    assert physics.watt_to_dbm(at_edge).item() == pytest.approx(-30.0, abs=1e-9)
    assert EnvConfig(wpt=WptConfig(coverage_m=120.0)).coverage_m == 120.0
