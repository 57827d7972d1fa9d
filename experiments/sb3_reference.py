"""Stable-Baselines3's PPO at its defaults, trained to its plateau under a Fig. 2 study's own rules
and scored on that study's held-out episodes: the outside reference of [PLANNER] ("the best
learner above SB3 PPO's plateau", docs/algorithms.md).

``python -m experiments.sb3_reference "study=['profile=converged','observation=rich']" [seeds=[0,1,2]] [work_dir=DIR]``
(config: ``conf/sb3_reference/sb3_reference.yaml``, every field documented in
``uavbls.study.config.Sb3ReferenceConfig``). ``study`` lists the ``experiments.paper_fig2`` overrides
that name the study, each a quoted string of a Hydra list (its ``=`` must be quoted), exactly as that
study's command takes them: ``python -m experiments.paper_fig2 profile=converged observation=rich``
is ``study=['profile=converged','observation=rich']`` here, and an override that holds a list keeps
its own quotes inside (``study=['profile=tiny','train_overrides=["env.n_sensors=4"]']``). The rules
the study is held to, and whether a record still stands, are ``uavbls.study.external``'s; a study
that does not compose, or a bad value, is refused in one line naming the field.

**The same rules as our PPO in that study.** The env config, the curve's evaluation episodes
(``eval.episodes`` of ``seed + eval.seed_offset``), the evaluation cadence
(``train.eval_every_frames``), the plateau criterion (``train.plateau_window`` /
``plateau_tolerance``, ``uavbls.training.plateau.plateau_reached``) and the frame cap are those of the study's
``ppo`` run of the same seed, composed by the study's own code. Every budget counts frames, so the
record does not depend on the machine or its load. SB3 keeps its defaults
(``PPO("MlpPolicy", make_vec_env(n_envs=8))``: 2048-step rollouts, 10 epochs of 64, one CPU
thread) on ``gymnasium.make("uavbls/UavBls-v0", config=<the study's env config>)``. The policy is
evaluated (deterministic, ``policy._predict`` clipped into the action box as ``predict`` does)
each time a rollout begins on or after the next multiple of the cadence, so every evaluated policy
is the one after a whole update, and the last evaluation is the policy that is scored.

**Records.** Each finished seed writes ``sb3_ppo_s<seed>.json`` into the study's store folder, in
the record format of ``uavbls.study.jobs`` (curve against frames and seconds, held-out scores on the
study's ``eval_episodes`` of ``eval_seed``), and is reused while its key (env, SB3 settings and
version, seed, budgets, episodes) matches. The study (``uavbls.study``) lists it as an *external*
policy beside the learners (``external`` in ``conf/fig2/paper_fig2.yaml``); it never trains it. The
model is saved in ``work_dir``.

**Resume.** After each evaluation the run's whole state goes to ``work_dir`` as
``sb3_ppo_s<seed>.resume.pt`` (policy and optimiser, SB3's counters and last observations, each
env's simulator state, the torch and NumPy random streams, the curve so far), written in
one atomic rename and loaded with ``torch.load(weights_only=True)``. A killed or stopped seed
continues from its last evaluation and ends with the same record as an unbroken run (tested), so a
plateau of several hours can be reached over several sessions or cluster jobs. A resume file of
another run (key), or made before a change that moved the env or the baselines (fingerprint), is
refused by name.

Needs ``pip install -e ".[bench]"`` (Stable-Baselines3).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.errors import HydraException
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException
from uavbls.conf import CONF_DIR

from uavbls.config.schema import to_config
from uavbls.config.schemas import register_configs
from uavbls.config.validation import ConfigError, first_line
from uavbls.envs import UavBlsEnv
from uavbls.envs.config import env_config_from_dict
from uavbls.policies.scoring import evaluate, reference_summaries
from uavbls.study.config import Fig2Config, Sb3ReferenceConfig
from uavbls.study.external import VARIANT, Rules, study_rules
from uavbls.study.golden import baseline_fingerprint
from uavbls.study.plan import compose_fig2, store_folder
from uavbls.study.store import (
    code_commit,
    current_or_make,
    digest,
    read_record,
    stale_reason,
    training_commit,
    write_record,
)
from uavbls.training.plateau import plateau_reached
from uavbls.training.sb3 import N_ENVS, Clock, missing_sb3_message, sb3_eval_policy, sb3_model

log = logging.getLogger("sb3_reference")
register_configs()


# ---------------------------------------------------------------------------------------- one seed
def record_key(rules: Rules, seed: int) -> str:
    import stable_baselines3

    sb3 = {
        "class": "PPO",
        "policy": "MlpPolicy",
        "n_envs": N_ENVS,
        "defaults": True,
        "version": stable_baselines3.__version__,
    }
    return digest({"rules": dataclasses.asdict(rules), "sb3": sb3, "seed": seed})


RESUME_FORMAT = 1


def resume_path(work_dir: Path, seed: int) -> Path:
    return work_dir / f"{VARIANT}_s{seed}.resume.pt"


def save_progress(path: Path, model, key: str, golden: str, progress: dict[str, Any]) -> None:
    """Everything an SB3 PPO run needs to go on bit for bit from a rollout's start, as tensors and
    plain containers, committed by one rename."""
    import numpy as np

    from uavbls.training.checkpoint import global_rng_state

    envs = []
    for monitored in model.env.envs:
        state = monitored.unwrapped.env.save_state()
        envs.append(
            {
                "rows": state.rows.to_dict(),
                "rng": state.rng,
                "noise_group": state.noise_group,
                "episode_rewards": [float(r) for r in monitored.rewards],  # SB3's Monitor: its episode so far
            }
        )
    payload = {
        "format": RESUME_FORMAT,
        "key": key,
        "golden": golden,  # the env and baselines' fingerprint when it was made
        "num_timesteps": model.num_timesteps,
        "n_updates": model._n_updates,
        "policy": model.policy.state_dict(),
        "optimizer": model.policy.optimizer.state_dict(),
        "last_obs": torch.from_numpy(np.array(model._last_obs)),
        "last_episode_starts": torch.from_numpy(np.array(model._last_episode_starts)),
        "envs": envs,
        "rng": global_rng_state(),
        "progress": progress,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_progress(path: Path, model, key: str, golden: str) -> dict[str, Any]:
    """Put ``model`` (built as :func:`sb3_model` builds it) where the run saved in ``path`` was;
    returns its ``progress``. Loads no code; a file of another run (``key``), or made before a
    change that moved the env or the baselines (``golden``), is refused by name."""
    from tensordict import TensorDict

    from uavbls.config.validation import first_line
    from uavbls.envs.uav_bls import SimulatorState
    from uavbls.training.checkpoint import CheckpointError, load_state_file, restore_global_rng_state

    saved = load_state_file(path)
    if not isinstance(saved, dict) or saved.get("format") != RESUME_FORMAT:
        raise CheckpointError(f"{path} is not an SB3 reference resume file (format {RESUME_FORMAT})")
    if saved.get("key") != key:
        raise CheckpointError(
            f"{path} belongs to another run (key {saved.get('key')}, this one {key}): "
            "remove it to train this seed from the start"
        )
    if saved.get("golden") != golden:
        raise CheckpointError(
            f"{path} was made before a change that moved the env or the baselines (fingerprint "
            f"{saved.get('golden')}, now {golden}): remove it to train this seed from the start"
        )
    try:
        model.policy.load_state_dict(saved["policy"])
        model.policy.optimizer.load_state_dict(saved["optimizer"])
        model.num_timesteps, model._n_updates = saved["num_timesteps"], saved["n_updates"]
        model._last_obs = saved["last_obs"].numpy()
        model._last_episode_starts = saved["last_episode_starts"].numpy()
        model.env.reset()  # through every wrapper (Monitor, Gymnasium's order check); the state is then overwritten
        for monitored, state in zip(model.env.envs, saved["envs"], strict=True):
            rows = TensorDict(state["rows"], batch_size=[1])
            monitored.unwrapped.env.load_state(SimulatorState(rows, state["rng"], state["noise_group"]))
            monitored.rewards = list(state["episode_rewards"])
        restore_global_rng_state(saved["rng"])
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as error:
        raise CheckpointError(f"{path} is not a usable SB3 reference resume file: {first_line(error)}") from None
    return saved["progress"]


def train_and_score(study: str, rules: Rules, seed: int, key: str, work_dir: Path, golden: str) -> dict[str, Any]:
    """Train SB3's PPO on ``seed`` to its plateau (or the frame cap), going on from its resume file
    in ``work_dir`` where there is one, and return its record."""
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    env_config = env_config_from_dict(rules.env)
    model = sb3_model(VARIANT, env_config, seed)
    policy = sb3_eval_policy(model)
    curve_env = UavBlsEnv(env_config, batch_size=rules.curve_episodes, seed=seed)
    if model.observation_space.shape[-1] != curve_env.observation_spec["observation"].shape[-1]:
        raise RuntimeError("the Gymnasium view and the batched env disagree on the observation width")
    progress = {
        "curve": {"frames": [], "updates": [], "train_s": []},
        "next_eval": rules.eval_every_frames,
        "wall_s": 0.0,
    }
    checkpoint = resume_path(work_dir, seed)
    if checkpoint.exists():
        progress = load_progress(checkpoint, model, key, golden)
        log.info("%s_s%d: resuming from %s at %d frames", VARIANT, seed, checkpoint, model.num_timesteps)
    curve = progress["curve"]
    clock = Clock(already=curve["train_s"][-1] if curve["train_s"] else 0.0)
    start = time.perf_counter() - progress["wall_s"]
    stopped: list[str] = []

    def evaluation() -> None:
        resume = clock.pause()
        metrics = evaluate(curve_env, policy, seed=rules.curve_seed)[0]
        for name, value in (
            ("frames", model.num_timesteps),
            ("updates", model._n_updates),
            ("train_s", clock.seconds()),
        ):
            curve[name].append(value)
        for name, value in metrics.items():
            if not name.endswith("_std"):
                curve.setdefault(name, []).append(float(value))
        rewards = curve["eval/episode_reward"]
        log.info("%s_s%d: %d frames, %.0f s: %+.1f", VARIANT, seed, model.num_timesteps, clock.seconds(), rewards[-1])
        if rules.plateau_window is not None and plateau_reached(rewards, rules.plateau_window, rules.plateau_tolerance):
            stopped.append("plateau")
        elif model.num_timesteps >= rules.frame_cap:
            stopped.append("total_frames")
        else:
            progress["wall_s"] = time.perf_counter() - start
            save_progress(checkpoint, model, key, golden, progress)
        resume()

    class Watch(BaseCallback):
        def _on_rollout_start(self) -> None:
            # A rollout begins after the update on the last one: the policy evaluated is whole.
            if model.num_timesteps >= min(progress["next_eval"], rules.frame_cap):
                while progress["next_eval"] <= model.num_timesteps:
                    progress["next_eval"] += rules.eval_every_frames
                evaluation()

        def _on_step(self) -> bool:
            return not stopped

    # The same total as an unbroken run's, so SB3's progress (and any schedule) is the same.
    model.learn(total_timesteps=10**15 - model.num_timesteps, callback=Watch(), reset_num_timesteps=False)
    work_dir.mkdir(parents=True, exist_ok=True)
    model.save(work_dir / f"{VARIANT}_s{seed}.zip")
    summary, per_episode, trajectory = held_out_evaluation(rules, policy)
    references = reference_summaries(curve_env, seed=rules.curve_seed)
    return {
        "study": study,
        "run": f"{VARIANT}_s{seed}",
        "variant": VARIANT,
        "seed": seed,
        "key": key,
        "golden": golden,  # the env and baselines' fingerprint: a change that moves them retires this record
        "commit": code_commit(),
        "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "config": {"rules": dataclasses.asdict(rules), "sb3": {"class": "PPO", "n_envs": N_ENVS, "defaults": True}},
        "stopped": stopped[0],
        "frames": curve["frames"][-1],  # the evaluated (and scored) policy's frames
        "updates": curve["updates"][-1],  # SB3's count: epochs over rollouts
        "train_s": curve["train_s"][-1],  # information only
        "wall_s": time.perf_counter() - start,  # information only
        "curve": curve,
        "curve_references": {
            label: {k: v for k, v in s.items() if not k.endswith("_std")} for label, s in references.items()
        },
        "held_out": {
            "eval_seed": rules.held_out_seed,
            "episodes": rules.held_out_episodes,
            "checkpoint": "latest",
            "metrics": summary,
            "per_episode": per_episode,
            "trajectory": trajectory,
        },
    }


def held_out_evaluation(rules: Rules, policy):
    """``policy`` on the study's held-out episodes, as its baselines are scored: (summary,
    per-episode values, trajectory of episode 0)."""
    env = UavBlsEnv(env_config_from_dict(rules.env), batch_size=rules.held_out_episodes, seed=0)
    return evaluate(env, policy, seed=rules.held_out_seed)


def score(rules: Rules, model_path: Path) -> dict[str, list[float]]:
    """The saved model's per-episode scores on the study's held-out episodes, with today's code."""
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    return held_out_evaluation(rules, sb3_eval_policy(PPO.load(model_path, device="cpu")))[1]


