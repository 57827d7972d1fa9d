"""Non-learning policies for the UAV–BLS env, usable wherever a trained agent's policy is.

Each policy is a :class:`tensordict.nn.TensorDictModuleBase` that reads the observation of a
batched :class:`~uavbls.envs.UavBlsEnv` (``batch_size=[B]``) and writes ``"action"`` in
[-1, 1]³ (x move, y move, transmit power), vectorised over B. The env's config (area, UAV limits,
WPT link) is read once at construction; per step a policy reads only the observation: the UAV
and sensor positions (normalised by the area) and the upload flags f_i of the paper's state
(eq. 9). The observation is assumed to be one frame (an env without ``CatFrames``); a
frame-stacked one is cut to its latest frame.

Policies that follow a plan keep their progress in the tensordict under ``baseline/...`` keys:
``env.rollout`` carries them from step to step, and a freshly reset tensordict, which lacks them,
starts the plan from the beginning.

``GreedyPolicy(target="most_data")`` also reads ``pending_bits`` (the per-sensor queue the env
reports as a metric), which is privileged information beyond the paper's observation; the
default ``target="nearest"`` uses only the flags.

    policy = make_baseline("tour", env)
    summary, per_episode, trajectory = uavbls.policies.scoring.evaluate(env, policy, seed=7)
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor

from uavbls.envs import physics, unwrap
from uavbls.envs.config import EnvConfig, UavConfig
from uavbls.envs.uav_bls import action_from_tx_power

# Received power aimed for at the farthest served sensor, relative to its sensitivity P_min: a
# hair above 1 so that float32 rounding in the env never drops it below the rectifier's threshold.
POWER_MARGIN = 1.001


def min_power_speed_m_s(uav: UavConfig, max_speed_m_s: float = 100.0) -> float:
    """Speed V* that minimises the rotary-wing propulsion power P(V) (Zeng et al. 2019, eq. 12) [m/s].

    Found on a 1 mm/s grid over [0, ``max_speed_m_s``]; ≈ 10.2 m/s with the default UAV.
    """
    speeds = torch.linspace(0.0, max_speed_m_s, int(max_speed_m_s * 1000) + 1, dtype=torch.float64)
    power_W = physics.rotary_wing_power_W(speeds, **uav.propulsion_kwargs())
    return float(speeds[power_W.argmin()])


def cruise_speed_m_s(config: EnvConfig) -> float:
    """The min-power speed, capped so that a move at it in any direction fits the per-slot limits (C3–C4) [m/s]."""
    return min(min_power_speed_m_s(config.uav), min(config.uav.max_move_x_m, config.uav.max_move_y_m) / config.slot_s)


def horizontal_coverage_m(config: EnvConfig) -> float:
    """Radius on the ground within which a sensor is inside D_max: sqrt(D_max² − z²) [m]."""
    return math.sqrt(config.coverage_m**2 - config.area.altitude_m**2)


class BaselinePolicy(TensorDictModuleBase):
    """What every baseline shares: the env's constants, observation parsing and action scaling."""

    # TensorDictModuleBase turns these class attributes into per-instance properties.
    in_keys: list[NestedKey] = ["observation"]  # noqa: RUF012
    out_keys: list[NestedKey] = ["action"]  # noqa: RUF012

    def __init__(self, env):
        super().__init__()
        base = unwrap(env)
        self.config = cfg = base.config
        self.layout = base.layout
        self.device = base.device
        self.n_sensors = base.n_sensors
        self.slot_s = cfg.slot_s
        self.altitude_m = cfg.area.altitude_m
        self.coverage_m = cfg.coverage_m
        self.area_m = torch.tensor([cfg.area.size_x_m, cfg.area.size_y_m], device=self.device)
        self.start_m = torch.tensor([cfg.area.start_x_m, cfg.area.start_y_m], device=self.device)
        self.max_move_m = torch.tensor([cfg.uav.max_move_x_m, cfg.uav.max_move_y_m], device=self.device)
        self.power_min_W, self.power_max_W = cfg.uav.tx_power_min_W, cfg.uav.tx_power_max_W
        self.speed_m_s = cruise_speed_m_s(cfg)

    # ------------------------------------------------------------------ observation
    def _frame(self, td: TensorDictBase) -> Tensor:
        return td.get("observation")[..., -self.layout.size :]

    def uav_xy_m(self, td: TensorDictBase) -> Tensor:
        """(B, 2) UAV position [m]."""
        return self._frame(td)[..., self.layout.uav] * self.area_m

    def sensor_xy_m(self, td: TensorDictBase) -> Tensor:
        """(B, N, 2) sensor positions [m]."""
        return self._frame(td)[..., self.layout.sensors].unflatten(-1, (self.n_sensors, 2)) * self.area_m

    def flags(self, td: TensorDictBase) -> Tensor:
        """(B, N) bool: f_i, True once sensor i has uploaded all its data."""
        return self._frame(td)[..., self.layout.flags] > 0.5

    # ------------------------------------------------------------------ actions
    def move_toward(self, uav_xy_m: Tensor, target_xy_m: Tensor) -> tuple[Tensor, Tensor]:
        """(move action in [-1, 1]², position after the move): a straight step toward the target at
        the cruise speed, shortened to land on it instead of overshooting."""
        offset = target_xy_m - uav_xy_m
        distance = torch.linalg.vector_norm(offset, dim=-1, keepdim=True)
        step = distance.clamp(max=self.speed_m_s * self.slot_s)
        move = torch.where(distance > 0, offset / distance.clamp_min(1e-9) * step, torch.zeros_like(offset))
        action = (move / self.max_move_m).clamp(-1.0, 1.0)
        new_xy = (uav_xy_m + action * self.max_move_m).clamp(min=torch.zeros_like(self.area_m), max=self.area_m)
        return action, new_xy

    def power_action(self, power_W: Tensor) -> Tensor:
        """Transmit power [W] → action in [-1, 1] (``uavbls.envs.uav_bls.action_from_tx_power``)."""
        return action_from_tx_power(power_W, self.power_min_W, self.power_max_W)

    def cover_power_W(self, uav_xy_m: Tensor, sensor_xy_m: Tensor, served: Tensor) -> Tensor:
        """Smallest P_w for which every ``served`` sensor within D_max of ``uav_xy_m`` still receives
        P_min by Friis (eq. 1): P_w = P_min / (P^r at 1 W of the farthest one), in [P_min^U, P_max^U];
        P_min^U when none is in range [W]."""
        wpt = self.config.wpt
        slant = physics.distance_m(uav_xy_m, sensor_xy_m, self.altitude_m)  # as the env computes it
        served = served & (slant <= self.coverage_m)
        farthest = torch.where(served, slant, torch.zeros_like(slant)).amax(dim=-1)
        per_watt = physics.friis_received_power_W(
            torch.ones_like(farthest),
            farthest.clamp_min(self.altitude_m),
            wavelength_m=wpt.wavelength_m,
            gain_tx_dBi=wpt.gain_tx_dBi,
            gain_rx_dBi=wpt.gain_rx_dBi,
            path_loss_exponent=wpt.path_loss_exponent,
        )
        needed = (POWER_MARGIN * wpt.sensitivity_W / per_watt).clamp(self.power_min_W, self.power_max_W)
        return torch.where(served.any(dim=-1), needed, torch.full_like(needed, self.power_min_W))

    def full_power(self, batch: torch.Size) -> Tensor:
        return torch.ones(batch, device=self.device)

    def write(self, td: TensorDictBase, move: Tensor, power: Tensor) -> TensorDictBase:
        td.set("action", torch.cat([move, power.unsqueeze(-1)], dim=-1))
        return td


