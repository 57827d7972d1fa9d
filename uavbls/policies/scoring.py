"""Scoring a policy (the library; the CLI that re-evaluates a run folder is ``uavbls.evaluate``):
deterministic evaluation as one batched rollout of ``episodes`` full episodes on fixed seeds, the
reference policies on the same episodes, and the run summary both CLIs write.

The metric names here are the ones logged (``eval/...``), written to ``eval_summary.json`` and
plotted; all are per-episode totals in SI units unless the name says otherwise.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from uavbls.envs import physics, unwrap
from uavbls.envs.fleet import FleetEnv
from uavbls.policies.registry import PLANNER, make_baseline

# Per-episode metric → how it is reduced over the slots of an episode.
EPISODE_METRICS = {
    "episode_reward": "sum",  # Σ_t r[t]: the normalised objective of eq. 8a plus penalties
    "data_bits": "sum",  # Σ_t D[t], collected data
    "energy_J": "sum",  # Σ_t E[t], UAV energy
    "energy_propulsion_J": "sum",
    "energy_charging_J": "sum",
    "fairness": "last",  # F[T], Jain's index of the whole episode's harvested energy
    "generated_bits": "sum",  # data the sensors produced
    "out_of_area": "sum",  # slots whose move was clipped at the boundary
}


def rollout(env: EnvBase, policy, *, seed: int) -> TensorDictBase:
    """One full episode per batch row, reproducible from ``seed``; ``policy=None`` acts uniformly at random."""
    env.set_seed(seed)
    horizon = unwrap(env).config.horizon_slots
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return env.rollout(horizon, policy=policy, break_when_any_done=False)


def team_value(step: TensorDictBase, key: str = "reward") -> torch.Tensor:
    """``step[key]`` without its trailing unit dim, [...]; for a fleet the mean of its UAVs'
    ``("agents", key)`` (with ``env.fleet.reward=team`` each UAV's reward is the fleet's eq. 11)."""
    if "agents" in step.keys():
        return step["agents", key].squeeze(-1).mean(dim=-1)
    return step[key].squeeze(-1)


def episode_metrics(trajectory: TensorDictBase) -> dict[str, torch.Tensor]:
    """Per-episode values (shape [episodes]) of every metric in :data:`EPISODE_METRICS`."""
    nxt = trajectory["next"]
    out = {}
    for key, reduction in EPISODE_METRICS.items():
        values = team_value(nxt) if key == "episode_reward" else nxt[key]
        out[key] = values.sum(-1) if reduction == "sum" else values[..., -1]
    if "collisions" in nxt.keys():  # a fleet's: UAV-slots spent closer than env.fleet.min_separation_m
        out["collisions"] = nxt["collisions"].sum(-1)
    return out


def summarize(per_episode: dict[str, torch.Tensor], prefix: str = "eval/") -> dict[str, float]:
    """Mean over episodes under ``prefix``, plus the standard deviation as ``<name>_std``."""
    summary = {}
    for key, values in per_episode.items():
        values = values.double()
        summary[f"{prefix}{key}"] = values.mean().item()
        summary[f"{prefix}{key}_std"] = values.std(unbiased=False).item()
    return summary


def trajectory_record(env: EnvBase, trajectory: TensorDictBase, row: int = 0) -> dict[str, Any]:
    """Everything the trajectory plot needs, for one episode, as plain lists (JSON-ready)."""
    base = unwrap(env)
    nxt = trajectory["next"][row]
    start = base.start_m.tolist()
    return {
        "uav_position_m": [start, *nxt["uav_position"].tolist()],
        # a fleet's per UAV (T, K); one UAV's (T,)
        "tx_power_W": (nxt["agents", "tx_power_W"] if "agents" in nxt.keys() else nxt["tx_power_W"]).tolist(),
        "sensor_position_m": base.sensor_xy_m[row].tolist(),
        "collected_bits_per_sensor": nxt["collected_bits"].sum(0).tolist(),
        "area_m": base.area_m.tolist(),
        "coverage_m": base.coverage_m,
        "altitude_m": base.config.area.altitude_m,
        "tx_power_range_W": [base.config.uav.tx_power_min_W, base.config.uav.tx_power_max_W],
    }


def evaluate(env: EnvBase, policy, *, seed: int) -> tuple[dict[str, float], dict[str, list[float]], dict[str, Any]]:
    """(summary under ``eval/``, per-episode values, trajectory of episode 0)."""
    trajectory = rollout(env, policy, seed=seed)
    per_episode = episode_metrics(trajectory)
    return summarize(per_episode), {k: v.tolist() for k, v in per_episode.items()}, trajectory_record(env, trajectory)


# The non-learning references every run is reported against, on its own evaluation episodes:
# (label, baseline name, constructor arguments). The random policy draws from its own seeded
# generator, so it acts the same whatever ran before it.
REFERENCE_POLICIES: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("random", "random", {"seed": 0}),
    ("greedy_full", "greedy", {"power": "full"}),
    ("tour", "tour", {}),
)


def reference_summaries(env: EnvBase, *, seed: int, planner: bool = False) -> dict[str, dict[str, float]]:
    """Each reference policy's evaluation summary on the episodes of ``seed`` (on resampled
    layouts too: the Tour plans each episode's own map); ``planner`` adds the model-predictive
    planner (``uavbls.policies.planner`` at its defaults), which costs far more than the others."""

    policies = list(REFERENCE_POLICIES)
    if isinstance(unwrap(env), FleetEnv):  # the fleet's own: the split Tour, Greedy with claimed targets (P_max)
        policies = [(label, name, kwargs if name == "random" else {}) for label, name, kwargs in policies]
    if planner:  # for a fleet, over the joint action
        policies.append(("mpc", PLANNER, {}))
    return {label: evaluate(env, make_baseline(name, env, **kwargs), seed=seed)[0] for label, name, kwargs in policies}


def reward_upper_bound(config, generated_bits: torch.Tensor) -> torch.Tensor:
    """An upper bound of each episode's reward (docs/model.md, "How good can a policy be?"):
    every generated bit collected, fairness 1 in every slot, propulsion at the speed of least
    power within the move limits and the least transmit power P_min^U, for each of the
    ``env.n_uavs`` UAVs, no penalty [dimensionless].
    ``generated_bits``: the episodes' generated data (episodes,) [bit]."""

    uav, rw, slots = config.uav, config.reward, config.horizon_slots
    top_speed = (uav.max_move_x_m**2 + uav.max_move_y_m**2) ** 0.5 / config.slot_s
    speeds = torch.linspace(0.0, top_speed, 100_001, dtype=torch.float64)
    least_power_W = float(physics.rotary_wing_power_W(speeds, **uav.propulsion_kwargs()).min())
    slot_energy_J = physics.uav_energy_J(
        physics.charging_energy_J(torch.tensor(uav.tx_power_min_W, dtype=torch.float64), config.slot_s),
        physics.propulsion_energy_J(torch.tensor(least_power_W, dtype=torch.float64), config.slot_s),
    )
    # a fleet (env.n_uavs = K): K UAVs each at least that energy; data and fairness are the fleet's
    per_slot = -rw.alpha * config.n_uavs * float(slot_energy_J) / config.energy_ref_J + rw.gamma * 1.0
    return slots * per_slot + rw.beta * generated_bits.double() / rw.data_ref_bits


