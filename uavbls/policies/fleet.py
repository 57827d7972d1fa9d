"""Non-learning policies for a fleet (:class:`~uavbls.envs.fleet.FleetEnv`): the Tour split among
the UAVs, Greedy with claimed targets, and any single-UAV heuristic flown by every UAV alone.

Each reads ``("agents", "observation")`` ``[B, K, O]`` and writes ``("agents", "action")``
``[B, K, 3]``. A UAV's observation starts with the single UAV's (its own position, then the
sensors), so the single-UAV parsing and moves of :class:`~uavbls.policies.baselines.BaselinePolicy`
apply to every UAV at once, over the batch shape ``[B, K]``.

    policy = make_fleet_baseline("tour", env)
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

from uavbls.envs import unwrap
from uavbls.envs.fleet import GROUP
from uavbls.envs.uav_bls import ObservationLayout
from uavbls.policies.baselines import BASELINES, BaselinePolicy, plan_tour, tour_length_m

OBSERVATION, ACTION = (GROUP, "observation"), (GROUP, "action")


class FleetBaseline(BaselinePolicy):
    """What fleet baselines share: each UAV's own view parsed as the single UAV's."""

    in_keys: list[NestedKey] = [OBSERVATION]  # noqa: RUF012
    out_keys: list[NestedKey] = [ACTION]  # noqa: RUF012

    def __init__(self, env):
        super().__init__(env)
        base = unwrap(env)
        self.n_uavs = base.config.n_uavs
        self.layout = ObservationLayout(base.n_sensors, rich=base.layout.rich)  # one UAV's own part
        self.starts_m = base.start_m.to(self.device)  # (K, 2)

    def _frame(self, td: TensorDictBase) -> Tensor:
        return td.get(OBSERVATION)[..., : self.layout.size]

    def write(self, td: TensorDictBase, move: Tensor, power: Tensor) -> TensorDictBase:
        td.set(ACTION, torch.cat([move, power.unsqueeze(-1)], dim=-1))
        return td


class EachAlone(FleetBaseline):
    """Every UAV flies the single-UAV heuristic ``name`` on its own view, ignoring the others
    (``random`` and ``hover``; the Tour and Greedy have fleet versions that share the work)."""

    def __init__(self, env, name: str, **kwargs):
        super().__init__(env)
        self.single = BASELINES[name](env, **kwargs)
        self.single.layout = self.layout

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        view = td.get(GROUP).select("observation").clone()  # batch [B, K]
        out = self.single(view)
        td.set(ACTION, out.get("action"))
        return td


class ClaimedGreedyPolicy(FleetBaseline):
    """Greedy with claimed targets: in index order, each UAV flies to the nearest sensor that
    holds data and that no UAV before it has claimed this slot, and hovers over it at full power
    (the single Greedy's ``power="full"``); with nothing left to claim it hovers. No two UAVs
    chase one sensor."""

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        uav, sensors = self.uav_xy_m(td), self.sensor_xy_m(td)[:, 0]  # (B, K, 2), (B, N, 2)
        has_data = ~self.flags(td)[:, 0]  # (B, N): the flags are the fleet's, the same for every UAV
        claimed = torch.zeros_like(has_data)
        targets = []
        for k in range(self.n_uavs):
            distance = torch.linalg.vector_norm(sensors - uav[:, k].unsqueeze(-2), dim=-1)
            free = has_data & ~claimed
            chosen = torch.where(free, -distance, torch.full_like(distance, -math.inf)).argmax(dim=-1)
            any_free = free.any(dim=-1)
            claimed = claimed | (torch.nn.functional.one_hot(chosen, self.n_sensors).bool() & any_free.unsqueeze(-1))
            target = sensors[torch.arange(sensors.shape[0], device=self.device), chosen]
            targets.append(torch.where(any_free.unsqueeze(-1), target, uav[:, k]))
        move, _ = self.move_toward(uav, torch.stack(targets, dim=1))
        return self.write(td, move, self.full_power(uav.shape[:-1]))


def balanced_partition(points_m: np.ndarray, starts_m: np.ndarray, centre_m: np.ndarray) -> list[list[int]]:
    """The sensors split into K groups of ⌊N/K⌋ or ⌈N/K⌉: sorted by their angle about the area's
    centre, counted from UAV 0's start, and cut into K consecutive arcs; arc k goes to the UAV
    whose start is nearest to the arc's centroid among those not yet served (so with the default
    starts, turned by 360°/K, each UAV tours the sector it starts in)."""
    k_total, n = len(starts_m), len(points_m)
    origin = math.atan2(*(starts_m[0] - centre_m)[::-1])
    angles = (np.arctan2(points_m[:, 1] - centre_m[1], points_m[:, 0] - centre_m[0]) - origin) % (2 * math.pi)
    order = np.argsort(angles, kind="stable")
    sizes = [n // k_total + (1 if k < n % k_total else 0) for k in range(k_total)]
    arcs, begin = [], 0
    for size in sizes:
        arcs.append([int(i) for i in order[begin : begin + size]])
        begin += size
    groups: list[list[int]] = [[] for _ in range(k_total)]
    free = list(range(k_total))
    for arc in sorted(arcs, key=len, reverse=True):
        if not arc:
            continue
        centroid = points_m[arc].mean(axis=0)
        uav = min(free, key=lambda j: float(np.linalg.norm(starts_m[j] - centroid)))
        free.remove(uav)
        groups[uav] = arc
    return groups


class SplitTourPolicy(FleetBaseline):
    """The Tour split among the UAVs: the sensors in a balanced partition (:func:`balanced_partition`),
    and each UAV flies the single Tour (nearest neighbour then 2-opt, hover until the flag turns or
    the dwell limit passes, full power) over its own group, from its own start, its dwell limit
    derived so that its lap fits in the episode. Each row plans at its episode's first step (so a
    resampled layout is planned per map); progress lives under ``baseline/``."""

    order_key, length_key = ("baseline", "fleet_tour_order"), ("baseline", "fleet_tour_length")
    limit_key, stop_key, dwell_key = (
        ("baseline", "fleet_dwell_limit"),
        ("baseline", "fleet_stop"),
        ("baseline", "fleet_dwell"),
    )
    out_keys = [ACTION, order_key, length_key, limit_key, stop_key, dwell_key]  # noqa: RUF012

    def __init__(self, env):
        super().__init__(env)
        self._plans: dict[bytes, tuple[list[list[int]], list[int]]] = {}

    def plan(self, sensors_m: np.ndarray, starts_m: np.ndarray) -> tuple[list[list[int]], list[int]]:
        """(each UAV's tour over its group, each UAV's dwell limit) for one map (N, 2) and starts (K, 2)."""
        key = sensors_m.tobytes() + starts_m.tobytes()
        if key not in self._plans:
            centre = self.area_m.double().cpu().numpy() / 2
            tours, limits = [], []
            for group, start in zip(balanced_partition(sensors_m, starts_m, centre), starts_m, strict=True):
                if not group:
                    tours.append([])
                    limits.append(1)
                    continue
                local = plan_tour(sensors_m[group], start)
                tour = [group[i] for i in local]
                travel_m = float(np.linalg.norm(sensors_m[tour[0]] - start)) + tour_length_m(sensors_m, tour)
                travel_slots = math.ceil(travel_m / (self.speed_m_s * self.slot_s))
                tours.append(tour)
                limits.append(max(1, (self.config.horizon_slots - travel_slots) // len(tour)))
            self._plans[key] = (tours, limits)
        return self._plans[key]

    def plan_rows(self, td: TensorDictBase) -> tuple[Tensor, Tensor, Tensor]:
        """Each row's tours (B, K, N) padded with their last stop, lengths (B, K), dwell limits (B, K)."""
        sensors = self.sensor_xy_m(td)[:, 0].double().cpu().numpy()
        starts = self.uav_xy_m(td).double().cpu().numpy()
        orders, lengths, limits = [], [], []
        for points, row_starts in zip(sensors, starts, strict=True):
            tours, row_limits = self.plan(points, row_starts)
            orders.append(
                [
                    (tour + tour[-1:] * self.n_sensors)[: self.n_sensors] if tour else [0] * self.n_sensors
                    for tour in tours
                ]
            )
            lengths.append([len(tour) for tour in tours])
            limits.append(row_limits)
        as_long = lambda x: torch.tensor(x, dtype=torch.long, device=self.device)  # noqa: E731
        return as_long(orders), as_long(lengths), as_long(limits)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        order, length = td.get(self.order_key, None), td.get(self.length_key, None)
        limit, stop, dwell = td.get(self.limit_key, None), td.get(self.stop_key, None), td.get(self.dwell_key, None)
        uav = self.uav_xy_m(td)  # (B, K, 2)
        if order is None or length is None or limit is None or stop is None or dwell is None:
            order, length, limit = self.plan_rows(td)
            stop, dwell = torch.zeros_like(length), torch.zeros_like(length)
        sensors, flags = self.sensor_xy_m(td)[:, 0], self.flags(td)[:, 0]  # (B, N, 2), (B, N)
        rows = torch.arange(uav.shape[0], device=self.device).unsqueeze(-1)
        here = order.gather(-1, stop.unsqueeze(-1)).squeeze(-1)  # (B, K)
        target = sensors[rows, here]
        arrived = torch.linalg.vector_norm(target - uav, dim=-1) < 0.5
        leave = arrived & (flags[rows, here] | (dwell + 1 >= limit))
        dwell = torch.where(arrived & ~leave, dwell + 1, torch.zeros_like(dwell))
        stop = torch.where(leave, (stop + 1) % length.clamp_min(1), stop)
        target = sensors[rows, order.gather(-1, stop.unsqueeze(-1)).squeeze(-1)]
        target = torch.where((length > 0).unsqueeze(-1), target, uav)  # a UAV without sensors hovers
        move, _ = self.move_toward(uav, target)
        for key, value in ((self.order_key, order), (self.length_key, length), (self.limit_key, limit)):
            td.set(key, value)
        td.set(self.stop_key, stop)
        td.set(self.dwell_key, dwell)
        return self.write(td, move, self.full_power(uav.shape[:-1]))


FLEET_BASELINES = ("random", "hover", "greedy", "tour")


def make_fleet_baseline(name: str, env, **kwargs) -> FleetBaseline:
    """The fleet baseline ``name`` (one of :data:`FLEET_BASELINES`) for a :class:`FleetEnv`."""
    if name == "tour":
        return SplitTourPolicy(env, **kwargs)
    if name == "greedy":
        return ClaimedGreedyPolicy(env, **kwargs)
    if name in ("random", "hover"):
        return EachAlone(env, name, **kwargs)
    raise ValueError(f"baseline={name!r} is invalid for a fleet: must be one of {', '.join(FLEET_BASELINES)}")
