"""The uplink multiple-access schemes (``env.channel.access``) against values computed by hand."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uavbls.envs import EnvConfig, UavBlsEnv, physics
from uavbls.envs.config import ChannelConfig

B = 1e6  # Hz
NOISE = 1e-14  # W over the whole band (−110 dBm)


def rates(
    scheme: str, snr: list[float], served: list[bool] | None = None, gain: list[float] | None = None
) -> list[float]:
    """Rates [bit/s] of sensors whose full-band SNR P g / σ² is ``snr`` (gain 1e-9, power from the SNR)."""
    snr_t = torch.tensor(snr, dtype=torch.float64)
    gain_t = torch.tensor(gain if gain is not None else [1e-9] * len(snr), dtype=torch.float64)
    power = snr_t * NOISE / gain_t
    mask = torch.tensor(served if served is not None else [True] * len(snr))
    out = physics.ACCESS_SCHEMES[scheme](mask, power, gain_t, bandwidth_Hz=B, noise_W=NOISE)
    return out.tolist()


@pytest.mark.parametrize("scheme", ["ofdma", "tdma", "noma"])
def test_one_sensor_gets_the_whole_band_in_every_scheme(scheme):
    assert rates(scheme, [3.0]) == pytest.approx([2e6], rel=1e-12)  # 1 MHz × log2(1 + 3)


def test_two_sensors_at_different_gains_by_hand():
    # OFDMA: half the band each, and half the noise: (B/2) log2(1 + 2 SNR).
    assert rates("ofdma", [3.0, 1.0]) == pytest.approx([1403677.4610, 792481.2504], rel=1e-9)
    # TDMA: the whole band for half the slot: (B/2) log2(1 + SNR); also the paper's literal eq. 6.
    assert rates("tdma", [3.0, 1.0]) == pytest.approx([1e6, 5e5], rel=1e-12)
    # NOMA with SIC, strongest gain decoded first against the weaker one's interference.
    assert rates("noma", [3.0, 1.0], gain=[2e-9, 1e-9]) == pytest.approx([1321928.0949, 1e6], rel=1e-9)


def test_three_sensors_share_the_slot_in_thirds_under_tdma():
    assert rates("tdma", [3.0, 1.0, 7.0]) == pytest.approx([B / 3 * 2, B / 3 * 1, B / 3 * 3], rel=1e-12)


def test_noma_breaks_ties_of_channel_gain_in_sensor_order():
    out = rates("noma", [1.0, 3.0, 2.0], gain=[1e-9, 1e-9, 1e-9])
    assert out == pytest.approx([B * math.log2(1 + 1 / 6), B * math.log2(1 + 3 / 3), B * math.log2(3)], rel=1e-12)


def test_noma_decodes_in_the_order_of_channel_gain_not_of_received_power():
    # Sensor 0 has the larger gain but the smaller received power: it is still decoded first.
    out = rates("noma", [2.0, 4.0], gain=[2e-9, 1e-9])
    assert out == pytest.approx([B * math.log2(1 + 2 / (1 + 4)), B * math.log2(1 + 4)], rel=1e-12)


@pytest.mark.parametrize("scheme", ["ofdma", "tdma", "noma"])
def test_unserved_sensors_get_nothing_and_take_nothing(scheme):
    alone = rates(scheme, [3.0])
    with_idle = rates(scheme, [3.0, 100.0], served=[True, False], gain=[1e-9, 5e-9])
    assert with_idle == pytest.approx([alone[0], 0.0], rel=1e-12)


def test_a_rate_below_the_threshold_carries_nothing_per_scheme():
    threshold = 9e5
    kept = {
        s: physics.apply_rate_threshold(
            torch.tensor(rates(s, [3.0, 1.0], gain=[2e-9, 1e-9]), dtype=torch.float64), threshold
        ).tolist()
        for s in ("ofdma", "tdma", "noma")
    }
    assert kept["ofdma"] == pytest.approx([1403677.4610, 0.0], rel=1e-9)
    assert kept["tdma"] == pytest.approx([1e6, 0.0], rel=1e-12)
    assert kept["noma"] == pytest.approx([1321928.0949, 1e6], rel=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(1e-3, 1e3), st.floats(1e-10, 1e-7), st.booleans()), min_size=1, max_size=8))
def test_scheme_invariants(sensors):
    snr, gain, served = map(list, zip(*sensors))
    by = {s: rates(s, snr, served, gain) for s in ("ofdma", "tdma", "noma")}
    served_snr = [x for x, on in zip(snr, served) if on]
    # NOMA with SIC reaches the sum capacity B log2(1 + Σ SNR) whatever the decoding order.
    assert sum(by["noma"]) == pytest.approx(B * math.log2(1 + sum(served_snr)), rel=1e-9)
    for i, on in enumerate(served):
        if not on:
            assert by["ofdma"][i] == by["tdma"][i] == by["noma"][i] == 0.0
        else:  # half the noise per sub-band: OFDMA never loses to TDMA, and neither beats the band alone
            assert by["tdma"][i] <= by["ofdma"][i] * (1 + 1e-12)
            assert by["ofdma"][i] <= B * math.log2(1 + snr[i]) * (1 + 1e-12)


def test_the_env_uses_the_configured_scheme():
    # Two sensors right below the UAV's start, one at the edge of its coverage.
    positions = [[100.0, 100.0], [140.0, 100.0]]
    got = {}
    for scheme in ("ofdma", "tdma", "noma"):
        env = UavBlsEnv(
            EnvConfig(n_sensors=2, sensor_positions_m=positions, channel=ChannelConfig(access=scheme)),
            batch_size=1,
            seed=0,
        )
        start = env.reset()
        env.queue_bits[:] = 1e9  # every sensor has data: both are served
        td = env.step(start.set("action", torch.tensor([[0.0, 0.0, 1.0]])))
        got[scheme] = td["next", "rate_bps"][0].tolist()
    assert all(r > 0 for r in got["ofdma"])
    assert got["tdma"][0] < got["ofdma"][0] and got["tdma"][1] < got["ofdma"][1]
    assert sum(got["noma"]) > sum(got["ofdma"])
