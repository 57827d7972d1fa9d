"""Outside learners: Stable-Baselines3's PPO at its defaults, held to the rules of a study's own
PPO run (env, evaluation episodes and cadence, plateau rule, frame cap) and shown beside the
study's learners where the store holds its records (the repository's sb3_reference script
trains it). This module says which rules those are and whether a record still stands for them;
it needs no Stable-Baselines3.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from omegaconf import OmegaConf

from uavbls.config.compose import compose_train_config
from uavbls.config.schema import to_config
from uavbls.study.golden import checkable_baseline_fingerprint
from uavbls.study.plan import plan_runs
from uavbls.study.store import defining_env
from uavbls.training.sb3 import N_ENVS, ROLLOUT_FRAMES

VARIANT = "sb3_ppo"  # its id in the study's tables and its records' names


@dataclasses.dataclass
class Rules:
    """What the study's ``ppo`` run of this seed is held to, and so SB3's PPO too."""

    env: dict[str, Any]  # the env config, resolved
    curve_episodes: int
    curve_seed: int  # seed + eval.seed_offset
    eval_every_frames: int
    plateau_window: int | None
    plateau_tolerance: float
    frame_cap: int
    held_out_seed: int
    held_out_episodes: int


def study_rules(cfg: Any, seed: int) -> Rules:
    """The rules of the ``ppo`` run of ``seed`` in the Fig. 2 study ``cfg``, composed as the study
    composes them; refused where SB3's rollouts cannot keep them."""
    ppo = dataclasses.replace(cfg, algorithms=["ppo"], seeds=[seed])
    (run,) = plan_runs(ppo)
    composed = compose_train_config(run.overrides)
    config = to_config(composed)
    rules = Rules(
        # as paper_fig2's study_env has it: an env option added later, at its default, changes no rule
        env=defining_env(OmegaConf.to_container(composed.env, resolve=True)),
        curve_episodes=config.eval.episodes,
        curve_seed=seed + config.eval.seed_offset,
        eval_every_frames=config.train.eval_every_frames,
        plateau_window=config.train.plateau_window,
        plateau_tolerance=config.train.plateau_tolerance,
        frame_cap=config.train.total_frames,
        held_out_seed=cfg.eval_seed,
        held_out_episodes=cfg.eval_episodes,
    )
    for name in ("eval_every_frames", "frame_cap"):
        if getattr(rules, name) % ROLLOUT_FRAMES:
            raise ValueError(
                f"{cfg.name}: its PPO's {name}={getattr(rules, name)} is not a multiple of SB3's rollout of "
                f"{ROLLOUT_FRAMES} frames ({N_ENVS} envs × 2048 steps), so SB3 could not be held to it; "
                "use a profile whose PPO cadence and cap are (converged, held_out)"
            )
    return rules


def current(cfg: Any, seed: int, record: dict[str, Any]) -> str | None:
    """Why ``record`` does not stand for SB3's PPO on ``seed`` of study ``cfg`` today (None: it
    does): made under other rules, or before a change to the env or the baselines' code moved
    their numbers (``uavbls.study.golden.baseline_fingerprint``). Needs no SB3 (the docs check it in CI)."""
    try:
        rules = study_rules(cfg, seed)
    except ValueError as error:  # a study whose PPO SB3 cannot be held to shows no SB3 record
        return f"cannot be held to this study's rules: {error}"
    if record.get("config", {}).get("rules") != dataclasses.asdict(rules):
        return "made under other rules (env, episodes, cadence, plateau or cap)"
    fingerprint = checkable_baseline_fingerprint()
    if fingerprint is not None and record.get("golden") != fingerprint:
        return f"retired: the env or the baselines moved (fingerprint {record.get('golden')})"
    return None