def study_config(overrides: list[str]) -> Fig2Config:
    """The Fig. 2 study that ``overrides`` name; one that does not compose, or holds a bad value, is
    a :class:`ConfigError` naming ``study``."""
    try:
        return compose_fig2(overrides)
    except (HydraException, OmegaConfBaseException, ValueError) as error:
        raise ConfigError(f"study={overrides!r} is invalid: {first_line(error)}") from None


def run(cfg: Fig2Config, seeds: list[int] | None, work_dir: Path | None, allow_dirty: bool = False) -> list[Path]:
    """Train-or-reuse SB3's PPO on each seed of the study ``cfg``; the records' paths.

    A record whose key matches but which an env or baseline change retired is scored again from
    its saved model: the same numbers keep it (a refactor), other numbers train it anew."""
    training_commit(allow_dirty)  # a record names the code that made it: refuse a dirty tree
    store = store_folder(cfg)
    work = (work_dir or Path("outputs") / "sb3_reference" / cfg.name).resolve()
    golden = baseline_fingerprint()
    written = []
    for seed in cfg.seeds if seeds is None else seeds:
        rules = study_rules(cfg, seed)
        key = record_key(rules, seed)
        path, model_path = store / f"{VARIANT}_s{seed}.json", work / f"{VARIANT}_s{seed}.zip"
        record = read_record(path)
        reason = stale_reason(record, key=key, golden=golden)
        rescorable = reason is not None and record is not None and record["key"] == key and model_path.exists()
        if rescorable and score(rules, model_path) == record["held_out"]["per_episode"]:
            write_record(path, {**record, "golden": golden})
            log.info("%s_s%d: scored again from %s, the same numbers: kept", VARIANT, seed, model_path)
        record, trained = current_or_make(
            path,
            key=key,
            golden=golden,
            make=lambda rules=rules, seed=seed, key=key: train_and_score(cfg.name, rules, seed, key, work, golden),
            name=f"{VARIANT}_s{seed}",
            making="training",
        )
        if trained:
            assert record is not None
            resume_path(work, seed).unlink(missing_ok=True)  # the record stands for the run now
            log.info(
                "%s_s%d: %s after %d frames, held-out reward %+.1f; record %s",
                VARIANT,
                seed,
                record["stopped"],
                record["frames"],
                record["held_out"]["metrics"]["eval/episode_reward"],
                path,
            )
        written.append(path)
    return written


@hydra.main(config_path=str(CONF_DIR / "sb3_reference"), config_name="sb3_reference", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        args = to_config(cfg, Sb3ReferenceConfig)
        study = study_config(args.study)
    except ConfigError as error:
        raise SystemExit(f"sb3_reference: {error}") from None
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s] %(message)s", force=True)
    problem = missing_sb3_message()
    if problem:
        raise SystemExit(problem)
    from uavbls.training.checkpoint import CheckpointError

    try:
        paths = run(study, args.seeds, Path(args.work_dir) if args.work_dir else None, args.allow_dirty)
    except CheckpointError as error:
        raise SystemExit(f"sb3_reference: {error}") from None
    for path in paths:
        print(path)


if __name__ == "__main__":
    main()