def collected_share(summary: dict[str, float]) -> float:
    """The share of the generated data that was collected (a summary's means)."""
    return summary["eval/data_bits"] / max(summary["eval/generated_bits"], 1.0)


def run_summary(
    *,
    algo: str,
    actor: str,
    replay: str,
    seed: int,
    eval_seed: int,
    frames: int,
    updates: int,
    device: str,
    evaluation: tuple[dict[str, float], dict[str, list[float]], dict[str, Any]],
    references: dict[str, Any],
    **extra: Any,
) -> dict[str, Any]:
    """The ``eval_summary.json`` record that training and ``uavbls.evaluate`` both write."""
    summary, per_episode, trajectory = evaluation
    return {
        # references for every summary: how much of the generated data was collected, and how far
        # the reward is from the analytic bound on the same episodes
        "bounds": {
            "collected_share": collected_share(summary),
            "references_collected_share": {label: collected_share(r) for label, r in references.items()},
            **({"reward_bound": float(bound.mean())} if (bound := extra.pop("reward_bound", None)) is not None else {}),
        },
        "algo": algo,
        "actor": actor,
        "replay": replay,
        "seed": seed,
        "eval_seed": eval_seed,
        "frames": frames,
        "updates": updates,
        "device": device,
        **extra,
        "metrics": summary,
        "reference_policies": references,
        "per_episode": per_episode,
        "trajectory": trajectory,
    }


SUMMARY_ROWS = (
    ("episode reward", "eval/episode_reward", 1.0, ""),
    ("data collected", "eval/data_bits", 1e-6, "Mbit"),
    ("UAV energy", "eval/energy_J", 1e-3, "kJ"),
    ("fairness", "eval/fairness", 1.0, ""),
)


def format_summary(result: dict[str, Any]) -> str:
    """The trained policy next to the references, one row per metric."""
    references = result["reference_policies"]
    header = f"  {'metric (per episode)':<22}{'trained':>16}" + "".join(f"{label:>14}" for label in references)
    lines = [header]
    for label, key, scale, unit in SUMMARY_ROWS:
        name = label + (f" [{unit}]" if unit else "")
        m = result["metrics"]
        row = f"  {name:<22}{m[key] * scale:>10.2f} ±{m[key + '_std'] * scale:<5.1f}"
        lines.append(row + "".join(f"{r[key] * scale:>14.2f}" for r in references.values()))
    bounds = result.get("bounds", {})
    if bounds:
        row = f"  {'collected share [%]':<22}{bounds['collected_share'] * 100:>10.1f}      "
        shares = bounds["references_collected_share"]
        lines.append(row + "".join(f"{shares[label] * 100:>14.1f}" for label in references))
    if "reward_bound" in bounds:
        lines.append(
            f"  upper bound of the episode reward on these episodes: {bounds['reward_bound']:.1f} "
            "(all data collected, fairness 1, least power; docs/model.md)"
        )
    return "\n".join(lines)
