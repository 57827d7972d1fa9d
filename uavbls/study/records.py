"""The study's records other than its training runs: each baseline's on the held-out episodes,
keyed and fingerprinted like a run's, and the outside learners' that still stand."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

from uavbls.envs import UavBlsEnv
from uavbls.envs.config import env_config_from_dict
from uavbls.policies.registry import make_baseline
from uavbls.policies.scoring import evaluate
from uavbls.study.config import Fig2Config
from uavbls.study.external import current
from uavbls.study.golden import baseline_fingerprint, checkable_baseline_fingerprint
from uavbls.study.store import current_or_make, digest, read_record

log = logging.getLogger("uavbls.study.records")


def baseline_settings(env: UavBlsEnv, name: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    policy = make_baseline(name, env, **kwargs)
    settings = getattr(policy, "settings", None)
    return dataclasses.asdict(settings) if settings is not None else {}


def baseline_records(cfg: Fig2Config, env_config: dict[str, Any], store: Path, *, train: bool) -> dict[str, Any]:
    """Each baseline's record (per seed for a seeded one) on the study's held-out episodes."""
    typed = env_config_from_dict(env_config)
    fingerprint = baseline_fingerprint() if train else checkable_baseline_fingerprint()
    env = UavBlsEnv(typed, batch_size=cfg.eval_episodes, seed=0)
    results: dict[str, list[dict[str, Any]]] = {}
    for baseline_id, spec in cfg.baselines.items():
        results[baseline_id] = []
        for seed in cfg.seeds if spec.seeded else [None]:
            kwargs = dict(spec.kwargs) | ({"seed": seed} if seed is not None else {})
            name = f"baseline_{baseline_id}" + (f"_s{seed}" if seed is not None else "")
            key = digest(
                {
                    "env": env_config,
                    "baseline": spec.name,
                    "kwargs": kwargs,
                    # a planner's full settings: a change of its defaults is another baseline
                    "settings": baseline_settings(env, spec.name, kwargs),
                    "eval_seed": cfg.eval_seed,
                    "episodes": cfg.eval_episodes,
                }
            )
            path = store / f"{name}.json"

            def evaluated(
                name: str = name, seed: int | None = seed, baseline_id: str = baseline_id, spec=spec, kwargs=kwargs
            ):
                summary, per_episode, trajectory = evaluate(
                    env, make_baseline(spec.name, env, **kwargs), seed=cfg.eval_seed
                )
                log.info("evaluated baseline %s: episode reward %.2f", name, summary["eval/episode_reward"])
                return {
                    "study": cfg.name,
                    "run": name,
                    "variant": baseline_id,
                    "seed": seed,
                    "held_out": {
                        "eval_seed": cfg.eval_seed,
                        "episodes": cfg.eval_episodes,
                        "metrics": summary,
                        "per_episode": per_episode,
                        "trajectory": trajectory,
                    },
                }

            record, _ = current_or_make(
                path, key=key, golden=fingerprint, make=evaluated if train else None, name=name, making="evaluating"
            )
            if record is None:
                raise RuntimeError(f"the store has no current record {path}: evaluate it (report_only=false)")
            results[baseline_id].append(record)
    return results


def external_records(cfg: Fig2Config, store: Path) -> dict[str, list[dict[str, Any]]]:
    """The store's current records of each outside learner for this study, by seed; a record made
    under other rules or before a code change is left out, with a warning."""
    found: dict[str, list[dict[str, Any]]] = {}
    for external_id in cfg.external:
        for seed in cfg.seeds:
            record = read_record(store / f"{external_id}_s{seed}.json")
            if record is None:
                continue
            reason = current(cfg, seed, record)
            if reason is not None:
                log.warning("%s_s%d is left out: %s", external_id, seed, reason)
                continue
            found.setdefault(external_id, []).append(record)
    return found
