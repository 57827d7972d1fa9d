"""A second implementation of one slot of the system model, in plain Python (math, no torch, no
uavbls.envs.physics), written from the paper's equations and docs/model.md. Tests compare the batched
env against it, so an expected value never comes from the code under test."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

C_LIGHT = 299_792_458.0


@dataclass
class Scenario:
    """The default scenario's numbers, written out (docs/model.md §2), overridable per test."""

    area: tuple[float, float] = (400.0, 400.0)
    altitude: float = 50.0
    max_move: tuple[float, float] = (10.0, 10.0)
    power_range: tuple[float, float] = (0.0, 10.0)
    slot: float = 1.0
    carrier: float = 915e6
    gains_dBi: float = 0.0
    wpt_exponent: float = 2.0
    sensitivity_W: float = 1e-6  # −30 dBm
    saturation_W: float = 1e-4  # −10 dBm
    eta: tuple[float, ...] = (0.42, 0.004, -0.0003)
    coverage: float | None = None
    los_C: float = 9.61
    los_D: float = 0.16
    kappa: float = 0.2
    beta0: float = 1e-3  # −30 dB
    exponent: float = 2.2
    noise_W: float = 1e-14  # −110 dBm
    band: float = 1e6
    threshold: float = 1e5
    access: str = "ofdma"
    # rotor (Zeng et al. 2019, Table I)
    weight: float = 20.0
    rho: float = 1.225
    radius: float = 0.4
    disc: float = 0.503
    omega: float = 300.0
    tip: float = 120.0
    solidity: float = 0.05
    drag: float = 0.012
    k: float = 0.1
    d0: float = 0.6
    alpha: float = 1.0
    beta: float = 1.0
    gamma: float = 1.0
    data_ref: float = 1e6
    penalty: float = -1.0
    fairness_over: str = "energy"
    energy_ref: float | None = None
    extra: dict = field(default_factory=dict)

    def hover_W(self) -> float:
        return self.rotor_power(0.0)

    def rotor_power(self, v: float) -> float:
        p0 = self.drag / 8 * self.rho * self.solidity * self.disc * self.omega**3 * self.radius**3
        pi = (1 + self.k) * self.weight**1.5 / math.sqrt(2 * self.rho * self.disc)
        v0 = math.sqrt(self.weight / (2 * self.rho * self.disc))
        induced = math.sqrt(math.sqrt(1 + v**4 / (4 * v0**4)) - v**2 / (2 * v0**2))
        return (
            p0 * (1 + 3 * v**2 / self.tip**2)
            + pi * induced
            + 0.5 * self.d0 * self.rho * self.solidity * self.disc * v**3
        )

    def d_max(self) -> float:
        if self.coverage is not None:
            return self.coverage
        lam = C_LIGHT / self.carrier
        g = 10 ** (2 * self.gains_dBi / 10)
        return (self.power_range[1] * g * lam**2 / ((4 * math.pi) ** 2 * self.sensitivity_W)) ** (1 / self.wpt_exponent)


def harvested_W(s: Scenario, power: float, d: float) -> float:
    if d > s.d_max():
        return 0.0
    lam = C_LIGHT / s.carrier
    received = power * 10 ** (2 * s.gains_dBi / 10) * lam**2 / ((4 * math.pi) ** 2 * d**s.wpt_exponent)
    if received < s.sensitivity_W:
        return 0.0
    clipped = min(received, s.saturation_W)
    x = 10 * math.log10(clipped / 1e-3)
    return sum(c * x**i for i, c in enumerate(s.eta)) * clipped


def gain(s: Scenario, d: float) -> float:
    theta = math.degrees(math.asin(min(s.altitude / d, 1.0)))
    p_los = 1 / (1 + s.los_C * math.exp(-s.los_D * (theta - s.los_C)))
    return (p_los + (1 - p_los) * s.kappa) * s.beta0 * d ** (-s.exponent)


def rates(s: Scenario, served: list[bool], power: list[float], g: list[float]) -> list[float]:
    k = sum(served)
    out = [0.0] * len(served)
    if k == 0:
        return out
    if s.access == "noma":
        order = sorted((i for i in range(len(served)) if served[i]), key=lambda i: -g[i])
        for position, i in enumerate(order):
            interference = sum(power[j] * g[j] for j in order[position + 1 :])
            out[i] = s.band * math.log2(1 + power[i] * g[i] / (s.noise_W + interference))
        return out
    for i in range(len(served)):
        if served[i]:
            noise = s.noise_W / k if s.access == "ofdma" else s.noise_W
            out[i] = s.band / k * math.log2(1 + power[i] * g[i] / noise)
    return out


def jain(x: list[float]) -> float:
    total, squares = sum(x), sum(v * v for v in x)
    return 0.0 if squares == 0 else total**2 / (len(x) * squares)


def slot(s: Scenario, state: dict, action: list[float], generated: list[float]) -> dict:
    """One slot from ``state`` (uav, sensors, queue, harvested_J, collected_total) with the env's
    own random arrivals ``generated``; returns the slot's outputs and the next state."""
    a = [max(-1.0, min(1.0, v)) for v in action]
    x, y = state["uav"]
    tx, ty = x + a[0] * s.max_move[0], y + a[1] * s.max_move[1]
    nx, ny = min(max(tx, 0.0), s.area[0]), min(max(ty, 0.0), s.area[1])
    out_of_area = float((nx, ny) != (tx, ty))
    speed = math.hypot(nx - x, ny - y) / s.slot
    power = s.power_range[0] + (a[2] + 1) / 2 * (s.power_range[1] - s.power_range[0])
    dist = [math.sqrt((sx - nx) ** 2 + (sy - ny) ** 2 + s.altitude**2) for sx, sy in state["sensors"]]
    harvest = [harvested_W(s, power, d) for d in dist]
    harvested_J = [h + p * s.slot for h, p in zip(state["harvested_J"], harvest)]
    queue = [q + g for q, g in zip(state["queue"], generated)]
    g = [gain(s, d) for d in dist]
    served = [d <= s.d_max() and p > 0 and q > 0 for d, p, q in zip(dist, harvest, queue)]
    rate = [r if r >= s.threshold else 0.0 for r in rates(s, served, harvest, g)]
    collected = [min(q, r * s.slot) for q, r in zip(queue, rate)]
    queue = [max(q - c, 0.0) for q, c in zip(queue, collected)]
    collected_total = [t + c for t, c in zip(state["collected_total"], collected)]
    charging, propulsion = power * s.slot, s.rotor_power(speed) * s.slot
    energy = charging + propulsion
    fairness = jain(harvested_J if s.fairness_over == "energy" else collected_total)
    data = sum(collected)
    e_ref = s.energy_ref if s.energy_ref is not None else s.hover_W() * s.slot
    reward = -s.alpha * energy / e_ref + s.beta * data / s.data_ref + s.gamma * fairness + s.penalty * out_of_area
    return {
        "uav_position": [nx, ny],
        "tx_power_W": power,
        "out_of_area": out_of_area,
        "harvested_power_W": harvest,
        "rate_bps": rate,
        "collected_bits": collected,
        "pending_bits": queue,
        "energy_charging_J": charging,
        "energy_propulsion_J": propulsion,
        "energy_J": energy,
        "fairness": fairness,
        "data_bits": data,
        "reward": reward,
        "state": {
            "uav": (nx, ny),
            "sensors": state["sensors"],
            "queue": queue,
            "harvested_J": harvested_J,
            "collected_total": collected_total,
        },
    }