class RandomPolicy(BaselinePolicy):
    """Uniform actions in [-1, 1]³ from its own generator (seeded at construction)."""

    def __init__(self, env, seed: int = 0):
        super().__init__(env)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td.set("action", torch.rand(*td.batch_size, 3, generator=self.generator, device=self.device) * 2.0 - 1.0)
        return td


class HoverPolicy(BaselinePolicy):
    """Stays where it starts and radiates full power."""

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        zeros = torch.zeros(*td.batch_size, 2, device=self.device)
        return self.write(td, zeros, self.full_power(td.batch_size))


class PathFollower(BaselinePolicy):
    """Flies a fixed polyline (a lead-in from the start, then a closed cycle) at the cruise speed, full power.

    Progress along the path [m] lives under ``baseline/path_m``.
    """

    progress_key = ("baseline", "path_m")
    out_keys = ["action", ("baseline", "path_m")]  # noqa: RUF012

    def __init__(self, env, cycle_xy_m: np.ndarray):
        super().__init__(env)
        cycle = np.asarray(cycle_xy_m, dtype=np.float64)
        points = np.concatenate([self.start_m.cpu().numpy()[None], cycle, cycle[:1]])
        lengths = np.linalg.norm(np.diff(points, axis=0), axis=-1)
        self.points = torch.tensor(points, dtype=torch.float32, device=self.device)
        self.cumulative_m = torch.tensor(
            np.concatenate([[0.0], np.cumsum(lengths)]), dtype=torch.float32, device=self.device
        )
        self.lead_m = float(lengths[0])
        self.cycle_m = float(lengths[1:].sum())

    def point_at(self, s_m: Tensor) -> Tensor:
        """(B, 2) position at arc length ``s_m`` (B,), wrapping around the cycle after the lead-in."""
        s = torch.where(
            s_m < self.lead_m, s_m, self.lead_m + torch.remainder(s_m - self.lead_m, max(self.cycle_m, 1e-9))
        )
        segment = (torch.searchsorted(self.cumulative_m, s, right=True) - 1).clamp(0, len(self.points) - 2)
        start, end = self.points[segment], self.points[segment + 1]
        length = (self.cumulative_m[segment + 1] - self.cumulative_m[segment]).clamp_min(1e-9)
        fraction = ((s - self.cumulative_m[segment]) / length).clamp(0.0, 1.0).unsqueeze(-1)
        return start + fraction * (end - start)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        progress = td.get(self.progress_key, None)
        if progress is None:
            progress = torch.zeros(td.batch_size, device=self.device)
        progress = progress + self.speed_m_s * self.slot_s
        move, _ = self.move_toward(self.uav_xy_m(td), self.point_at(progress))
        td.set(self.progress_key, progress)
        return self.write(td, move, self.full_power(td.batch_size))


