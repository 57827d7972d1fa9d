"""The fleet study's cells (docs/fleet.md): every fleet baseline and the planner at K UAVs and N
sensors on the same held-out episodes, each a record of the results store, and the reward bound of
that fleet.

A cell's record is kept while its key stands: the env's config, the baseline (the planner's full
settings), the episodes and a fingerprint of the fleet policies' behaviour
(:func:`fleet_baseline_fingerprint`, computed here on a tiny fleet: a change to the fleet env, a
fleet baseline or the planner remakes every cell)."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

import torch

from uavbls.envs.config import EnvConfig
from uavbls.envs.fleet import FleetEnv
from uavbls.policies.registry import FLEET_POLICIES, make_baseline
from uavbls.policies.scoring import collected_share, evaluate, reward_upper_bound
from uavbls.study.store import current_or_make, digest

log = logging.getLogger("uavbls.study.fleet")


def fleet_baseline_fingerprint() -> str:
    """Every fleet policy's per-episode numbers on a tiny fleet of two (the planner on a short
    horizon): a change to the fleet env, a fleet baseline or the planner moves it."""
    env = FleetEnv(EnvConfig(n_sensors=6, n_uavs=2, horizon_slots=30), batch_size=2, seed=0)
    settings = {"mpc": {"samples": 8, "horizon": 5, "seed_policy": "tour"}}
    return digest(
        {name: evaluate(env, make_baseline(name, env, **settings.get(name, {})), seed=1)[1] for name in FLEET_POLICIES}
    )


def cell_name(baseline: str, n_uavs: int, n_sensors: int) -> str:
    return f"baseline_{baseline}_k{n_uavs}_n{n_sensors}"


def cell_record(
    store: Path,
    env_config: EnvConfig,
    baseline: str,
    *,
    episodes: int,
    eval_seed: int,
    fingerprint: str,
    study: str,
) -> dict[str, Any] | None:
    """The store's record of ``baseline`` flying ``env_config``'s fleet on the held-out episodes,
    made now when it does not stand (``fingerprint`` None: read only)."""
    k, n = env_config.n_uavs, env_config.n_sensors
    name = cell_name(baseline, k, n)
    config = dataclasses.asdict(env_config)
    env = FleetEnv(env_config, batch_size=episodes, seed=0)
    settings = getattr(make_baseline(baseline, env), "settings", None)  # the planner's: its defaults key its cells
    key = digest(
        {
            "env": config,
            "baseline": baseline,
            "eval_seed": eval_seed,
            "episodes": episodes,
            **({"settings": dataclasses.asdict(settings)} if settings is not None else {}),
        }
    )

    def evaluated() -> dict[str, Any]:
        summary, per_episode, trajectory = evaluate(env, make_baseline(baseline, env), seed=eval_seed)
        bound = reward_upper_bound(env_config, torch.tensor(per_episode["generated_bits"]))
        log.info("evaluated %s: episode reward %.2f", name, summary["eval/episode_reward"])
        return {
            "study": study,
            "run": name,
            "variant": baseline,
            "n_uavs": k,
            "n_sensors": n,
            "held_out": {
                "eval_seed": eval_seed,
                "episodes": episodes,
                "metrics": summary,
                "per_episode": per_episode,
                "trajectory": trajectory,
            },
            "collected_share": collected_share(summary),
            "energy_per_uav_J": summary["eval/energy_J"] / k,
            "reward_bound": float(bound.mean()),
        }

    record, _ = current_or_make(
        store / f"{name}.json",
        key=key,
        golden=fingerprint,
        make=evaluated if fingerprint is not None else None,
        name=name,
        making="evaluating",
    )
    return record


def fleet_table(records: dict[tuple[str, int, int], dict[str, Any]]) -> dict[str, Any]:
    """The study's summary, cell by cell: ``cells[N][K][baseline]`` → its numbers."""
    cells: dict[str, dict[str, dict[str, Any]]] = {}
    for (baseline, k, n), record in sorted(records.items(), key=lambda item: (item[0][2], item[0][1], item[0][0])):
        metrics = record["held_out"]["metrics"]
        cells.setdefault(str(n), {}).setdefault(str(k), {})[baseline] = {
            "reward": metrics["eval/episode_reward"],
            "reward_std": metrics["eval/episode_reward_std"],
            "data_Mbit": metrics["eval/data_bits"] / 1e6,
            "collected_share": record["collected_share"],
            "fairness": metrics["eval/fairness"],
            "energy_per_uav_kJ": record["energy_per_uav_J"] / 1e3,
            "collisions": metrics["eval/collisions"],  # UAV-slots in a collision, summed over the episode
            "reward_bound": record["reward_bound"],
            "record": record["run"],
        }
    return cells
