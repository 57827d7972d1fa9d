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
from omegaconf import OmegaConf

from uavbls.envs.config import EnvConfig
from uavbls.envs.fleet import FleetEnv
from uavbls.policies.registry import FLEET_POLICIES, PLANNER, make_baseline
from uavbls.policies.scoring import collected_share, evaluate, reward_upper_bound
from uavbls.study.config import FleetStudyConfig
from uavbls.study.jobs import dispatch, write_plan
from uavbls.study.plan import Run, build_plan
from uavbls.study.store import current_or_make, defining_env, digest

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
    planner: dict[str, Any] | None = None,
) -> dict[str, Any] | None:
    """The store's record of ``baseline`` flying ``env_config``'s fleet on the held-out episodes,
    made now when it does not stand (``fingerprint`` None: read only). ``planner``: ``baseline``
    names the planner with these settings besides its defaults."""
    k, n = env_config.n_uavs, env_config.n_sensors
    name = cell_name(baseline, k, n)
    config = dataclasses.asdict(env_config)
    env = FleetEnv(env_config, batch_size=episodes, seed=0)
    policy_name, kwargs = (PLANNER, planner) if planner is not None else (baseline, {})
    settings = getattr(make_baseline(policy_name, env, **kwargs), "settings", None)  # a planner's key its cells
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
        summary, per_episode, trajectory = evaluate(env, make_baseline(policy_name, env, **kwargs), seed=eval_seed)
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


# ---------------------------------------------------------------------------- the learner cells
def learner_runs(config: FleetStudyConfig) -> list[Run]:
    """Every learner run of the study, seed-major (a study stopped part-way holds every cell's
    first seed): ``<algo>_k<K>_n<N>_s<seed>``, trained at its learner's regime settings plus
    ``train_overrides``."""
    runs = []
    for seed in config.seeds:
        for k, n in config.learner_cells:
            for algo in config.learners:
                overrides = [
                    *config.learner_variants[algo],
                    *config.train_overrides,
                    f"env.n_uavs={k}",
                    f"env.n_sensors={n}",
                    f"seed={seed}",
                    "logger=csv",
                    "threads=1",
                    "train.progress=false",
                    "train.plots=false",
                ]
                runs.append(Run(algo, seed, overrides, label=f"{algo}_k{k}_n{n}"))
    return runs


def train_learners(config: FleetStudyConfig, runs: list[Run], store: Path) -> None:
    """Every learner run trained or reused by its own job (``uavbls.study.jobs``), scored by its
    final policy on the cells' held-out episodes."""
    work = Path(config.work_dir)
    held_out = {"episodes": config.episodes, "seed": config.eval_seed, "checkpoint": "latest"}
    plan = build_plan(
        "fleet_study", runs, store=store, work_dir=work, held_out=held_out, threads=1, allow_dirty=config.allow_dirty
    )
    plan_path = write_plan(work / "plan.json", plan)
    log.info("dispatching %d learner runs (%d lanes)", len(runs), config.jobs)
    dispatch(plan_path, [run.name for run in runs], launcher="joblib", jobs=config.jobs, log_path=work / "dispatch.log")


def learner_table(runs: list[Run], records: dict[str, dict[str, Any]], cells: dict[str, Any]) -> dict[str, Any]:
    """Each learner's cell: its held-out reward over the seeds whose records stand, and how many of
    them beat the split Tour of the same cell (``cells``, :func:`fleet_table`) on those episodes."""
    by_cell: dict[tuple[str, int, int], list[tuple[int, dict[str, Any]]]] = {}
    for run in runs:
        if run.name in records:
            k = int(next(o for o in run.overrides if o.startswith("env.n_uavs=")).split("=")[1])
            n = int(next(o for o in run.overrides if o.startswith("env.n_sensors=")).split("=")[1])
            by_cell.setdefault((run.variant, k, n), []).append((run.seed, records[run.name]))
    for (_, k, n), seeded in by_cell.items():
        cell_env = defining_env(OmegaConf.to_container(OmegaConf.structured(EnvConfig(n_sensors=n, n_uavs=k))))
        for _, record in seeded:
            if defining_env(record["config"]["env"]) != cell_env:
                raise RuntimeError(
                    f"{record['run']} trained on another env than its cell's (K = {k}, N = {n}): a learner must meet "
                    "the baselines' episodes"
                )
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for (algo, k, n), seeded in sorted(by_cell.items(), key=lambda item: (item[0][2], item[0][1], item[0][0])):
        rewards = [record["held_out"]["metrics"]["eval/episode_reward"] for _, record in seeded]
        shares = [collected_share(record["held_out"]["metrics"]) for _, record in seeded]
        tour = cells.get(str(n), {}).get(str(k), {}).get("tour", {}).get("reward")
        out.setdefault(str(n), {}).setdefault(str(k), {})[algo] = {
            "seeds": [seed for seed, _ in seeded],
            "reward_per_seed": rewards,
            "reward": sum(rewards) / len(rewards),
            "reward_min": min(rewards),
            "reward_max": max(rewards),
            "collected_share": sum(shares) / len(shares),
            "fairness": sum(r["held_out"]["metrics"]["eval/fairness"] for _, r in seeded) / len(seeded),
            "frames": [record["frames"] for _, record in seeded],
            "tour_reward": tour,
            "seeds_above_tour": None if tour is None else sum(r > tour for r in rewards),
            "records": [record["run"] for _, record in seeded],
        }
    return out