class SweepPolicy(PathFollower):
    """A fixed coverage sweep at the min-power speed V* (≈ 10 m/s), full power.

    ``pattern="lawnmower"``: lanes along x, as few as cover the area, so their spacing is at most
    2 sqrt(D_max² − z²) (≈ 131 m by default; the 400 m area takes 4 lanes 100 m apart), each lane
    inset by the coverage radius from the x edges; the cycle returns to the first lane.
    ``pattern="circle"``: a circle around the area's centre whose coverage touches the boundary.
    """

    def __init__(self, env, pattern: str = "lawnmower"):
        base = unwrap(env)
        cfg = base.config
        size_x, size_y = cfg.area.size_x_m, cfg.area.size_y_m
        radius = horizontal_coverage_m(cfg)
        if pattern == "lawnmower":
            n_lanes = max(1, math.ceil(size_y / (2.0 * radius)))
            lanes_y = (np.arange(n_lanes) + 0.5) * size_y / n_lanes
            x_lo = min(radius, size_x / 2.0)
            ends = [(x_lo, size_x - x_lo), (size_x - x_lo, x_lo)]
            cycle = np.array([(x, y) for k, y in enumerate(lanes_y) for x in ends[k % 2]])
        elif pattern == "circle":
            circle_radius = max(min(size_x, size_y) / 2.0 - radius, min(size_x, size_y) / 4.0)
            angles = np.linspace(0.0, 2.0 * np.pi, 72, endpoint=False)
            cycle = np.stack(
                [size_x / 2 + circle_radius * np.cos(angles), size_y / 2 + circle_radius * np.sin(angles)], axis=-1
            )
        else:
            raise ValueError(f"pattern={pattern!r} is invalid: must be 'lawnmower' or 'circle'")
        super().__init__(env, cycle)
        self.pattern = pattern


class GreedyPolicy(BaselinePolicy):
    """Flies to one sensor that holds data, hovers over it, and radiates just enough power.

    ``target="nearest"`` picks the nearest sensor whose flag f_i is 0 (the paper's observation);
    ``target="most_data"`` picks the one with the largest ``pending_bits``, privileged queue
    information beyond the paper's state. With nothing to collect it hovers. It moves at the
    min-power speed and lands on the target rather than overshooting it. ``power="cover"``: the
    smallest P_w at which the farthest sensor with data within D_max still receives P_min
    (:meth:`BaselinePolicy.cover_power_W`); ``power="full"``: P_max^U. P_min reaches the rectifier
    at its 3 % efficiency, so "cover" trades much of the uplink rate for at most P_max^U t_d = 10 J
    a slot, next to ≈ 126–168 J of propulsion: on the default scenario ``power="full"`` collects
    more data and more reward.
    """

    def __init__(self, env, target: str = "nearest", power: str = "cover"):
        super().__init__(env)
        if target not in ("nearest", "most_data"):
            raise ValueError(f"target={target!r} is invalid: must be 'nearest' or 'most_data'")
        if power not in ("cover", "full"):
            raise ValueError(f"power={power!r} is invalid: must be 'cover' or 'full'")
        self.target, self.power = target, power
        if target == "most_data":
            self.in_keys = ["observation", "pending_bits"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        uav, sensors = self.uav_xy_m(td), self.sensor_xy_m(td)
        if self.target == "nearest":
            has_data = ~self.flags(td)
            distance = torch.linalg.vector_norm(sensors - uav.unsqueeze(-2), dim=-1)
            score = torch.where(has_data, -distance, torch.full_like(distance, -math.inf))
        else:
            pending = td.get("pending_bits")
            has_data = pending > 0
            score = torch.where(has_data, pending, torch.full_like(pending, -math.inf))
        chosen = score.argmax(dim=-1)
        target = sensors.gather(-2, chosen[..., None, None].expand(*chosen.shape, 1, 2)).squeeze(-2)
        target = torch.where(has_data.any(dim=-1, keepdim=True), target, uav)
        move, new_xy = self.move_toward(uav, target)
        if self.power == "full":
            return self.write(td, move, self.full_power(td.batch_size))
        return self.write(td, move, self.power_action(self.cover_power_W(new_xy, sensors, has_data)))


def plan_tour(points_m: np.ndarray, start_m: np.ndarray) -> list[int]:
    """A short closed tour over ``points_m`` (N, 2): nearest neighbour from ``start_m``, then 2-opt."""
    n = len(points_m)
    unvisited = list(range(n))
    order, here = [], np.asarray(start_m, dtype=np.float64)
    while unvisited:
        nearest = min(unvisited, key=lambda i: float(np.linalg.norm(points_m[i] - here)))
        order.append(nearest)
        unvisited.remove(nearest)
        here = points_m[nearest]
    dist = np.linalg.norm(points_m[:, None] - points_m[None], axis=-1)
    improved = n > 3
    while improved:
        improved = False
        for i in range(n - 1):
            for j in range(i + 2, n if i > 0 else n - 1):
                a, b, c, d = order[i], order[i + 1], order[j], order[(j + 1) % n]
                if dist[a, c] + dist[b, d] < dist[a, b] + dist[c, d] - 1e-9:
                    order[i + 1 : j + 1] = reversed(order[i + 1 : j + 1])
                    improved = True
    return order


def tour_length_m(points_m: np.ndarray, order: list[int]) -> float:
    """Length of the closed tour ``order`` over ``points_m`` [m]."""
    cycle = points_m[order + order[:1]]
    return float(np.linalg.norm(np.diff(cycle, axis=0), axis=-1).sum())


class TourPolicy(BaselinePolicy):
    """Visits every sensor in a planned closed tour (nearest neighbour from the start, then 2-opt), cycling.

    Each row plans its own tour at its episode's first step, on the sensor positions and UAV start
    it observes, so the Tour re-plans for every map of ``env.layout="resample"`` (a fixed layout
    plans once: plans are cached by map). It hovers over each sensor until its flag f_i turns 1
    (queue empty) or the dwell limit passes, then moves on at the min-power speed.
    ``max_dwell_slots=None`` derives the limit from each plan so that one lap (lead-in, travel and
    a full dwell at every sensor) fits in the episode: ⌊(T − travel slots) / N⌋, at least 1.
    Progress lives under ``baseline/`` (the row's tour, its dwell limit, the position in the tour
    and the slots dwelt). ``power="full"`` (the default) radiates P_max^U; ``power="cover"`` uses
    :class:`GreedyPolicy`'s rule over the sensors with data.
    """

    order_key, dwell_limit_key = ("baseline", "tour_order"), ("baseline", "tour_dwell_limit")
    stop_key, dwell_key = ("baseline", "tour_stop"), ("baseline", "dwell_slots")
    out_keys = ["action", order_key, dwell_limit_key, stop_key, dwell_key]  # noqa: RUF012

    def __init__(self, env, max_dwell_slots: int | None = None, power: str = "full"):
        super().__init__(env)
        if power not in ("cover", "full"):
            raise ValueError(f"power={power!r} is invalid: must be 'cover' or 'full'")
        if max_dwell_slots is not None and max_dwell_slots < 1:
            raise ValueError(f"max_dwell_slots={max_dwell_slots!r} is invalid: must be an integer >= 1")
        self.max_dwell_slots, self.power = max_dwell_slots, power
        self._plans: dict[bytes, tuple[list[int], int]] = {}

    def plan(self, sensors_m: np.ndarray, start_m: np.ndarray) -> tuple[list[int], int]:
        """(tour order, dwell limit in slots) for one map (N, 2) and UAV start (2,), both [m]."""
        key = sensors_m.tobytes() + start_m.tobytes()
        if key not in self._plans:
            order = plan_tour(sensors_m, start_m)
            dwell = self.max_dwell_slots
            if dwell is None:
                lead_in_m = float(np.linalg.norm(sensors_m[order[0]] - start_m))
                travel_m = lead_in_m + tour_length_m(sensors_m, order)
                travel_slots = math.ceil(travel_m / (self.speed_m_s * self.slot_s))
                dwell = max(1, (self.config.horizon_slots - travel_slots) // self.n_sensors)
            self._plans[key] = (order, dwell)
        return self._plans[key]

    def plan_rows(self, td: TensorDictBase) -> tuple[Tensor, Tensor]:
        """Each row's (tour order (B, N), dwell limit (B,)) from what it observes now."""
        batch = td.batch_size
        sensors = self.sensor_xy_m(td).reshape(-1, self.n_sensors, 2).double().cpu().numpy()
        starts = self.uav_xy_m(td).reshape(-1, 2).double().cpu().numpy()
        plans = [self.plan(points, start) for points, start in zip(sensors, starts)]
        order = torch.tensor([p[0] for p in plans], dtype=torch.long, device=self.device)
        limit = torch.tensor([p[1] for p in plans], dtype=torch.long, device=self.device)
        return order.reshape(*batch, self.n_sensors), limit.reshape(batch)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        batch = td.batch_size
        order, limit = td.get(self.order_key, None), td.get(self.dwell_limit_key, None)
        stop, dwell = td.get(self.stop_key, None), td.get(self.dwell_key, None)
        if order is None or limit is None or stop is None or dwell is None:  # an episode's first step
            order, limit = self.plan_rows(td)
            stop = torch.zeros(batch, dtype=torch.long, device=self.device)
            dwell = torch.zeros(batch, dtype=torch.long, device=self.device)
        uav, sensors, flags = self.uav_xy_m(td), self.sensor_xy_m(td), self.flags(td)
        here = order.gather(-1, stop.unsqueeze(-1))  # (B, 1) the sensor the row is heading to
        target = sensors.gather(-2, here.unsqueeze(-1).expand(*batch, 1, 2)).squeeze(-2)
        arrived = torch.linalg.vector_norm(target - uav, dim=-1) < 0.5
        done_here = flags.gather(-1, here).squeeze(-1)
        leave = arrived & (done_here | (dwell + 1 >= limit))
        dwell = torch.where(arrived & ~leave, dwell + 1, torch.zeros_like(dwell))
        stop = torch.where(leave, (stop + 1) % self.n_sensors, stop)
        next_sensor = order.gather(-1, stop.unsqueeze(-1))
        target = sensors.gather(-2, next_sensor.unsqueeze(-1).expand(*batch, 1, 2)).squeeze(-2)
        move, new_xy = self.move_toward(uav, target)
        td.set(self.order_key, order)
        td.set(self.dwell_limit_key, limit)
        td.set(self.stop_key, stop)
        td.set(self.dwell_key, dwell)
        if self.power == "full":
            return self.write(td, move, self.full_power(batch))
        return self.write(td, move, self.power_action(self.cover_power_W(new_xy, sensors, ~flags)))


BASELINES: dict[str, type[BaselinePolicy]] = {
    "random": RandomPolicy,
    "hover": HoverPolicy,
    "sweep": SweepPolicy,
    "greedy": GreedyPolicy,
    "tour": TourPolicy,
}


def make_heuristic(name: str, env, **kwargs) -> BaselinePolicy:
    """The heuristic baseline ``name`` (a key of :data:`BASELINES`) for ``env``; ``kwargs`` go to
    its constructor. ``uavbls.policies.registry.make_baseline`` adds the planner."""
    if name not in BASELINES:
        raise ValueError(f"baseline={name!r} is invalid: must be one of {sorted(BASELINES)}")
    return BASELINES[name](env, **kwargs)
