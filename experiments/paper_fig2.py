"""Reproduce the paper's Fig. 2: ``python -m experiments.paper_fig2 profile=converged|held_out|readme|quick|full|tiny``.

The pipeline, top to bottom (config: ``conf/fig2/paper_fig2.yaml`` and ``conf/fig2/profile/``):

1. **baselines**: the non-learning policies (``uavbls.policies.baselines``, the MPC planner included) on
   the study's held-out episodes, each kept as a record of the results store
   (``uavbls.study.store``, ``<store_dir>/baseline_<name>.json``) and reused while current;
2. **train** every learning policy (SAC-PP, SAC, TQC, TD3, PPO and the ablations SAC + PER and
   SAC + Performer) on every seed with the same budget, counted in frames: one job per run of
   ``python -m uavbls.study.jobs -m ... hydra/launcher=<launcher>`` (``uavbls.study.jobs``), which reuses the
   store's record of a run while its config and its learner's golden fingerprint match, and
   otherwise trains it, scores it on the held-out episodes and writes its record;
3. **statistics** (``uavbls.report.stats``), from the store's records alone: learning curves with
   bootstrap intervals across seeds, per-episode means with run-and-episode bootstrap intervals,
   rliable's IQM and probability of improvement with stratified bootstrap intervals (one stratum
   per held-out episode), convergence speed and stability, and the paper's claims, each checked
   on the metric it is stated for;
4. **outputs** in ``<out_dir>``: ``fig2.png`` (a–d, also as ``fig2a.png`` … ``fig2d.png``),
   ``aggregates.png``, ``plateaus.png``, ``trajectories/<policy>.png``, ``results.csv``,
   ``results.json`` and ``results.md``; ``docs=docs/results.md`` re-renders that page's blocks.

``report_only=true`` skips training and redraws everything from the store, on any machine.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import logging
import os
import re
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from uavbls.config.compose import compose_config, compose_train_config
from uavbls.envs import UavBlsEnv
from uavbls.policies.registry import make_baseline
from uavbls.policies.scoring import evaluate, reward_upper_bound
from uavbls.report.plots import plot_trajectory
from uavbls.report.stats import (
    Interval,
    bootstrap_ci,
    hierarchical_bootstrap_ci,
    iqm,
    probability_of_improvement,
    stratified_bootstrap_ci,
)
from uavbls.study.golden import GOLDEN_FILE, GoldenKernelsUnavailable, pinned_call, read_golden
from uavbls.study.jobs import dispatch, write_plan
from uavbls.study.launch import LAUNCHERS
from uavbls.study.store import digest, git_commit, read_record, read_study, run_key, stale_reason, write_record

log = logging.getLogger("paper_fig2")
REPO = Path(__file__).resolve().parents[1]

# Per-episode metrics of the bar panels (b)–(d), then the objective; SI units as in eval_summary.json.
PANELS = {
    "data_bits": ("(b) data collected per episode [bit]", "data [Mbit]", 1e-6),
    "energy_J": ("(c) UAV energy per episode [J]", "energy [kJ]", 1e-3),
    "fairness": ("(d) Jain fairness at episode end", "fairness", 1.0),
}
OBJECTIVE = "episode_reward"
COLLECTED_SHARE = "collected_share"  # data collected / data the sensors generated in the episode
METRICS = (OBJECTIVE, *PANELS, COLLECTED_SHARE)
PLANNER = "mpc"  # the baseline that "of planner" divides by: the model-predictive planner


@dataclass
class VariantConfig:
    """One learning policy: its name in figures and the ``uavbls.train`` overrides that define it."""

    label: str = MISSING
    overrides: list[str] = field(default_factory=list)


@dataclass
class BaselineConfig:
    """One non-learning policy of ``uavbls.policies.baselines``."""

    label: str = MISSING
    name: str = MISSING  # a key of uavbls.policies.baselines.BASELINES
    kwargs: dict[str, Any] = field(default_factory=dict)  # constructor arguments
    seeded: bool = False  # True: one "run" per experiment seed (the policy's own randomness)


@dataclass
class ExternalConfig:
    """A learner trained outside this project's code, shown beside ours where the store holds its
    records for the study (``<id>_s<seed>.json``, on the same env and held-out episodes); the study
    never trains it."""

    label: str = MISSING
    # The module whose ``python -m <module> <the study's overrides>`` writes its records and whose
    # ``current(cfg, seed, record)`` says why a record no longer stands for it (None: it does).
    module: str = MISSING


@dataclass
class Fig2Config:
    """Arguments of ``python -m experiments.paper_fig2``; profiles in ``conf/fig2/profile/`` set the budget."""

    name: str = "paper_fig2"  # experiment name: the wandb group of every run, and its folder in the store
    out_dir: str = (
        "outputs/${name}"  # figures, tables, the plan and logs; run folders under <out_dir>/runs/ (not in git)
    )
    store_dir: str = "experiments/results/store/${name}"  # the results store's folder of this study (committed)
    report_only: bool = False  # true: regenerate the outputs from the store alone, training nothing
    docs: str | None = None  # a Markdown file whose generated blocks are re-rendered afterwards (docs/results.md)
    variants: dict[str, VariantConfig] = field(default_factory=dict)  # every known learning policy
    algorithms: list[str] = field(default_factory=list)  # the variants trained, in figure order
    baselines: dict[str, BaselineConfig] = field(default_factory=dict)  # non-learning policies, in figure order
    external: dict[str, ExternalConfig] = field(default_factory=dict)  # outside learners (kind "external")
    reference: str = "sac_pp"  # the policy whose probability of improvement over each other one is reported
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    # The order the runs are dispatched in: "learner" (each learner's seeds in turn) or "seed"
    # (every learner's seed s before any learner's next seed, so a study that stops part-way holds
    # every learner). Which runs, and their numbers, do not depend on it.
    run_order: str = "learner"
    total_frames: int = MISSING  # environment steps per run (set by the profile): the frame cap
    frame_caps: dict[str, int] = field(
        default_factory=dict
    )  # a learner's own frame cap, by variant (else total_frames)
    observation: str = "paper"  # env.observation of every run: the paper's state, or rich (the Markov one)
    # train.plateau_window / plateau_tolerance of every run: stop once the held-out evaluation reward,
    # taken every train.eval_every_frames, has flattened (uavbls.report.stats.plateau_reached); null: train
    # to the frame cap. Both count frames, never seconds, so a result does not depend on the machine.
    plateau_window: int | None = None
    plateau_tolerance: float = 10.0
    curve_key: str = "eval/episode_reward"  # panel (a)'s metric: a key of the runs' held-out evaluations
    curve_axis: str = "frames"  # panel (a)'s x axis: environment frames, or train_s (seconds of training)
    train_overrides: list[str] = field(default_factory=list)  # given to every run (e.g. a smaller env)
    algo_overrides: dict[str, list[str]] = field(default_factory=dict)  # extra overrides per algo=<name>
    logger: str = "wandb"  # logger of the training runs (wandb runs offline unless logger.mode=online)
    threads: int = 1  # torch threads per run
    # Hydra launcher that runs the training jobs (uavbls.study.jobs): joblib (local lanes), submitit_local
    # (a local pool), slurm_cluster or submitit_slurm (a SLURM cluster), basic (one at a time).
    launcher: str = "joblib"
    launcher_overrides: list[str] = field(default_factory=list)  # e.g. [hydra.launcher.partition=cpu]
    # joblib lanes; None = CPU cores // threads (2 on the project's 2-core machine). Each run is
    # seeded on its own and budgeted in frames, so the results do not depend on it.
    jobs: int | None = None
    device: str = "cpu"  # device of training and evaluation ("auto" picks CUDA when present)
    eval_episodes: int = 16  # held-out episodes per policy (one batch)
    eval_seed: int = 20_250_702  # their episode seed, shared by every policy; differs from training seeds
    checkpoint: str = "latest"  # evaluated checkpoint: the end of training, not selected on eval seeds
    curve_points: int = 50  # points of the common step grid of the learning curves
    confidence: float = 0.95
    n_boot: int = 2000  # bootstrap replicates
    stats_seed: int = 0

    def __post_init__(self) -> None:
        if self.jobs is not None and self.jobs < 1:
            raise ValueError(
                f"jobs={self.jobs!r} is invalid: must be an integer >= 1, or null for CPU cores // threads"
            )
        if self.observation not in ("paper", "rich"):
            raise ValueError(f"observation={self.observation!r} is invalid: must be 'paper' or 'rich'")
        if not self.curve_key.startswith("eval/"):
            raise ValueError(f"curve_key={self.curve_key!r} is invalid: the store keeps the eval/ curves only")
        if self.run_order not in ("learner", "seed"):
            raise ValueError(f"run_order={self.run_order!r} is invalid: must be 'learner' or 'seed'")
        if self.curve_axis not in ("frames", "train_s"):
            raise ValueError(f"curve_axis={self.curve_axis!r} is invalid: must be 'frames' or 'train_s'")
        if self.launcher not in LAUNCHERS:
            raise ValueError(f"launcher={self.launcher!r} is invalid: must be one of {', '.join(LAUNCHERS)}")
        unknown = set(self.frame_caps) - set(self.variants)
        if self.variants and unknown:
            raise ValueError(f"frame_caps names {sorted(unknown)}, which are not variants ({sorted(self.variants)})")


ConfigStore.instance().store(name="fig2_schema", node=Fig2Config)


@dataclass
class Run:
    variant: str
    seed: int
    overrides: list[str]

    @property
    def name(self) -> str:
        return f"{self.variant}_s{self.seed}"


# ---------------------------------------------------------------------------- 1. train (through the store)
def plan_runs(cfg: Fig2Config) -> list[Run]:
    runs = []
    for variant_id in cfg.algorithms:
        if variant_id not in cfg.variants:
            raise ValueError(f"algorithms contains {variant_id!r}, which is not in variants ({sorted(cfg.variants)})")
        overrides = list(cfg.variants[variant_id].overrides)
        algo = next((o.split("=", 1)[1] for o in overrides if o.startswith("algo=")), "sac_pp")
        frames = cfg.frame_caps.get(variant_id, cfg.total_frames)
        for seed in cfg.seeds:
            run = Run(variant_id, seed, [])
            run.overrides = [
                *overrides,
                *cfg.algo_overrides.get(algo, []),
                *cfg.train_overrides,
                f"env.observation={cfg.observation}",
                *(
                    [f"train.plateau_window={cfg.plateau_window}", f"train.plateau_tolerance={cfg.plateau_tolerance}"]
                    if cfg.plateau_window is not None
                    else []
                ),
                f"seed={seed}",
                f"train.total_frames={frames}",
                f"logger={cfg.logger}",
                f"logger.group={cfg.name}",
                f"run_name={run.name}",
                f"threads={cfg.threads}",
                f"device={cfg.device}",
                "train.progress=false",
            ]
            runs.append(run)
    if cfg.run_order == "seed":
        runs.sort(key=lambda run: cfg.seeds.index(run.seed))  # stable: learners keep their order
    return runs


def study_plan(cfg: Fig2Config, runs: list[Run], out_dir: Path, store: Path) -> dict[str, Any]:
    """The plan every ``uavbls.study.jobs`` job reads: its run's overrides, the held-out episodes, the store."""
    golden = read_golden()["learners"]
    missing = {run.variant for run in runs} - set(golden)
    if missing:
        raise ValueError(
            f"variants {sorted(missing)} have no golden fingerprint in {GOLDEN_FILE}: add them "
            "(their overrides) and run python -m uavbls.golden --write"
        )
    return {
        "study": cfg.name,
        "store": str(store),
        "work_dir": str(out_dir),
        "threads": cfg.threads,
        "commit": git_commit(REPO),
        "eval": {"episodes": cfg.eval_episodes, "seed": cfg.eval_seed, "checkpoint": cfg.checkpoint},
        "golden": {run.variant: golden[run.variant]["fingerprint"] for run in runs},
        "runs": {run.name: {"variant": run.variant, "seed": run.seed, "overrides": run.overrides} for run in runs},
    }


def train_all(cfg: Fig2Config, runs: list[Run], out_dir: Path, store: Path) -> None:
    """Every run trained or reused by its own job, dispatched by the configured Hydra launcher."""
    plan_path = write_plan(out_dir / "plan.json", study_plan(cfg, runs, out_dir, store))
    jobs = cfg.jobs or max(1, (os.cpu_count() or 1) // cfg.threads)
    log.info("dispatching %d runs through hydra/launcher=%s (%d lanes for joblib)", len(runs), cfg.launcher, jobs)
    dispatch(
        plan_path,
        [run.name for run in runs],
        launcher=cfg.launcher,
        jobs=jobs,
        launcher_overrides=cfg.launcher_overrides,
        log_path=out_dir / "logs" / "dispatch.log",
    )


def current_records(runs: list[Run], store: Path) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """The store's current record of each planned run, and why each other run has none: missing,
    trained with another config, or retired by its learner's golden run."""
    golden = read_golden()["learners"]
    records = read_study(store)
    current, pending = {}, {}
    for run in runs:
        record = records.get(run.name)
        key = run_key(compose_train_config(run.overrides))
        reason = stale_reason(record, key=key, golden=golden[run.variant]["fingerprint"])
        if reason is None:
            current[run.name] = record
        else:
            pending[run.name] = reason
    return current, pending


# ---------------------------------------------------------------------------- 2. baselines (through the store)
def study_env(cfg: Fig2Config, records: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The env config every run trains on, from the config of the first planned run; every
    record's env is checked to be it, so every policy meets the same episodes."""
    env = OmegaConf.to_container(compose_train_config(plan_runs(cfg)[0].overrides).env, resolve=True)
    assert isinstance(env, dict)
    for name, record in records.items():
        if record["config"]["env"] != env:
            raise RuntimeError(f"run {name} was trained on another env than the study's; every policy must share one")
    return env


@functools.cache  # a function of the code alone: every store block a render reads shares it
def baseline_fingerprint() -> str:
    """The numbers of a short Tour and Greedy on a tiny env, on the golden runs' pinned CPU kernels
    (scalar kernels move them): a change to the env or the baselines moves it."""
    return pinned_call("experiments.paper_fig2:baseline_fingerprint_here")


def baseline_fingerprint_here() -> str:
    """``baseline_fingerprint`` in this process."""
    from uavbls.envs.config import AreaConfig, EnvConfig

    env = UavBlsEnv(EnvConfig(n_sensors=4, horizon_slots=20, area=AreaConfig()), batch_size=2, seed=0)
    small_planner = {"horizon": 3, "samples": 4, "iterations": 1, "elites": 2}
    scores = {name: evaluate(env, make_baseline(name, env), seed=1)[1] for name in ("tour", "greedy", "sweep")}
    scores["mpc"] = evaluate(env, make_baseline("mpc", env, **small_planner), seed=1)[1]
    # The paper's density over more slots: float32 rounding of the geometry (e.g. the cover
    # power's slant distance) shows in a few of its episodes, where the tiny env may not reach.
    dense = UavBlsEnv(EnvConfig(n_sensors=20, horizon_slots=60, area=AreaConfig()), batch_size=8, seed=0)
    scores["dense"] = {name: evaluate(dense, make_baseline(name, dense), seed=1)[1] for name in ("greedy", "tour")}
    return digest(scores)


def checkable_baseline_fingerprint() -> str | None:
    """``baseline_fingerprint``, or None on a CPU that cannot take it (logged): a report then reads
    the stored baseline records unchecked, while evaluating a baseline needs the fingerprint."""
    try:
        return baseline_fingerprint()
    except GoldenKernelsUnavailable as reason:
        log.warning("%s; the stored baseline records are read unchecked", reason)
        return None


def baseline_settings(env: UavBlsEnv, name: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    policy = make_baseline(name, env, **kwargs)
    settings = getattr(policy, "settings", None)
    return dataclasses.asdict(settings) if settings is not None else {}


def baseline_records(cfg: Fig2Config, env_config: dict[str, Any], store: Path, *, train: bool) -> dict[str, Any]:
    """Each baseline's record (per seed for a seeded one) on the study's held-out episodes."""
    typed = typed_env(env_config)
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
            record = read_record(path)
            if stale_reason(record, key=key, golden=fingerprint) is not None:
                if not train:
                    raise RuntimeError(f"the store has no current record {path}: evaluate it (report_only=false)")
                summary, per_episode, trajectory = evaluate(
                    env, make_baseline(spec.name, env, **kwargs), seed=cfg.eval_seed
                )
                record = {
                    "study": cfg.name,
                    "run": name,
                    "variant": baseline_id,
                    "seed": seed,
                    "key": key,
                    "golden": fingerprint,
                    "commit": git_commit(REPO),
                    "held_out": {
                        "eval_seed": cfg.eval_seed,
                        "episodes": cfg.eval_episodes,
                        "metrics": summary,
                        "per_episode": per_episode,
                        "trajectory": trajectory,
                    },
                }
                write_record(path, record)
                log.info("evaluated baseline %s: episode reward %.2f", name, summary["eval/episode_reward"])
            assert record is not None
            results[baseline_id].append(record)
    return results


# ---------------------------------------------------------------------------- 3. statistics
@dataclass
class Policy:
    """Everything measured about one policy: a (runs, episodes) score matrix per metric."""

    id: str
    label: str
    kind: str  # "learning" | "external" (an outside learner, ExternalConfig) | "baseline"
    scores: dict[str, np.ndarray]
    trajectory: dict[str, Any]
    seeds: list[int | None]
    curves: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (x, curve_key) per run
    runs: list[dict[str, Any]] = field(default_factory=list)  # per run: what ended it and its evaluation curve


def run_curve(record: dict[str, Any], key: str, axis: str) -> tuple[np.ndarray, np.ndarray]:
    """(x, metric) of one run's evaluation curve (``eval/...``) from its record, x in frames or in
    seconds of training; ``train/...`` keys are not in records, so they fall back to the evaluation."""
    curve = record["curve"]
    values = curve.get(key, curve["eval/episode_reward"])
    return np.asarray(curve[axis], dtype=float), np.asarray(values, dtype=float)


def external_records(cfg: Fig2Config, store: Path) -> dict[str, list[dict[str, Any]]]:
    """The store's current records of each outside learner for this study, by seed; a record made
    under other rules or before a code change is left out, with a warning."""
    import importlib

    found: dict[str, list[dict[str, Any]]] = {}
    for external_id, spec in cfg.external.items():
        current = importlib.import_module(spec.module).current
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


def collect(
    cfg: Fig2Config,
    records: dict[str, dict[str, Any]],
    baselines: dict[str, list[dict]],
    external: dict[str, list[dict[str, Any]]] | None = None,
) -> list[Policy]:
    """Every policy of the study: the learners' runs, the outside learners' and the baselines'."""
    policies = []
    trained = [
        (
            variant_id,
            cfg.variants[variant_id].label,
            "learning",
            [records[name] for seed in cfg.seeds if (name := f"{variant_id}_s{seed}") in records],
        )
        for variant_id in cfg.algorithms
    ] + [
        (external_id, cfg.external[external_id].label, "external", mine)
        for external_id, mine in (external or {}).items()
    ]
    for variant_id, label, kind, mine in trained:
        if not mine:
            continue
        policies.append(
            Policy(
                variant_id,
                label,
                kind,
                score_matrices([r["held_out"] for r in mine]),
                mine[0]["held_out"]["trajectory"],
                [r["seed"] for r in mine],
                [c for c in (run_curve(r, cfg.curve_key, cfg.curve_axis) for r in mine) if len(c[0])],
                [
                    {
                        "seed": r["seed"],
                        "stopped": r["stopped"],
                        "frames": r["frames"],
                        "updates": r["updates"],
                        "train_s": r["train_s"],
                        "curve_frames": r["curve"]["frames"],
                        "eval_reward": r["curve"]["eval/episode_reward"],
                        "train_s_curve": r["curve"]["train_s"],
                        "levels": {
                            label: ref["eval/episode_reward"] for label, ref in r.get("curve_references", {}).items()
                        },
                        "commit": r["commit"],
                    }
                    for r in mine
                ],
            )
        )
    for baseline_id, results in baselines.items():
        spec = cfg.baselines[baseline_id]
        policies.append(
            Policy(
                baseline_id,
                spec.label,
                "baseline",
                score_matrices([r["held_out"] for r in results]),
                results[0]["held_out"]["trajectory"],
                [r["seed"] for r in results],
            )
        )
    return policies


def score_matrices(results: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    scores = {key: np.array([r["per_episode"][key] for r in results], dtype=float) for key in (OBJECTIVE, *PANELS)}
    generated = np.array([r["per_episode"]["generated_bits"] for r in results], dtype=float)
    scores[COLLECTED_SHARE] = scores["data_bits"] / np.maximum(generated, 1.0)
    return scores


def bootstrap_stream(cfg: Fig2Config, *names: str) -> np.random.Generator:
    """The bootstrap's random stream for one statistic of one policy, named rather than drawn in turn
    from one shared stream: a policy's intervals then move only when its own records do, never
    because another run landed or a study gained a policy."""
    return np.random.default_rng([cfg.stats_seed, *(zlib.crc32(name.encode()) for name in names)])


def learning_curves(policies: list[Policy], cfg: Fig2Config, grid: list[float] | None = None) -> dict[str, Any]:
    """Each run's held-out ``cfg.curve_key`` interpolated on one grid of ``cfg.curve_axis``; mean
    and bootstrap interval across seeds at each grid point. The grid reaches the longest run, and a
    run that stopped earlier keeps its last value (its policy no longer changes, and its
    evaluations use the same episodes)."""
    learned = [p for p in policies if p.curves]
    if not learned or grid == []:
        return {"steps": [], "axis": cfg.curve_axis, "key": cfg.curve_key, "policies": {}}
    if grid is None:  # given: another set of policies' grid, e.g. the learners' for the outside ones
        low = max(steps[0] for p in learned for steps, _ in p.curves)
        high = max(steps[-1] for p in learned for steps, _ in p.curves)
        grid = (np.linspace(low, high, cfg.curve_points) if high > low else np.array([high])).tolist()
    out: dict[str, Any] = {"steps": list(grid), "axis": cfg.curve_axis, "key": cfg.curve_key, "policies": {}}
    for policy in learned:
        values = np.stack([np.interp(grid, steps, rewards) for steps, rewards in policy.curves])
        mean, lo, hi = bootstrap_ci(
            values, confidence=cfg.confidence, n_boot=cfg.n_boot, rng=bootstrap_stream(cfg, "curve", policy.id)
        )
        out["policies"][policy.id] = {
            "mean": np.atleast_1d(mean).tolist(),
            "low": np.atleast_1d(lo).tolist(),
            "high": np.atleast_1d(hi).tolist(),
            "runs": len(values),
        }
    return out


def as_dict(interval: Interval) -> dict[str, float]:
    return {"estimate": float(interval.estimate), "low": float(interval.low), "high": float(interval.high)}


def statistics(policies: list[Policy], cfg: Fig2Config) -> dict[str, Any]:
    """Means, IQMs and each policy's probability of being beaten by ``cfg.reference``, each
    interval drawn from a stream of its own (``bootstrap_stream``)."""
    means = {
        p.id: {
            key: as_dict(
                hierarchical_bootstrap_ci(
                    p.scores[key],
                    confidence=cfg.confidence,
                    n_boot=cfg.n_boot,
                    rng=bootstrap_stream(cfg, "mean", p.id, key),
                )
            )
            for key in METRICS
        }
        for p in policies
    }
    iqms = {
        p.id: as_dict(
            stratified_bootstrap_ci(
                p.scores[OBJECTIVE],
                stat=iqm,
                confidence=cfg.confidence,
                n_boot=cfg.n_boot,
                rng=bootstrap_stream(cfg, "iqm", p.id),
            )
        )
        for p in policies
    }
    reference = next((p for p in policies if p.id == cfg.reference), None)
    improvement = {}
    if reference is not None:
        for p in policies:
            if p.id != cfg.reference:
                interval = stratified_bootstrap_ci(
                    reference.scores[OBJECTIVE],
                    p.scores[OBJECTIVE],
                    stat=probability_of_improvement,
                    confidence=cfg.confidence,
                    n_boot=cfg.n_boot,
                    rng=bootstrap_stream(cfg, "improvement", reference.id, p.id),
                )
                improvement[p.id] = as_dict(interval)
    return {"means": means, "iqm": iqms, "probability_of_improvement": improvement}


# ---------------------------------------------------------------------------- 4. outputs
def plot_figures(
    policies: list[Policy],
    curves: dict[str, Any],
    stats: dict[str, Any],
    cfg: Fig2Config,
    out_dir: Path,
    pending: int = 0,
) -> list[Path]:
    """Fig. 2 and its panels, the aggregates and the plateaus; ``pending``: the study's runs not in
    the store yet, which a figure drawn part-way says in its title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    learned = [p for p in policies if p.kind != "baseline"]  # the learners, the outside ones too
    fixed = [p for p in policies if p.kind == "baseline"]
    palette = [plt.cm.tab10(i) for i in range(10) if i != 7]  # tab10's 8th is grey: the baselines' colour
    colors = {p.id: palette[i % len(palette)] for i, p in enumerate(learned)}
    colors.update({p.id: plt.cm.Greys(0.3 + 0.55 * j / max(1, len(fixed) - 1)) for j, p in enumerate(fixed)})
    labels = {p.id: p.label for p in policies}

    def curve_panel(ax):
        steps = np.asarray(curves["steps"])
        for policy_id, c in curves["policies"].items():
            ax.plot(
                steps,
                c["mean"],
                color=colors[policy_id],
                label=labels[policy_id],
                marker="." if len(steps) < 3 else None,
            )
            ax.fill_between(steps, c["low"], c["high"], color=colors[policy_id], alpha=0.2)
        ax.set_xlabel("environment steps" if cfg.curve_axis == "frames" else "seconds of training (one CPU thread)")
        held_out = cfg.curve_key.startswith("eval/")
        ax.set_ylabel("held-out episode reward" if held_out else "training episode reward")
        ax.set_title(f"(a) cumulative reward (mean, {cfg.confidence:.0%} bootstrap CI over seeds)", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)

    def bar_panel(ax, key):
        est = [stats["means"][p.id][key]["estimate"] for p in policies]
        err = np.array(
            [
                [e - stats["means"][p.id][key]["low"], stats["means"][p.id][key]["high"] - e]
                for p, e in zip(policies, est)
            ]
        ).T
        edges = ["k" if p.kind == "baseline" else "none" for p in policies]
        ax.bar(range(len(policies)), est, yerr=err, color=[colors[p.id] for p in policies], edgecolor=edges, capsize=3)
        ax.set_xticks(range(len(policies)), [p.label for p in policies], rotation=60, ha="right", fontsize=7)
        ax.set_title(PANELS[key][0], fontsize=9)
        ax.grid(alpha=0.3, axis="y")

    written = []
    fig = plt.figure(figsize=(18, 4.8))
    grid = fig.add_gridspec(1, 4, width_ratios=[1.9, 1, 1, 1])
    curve_panel(fig.add_subplot(grid[0]))
    for i, key in enumerate(PANELS):
        bar_panel(fig.add_subplot(grid[i + 1]), key)
    learning_runs = sum(len(p.runs) for p in policies if p.kind == "learning")
    part_way = f" ({learning_runs} of {learning_runs + pending} runs in the store)" if pending else ""
    fig.suptitle(
        f"{cfg.name}: {budget(cfg)} × {len(cfg.seeds)} seeds{part_way}; bars: {cfg.eval_episodes} held-out episodes (seed {cfg.eval_seed}), "
        f"mean with {cfg.confidence:.0%} bootstrap CI over runs and episodes; grey = non-learning",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(out_dir / "fig2.png", dpi=130)
    plt.close(fig)
    written.append(out_dir / "fig2.png")
    for panel, panel_key in zip("abcd", [None, *PANELS]):
        fig, ax = plt.subplots(figsize=(7, 4.5) if panel_key is None else (5, 4.5))
        if panel_key is None:
            curve_panel(ax)
        else:
            bar_panel(ax, panel_key)
        fig.tight_layout()
        fig.savefig(out_dir / f"fig2{panel}.png", dpi=130)
        plt.close(fig)
        written.append(out_dir / f"fig2{panel}.png")

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 0.45 * len(policies) + 1.6))
    for ax, values, title in (
        (left, stats["iqm"], f"IQM of the eval episode reward ({cfg.confidence:.0%} stratified bootstrap CI)"),
        (right, stats["probability_of_improvement"], f"P({labels.get(cfg.reference, cfg.reference)} > policy)"),
    ):
        ids = [p.id for p in policies if p.id in values]
        est = np.array([values[i]["estimate"] for i in ids])
        err = np.array(
            [[values[i]["estimate"] - values[i]["low"], values[i]["high"] - values[i]["estimate"]] for i in ids]
        ).T
        for row, policy_id in enumerate(ids):  # rliable style: the estimate and its interval
            ax.errorbar(
                est[row],
                row,
                xerr=err[:, row : row + 1],
                fmt="o",
                color=colors[policy_id],
                ecolor=colors[policy_id],
                elinewidth=6,
                capsize=0,
                markeredgecolor="k",
            )
        ax.set_yticks(range(len(ids)), [labels[i] for i in ids], fontsize=8)
        ax.invert_yaxis()
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3, axis="x")
    right.axvline(0.5, color="k", ls="--", lw=0.8)
    right.set_xlim(-0.02, 1.02)
    fig.tight_layout()
    fig.savefig(out_dir / "aggregates.png", dpi=130)
    plt.close(fig)
    written.append(out_dir / "aggregates.png")

    if cfg.plateau_window is not None:
        written.append(
            plot_plateaus([p for p in learned if p.kind == "learning"], colors, cfg, out_dir / "plateaus.png")
        )
    trajectories = out_dir / "trajectories"
    trajectories.mkdir(exist_ok=True)
    for p in policies:
        seed = f", seed {p.seeds[0]}" if p.kind != "baseline" else ""
        written.append(
            plot_trajectory(
                p.trajectory,
                trajectories / f"{p.id}.png",
                title=f"{p.label}{seed}: held-out episode 0 (seed {cfg.eval_seed})",
            )
        )
    return written


def budget(cfg: Fig2Config) -> str:
    """Each run's training budget, in words."""
    caps = {cfg.frame_caps.get(v, cfg.total_frames) for v in cfg.algorithms}
    cap = f"{caps.pop()} frames" if len(caps) == 1 else "a frame cap per learner"
    if cfg.plateau_window is None:
        return cap
    return f"until a plateau (window {cfg.plateau_window}, tolerance {cfg.plateau_tolerance:g}) or {cap}"


def plot_plateaus(learned: list[Policy], colors: dict[str, Any], cfg: Fig2Config, path: Path) -> Path:
    """Every run's evaluation curve, one panel per learning policy, its last two plateau windows
    marked: the evidence that a run flattened (or that its budget ran out first)."""
    import matplotlib.pyplot as plt

    columns = min(4, len(learned))
    rows = -(-len(learned) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.2 * rows), squeeze=False)
    window = cfg.plateau_window or 1
    for ax, policy in zip(axes.flat, learned):
        for i, run in enumerate(policy.runs):
            x, y = np.asarray(run["curve_frames"]), np.asarray(run["eval_reward"])
            marker = "o" if run["stopped"] == "plateau" else "x"
            shade = 0.35 + 0.65 * i / max(1, len(policy.runs) - 1)
            ax.plot(x, y, color=colors[policy.id], alpha=shade, lw=1, label=f"s{run['seed']}: {run['stopped']}")
            if len(y) >= 2 * window:
                ax.plot(x[-window:], y[-window:], marker, color=colors[policy.id], alpha=shade, ms=4)
                ax.plot(x[-2 * window : -window], y[-2 * window : -window], ".", color="k", ms=3)
        reached = sum(run["stopped"] == "plateau" for run in policy.runs)
        ax.set_title(f"{policy.label}: plateau on {reached}/{len(policy.runs)} runs", fontsize=9)
        ax.set_xlabel("environment frames", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(learned) :]:
        ax.axis("off")
    fig.suptitle(
        f"{cfg.name}: held-out evaluation reward of every run; plateau = the mean of the last {window} evaluations "
        f"(coloured) exceeds the mean of the {window} before (black) by < {cfg.plateau_tolerance:g}, and their "
        f"standard deviation is < {cfg.plateau_tolerance:g}",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plateau_summary(policy: Policy) -> dict[str, Any]:
    return {
        "runs_at_plateau": sum(run["stopped"] == "plateau" for run in policy.runs),
        "runs": len(policy.runs),
        "stopped": [run["stopped"] for run in policy.runs],
        "train_s": [run["train_s"] for run in policy.runs],
        "updates": [run["updates"] for run in policy.runs],
        "frames": [run["frames"] for run in policy.runs],
        "commits": [run["commit"] for run in policy.runs],
        "eval_curves": [{"frames": run["curve_frames"], "eval_reward": run["eval_reward"]} for run in policy.runs],
    }


def write_tables(result: dict[str, Any], cfg: Fig2Config, out_dir: Path) -> None:
    policies, curves, stats = result["policies"], result["curves"], result["stats"]
    rows = []
    for policy_id, c in curves["policies"].items():
        for step, mean, lo, hi in zip(curves["steps"], c["mean"], c["low"], c["high"]):
            rows.append(["fig2a", policy_id, cfg.curve_key, step, mean, lo, hi, c["runs"], ""])
    for p in policies:
        runs, episodes = p.scores[OBJECTIVE].shape
        for figure, key in (
            ("fig2b", "data_bits"),
            ("fig2c", "energy_J"),
            ("fig2d", "fairness"),
            ("table", OBJECTIVE),
            ("table", COLLECTED_SHARE),
        ):
            m = stats["means"][p.id][key]
            rows.append([figure, p.id, f"eval/{key}", "", m["estimate"], m["low"], m["high"], runs, episodes])
        m = stats["iqm"][p.id]
        rows.append(
            ["aggregates", p.id, f"iqm/eval/{OBJECTIVE}", "", m["estimate"], m["low"], m["high"], runs, episodes]
        )
        if p.id in stats["probability_of_improvement"]:
            m = stats["probability_of_improvement"][p.id]
            metric = f"probability_of_improvement/{cfg.reference}>policy"
            rows.append(["aggregates", p.id, metric, "", m["estimate"], m["low"], m["high"], runs, episodes])
    with open(out_dir / "results.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["figure", "policy", "metric", "step", "estimate", "ci_low", "ci_high", "runs", "episodes"])
        writer.writerows(rows)

    summary = {
        "config": OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True),
        "policies": {
            p.id: {
                "label": p.label,
                "kind": p.kind,
                "seeds": p.seeds,
                "per_run_mean": {key: p.scores[key].mean(axis=1).tolist() for key in p.scores},
                "per_episode": {key: p.scores[key].tolist() for key in p.scores},
                **({"training": plateau_summary(p)} if p.kind != "baseline" else {}),
            }
            for p in policies
        },
        "learning_curves": curves,
        **stats,
        "convergence": result["convergence"],
        "claims": result["claims"],
        "pending": result["pending"],
        "overrides": result["overrides"],
        "reward_bound": result["reward_bound"],
    }
    (out_dir / "results.json").write_text(json.dumps(summary, indent=1))
    lines = [
        f"# {cfg.name}: Fig. 2 of the paper, regenerated",
        "",
        *study_tables(result, cfg),
        "![Fig. 2](fig2.png)",
        "",
        "![aggregates](aggregates.png)",
        "",
        *(["![plateaus](plateaus.png)", ""] if cfg.plateau_window is not None else []),
        "Trajectories (held-out episode 0): " + ", ".join(f"[{p.label}](trajectories/{p.id}.png)" for p in policies),
        "",
    ]
    (out_dir / "results.md").write_text("\n".join(lines))


def pending_summary(pending: dict[str, str]) -> str:
    """The runs without a current record, grouped by why (``sac_s0, sac_s1 (no record); ...``)."""
    by_reason: dict[str, list[str]] = {}
    for name, reason in sorted(pending.items()):
        by_reason.setdefault(reason.split(" (")[0], []).append(f"`{name}`")
    return "; ".join(f"{', '.join(names)} ({reason})" for reason, names in by_reason.items())


def cell(m: dict[str, float], scale: float = 1.0, digits: int = 2) -> str:
    return f"{m['estimate'] * scale:.{digits}f} [{m['low'] * scale:.{digits}f}, {m['high'] * scale:.{digits}f}]"


def study_tables(result: dict[str, Any], cfg: Fig2Config) -> list[str]:
    """The study's tables in Markdown, from its analysis alone: what results.md and the
    generated blocks of docs/results.md show."""
    policies, stats = result["policies"], result["stats"]
    reference = next((p.label for p in policies if p.id == cfg.reference), cfg.reference)
    planned = len(cfg.algorithms) * len(cfg.seeds)
    finished = sum(len(p.runs) for p in policies if p.kind == "learning")
    lines = [
        f"Regenerate with `python -m experiments.paper_fig2 {result['overrides']}` (add `report_only=true` to "
        "redraw from the store alone). "
        f"Learning policies: {budget(cfg)} × seeds {list(cfg.seeds)}, checkpoint `{cfg.checkpoint}`. "
        f"Every policy is evaluated on the same {cfg.eval_episodes} held-out episodes (episode seed {cfg.eval_seed}). "
        f"**{finished} of {planned} runs are in the store**"
        + (f"; not yet: {pending_summary(result['pending'])}" if result["pending"] else "")
        + ".",
        "",
        f"Cells: estimate [{cfg.confidence:.0%} percentile bootstrap interval]. Means per episode resample runs and "
        "then episodes within runs; the IQM and the probability of improvement use rliable's stratified bootstrap "
        "(runs resampled within each held-out episode). A deterministic baseline is one run, so its IQM interval is "
        "a point. *Of planner*: the episode reward as a share of the MPC planner's on the same episodes. "
        "*Collected*: the share of the data the sensors generated that reached the UAV.",
        "",
        f"| policy | kind | runs | episode reward | of planner | {' | '.join(PANELS[k][1] for k in PANELS)} | "
        f"collected | IQM reward | P({reference} > policy) |",
        "|---|---|---|---|---|" + "---|" * len(PANELS) + "---|---|---|",
    ]
    planner = stats["means"].get(PLANNER, {}).get(OBJECTIVE, {}).get("estimate")
    for p in policies:
        m = stats["means"][p.id]
        poi = stats["probability_of_improvement"].get(p.id)
        share = f"{100 * m[OBJECTIVE]['estimate'] / planner:.0f} %" if planner else "—"
        lines.append(
            f"| {p.label} | {p.kind} | {p.scores[OBJECTIVE].shape[0]} | {cell(m[OBJECTIVE])} | {share} | "
            + " | ".join(cell(m[k], PANELS[k][2]) for k in PANELS)
            + f" | {cell(m[COLLECTED_SHARE], 100, 1)} % | {cell(stats['iqm'][p.id])} | {cell(poi) if poi else '—'} |"
        )
    best = max(policies, key=lambda p: stats["means"][p.id][OBJECTIVE]["estimate"])
    best_reward = stats["means"][best.id][OBJECTIVE]["estimate"]
    return [
        *lines,
        "",
        f"The analytic upper bound of the episode reward on these episodes (all generated data collected, "
        f"fairness 1 in every slot, the least power; docs/model.md §3.4) is {result['reward_bound']:.1f}; the best "
        f"policy here, {best.label}, reaches {100 * best_reward / result['reward_bound']:.0f} % of it.",
        "",
        *training_table(policies, cfg),
        *convergence_table(result["convergence"], policies),
        "The paper's claims about Fig. 2, each checked on the metric the paper states it for:",
        "",
        *claims_table(result["claims"]),
    ]


# ---------------------------------------------------------------------------- convergence speed and stability
LEVELS = {"greedy_full": "Greedy (P_max)", "tour": "Tour"}  # reference levels, on each run's own evaluation episodes


def first_reach(frames: list[float], values: list[float], level: float) -> int | None:
    """The index of the first evaluation at or above ``level`` (None: never reached)."""
    return next((i for i, v in enumerate(values) if v >= level), None)


def convergence(policies: list[Policy], cfg: Fig2Config) -> dict[str, Any]:
    """Per learning policy: frames (and seconds, for information) until its held-out evaluation
    first reaches each reference level, the area under its evaluation curve over the frames every
    off-policy run covers, and its spread across seeds (stability)."""
    learned = [p for p in policies if p.kind == "learning"]
    off_policy = [run["curve_frames"][-1] for p in learned if p.id != "ppo" for run in p.runs if run["curve_frames"]]
    horizon = float(min(off_policy)) if off_policy else None
    out: dict[str, Any] = {"auc_frames": horizon, "policies": {}}
    for p in learned:
        entry: dict[str, Any] = {"runs": len(p.runs)}
        for level in LEVELS:
            frames, seconds = [], []
            for run in p.runs:
                i = first_reach(run["curve_frames"], run["eval_reward"], run["levels"].get(level, float("inf")))
                frames.append(None if i is None else run["curve_frames"][i])
                seconds.append(None if i is None else run["train_s_curve"][i])
            entry[f"frames_to_{level}"] = frames
            entry[f"seconds_to_{level}"] = seconds
        if horizon is not None:
            grid = np.linspace(0.0, horizon, 101)[1:]
            entry["auc"] = [float(np.mean(np.interp(grid, run["curve_frames"], run["eval_reward"]))) for run in p.runs]
        per_run = p.scores[OBJECTIVE].mean(axis=1)
        entry["seed_std"] = float(per_run.std(ddof=1)) if len(per_run) > 1 else None
        entry["seed_range"] = [float(per_run.min()), float(per_run.max())]
        out["policies"][p.id] = entry
    return out


def median_reach(values: list[float | None]) -> float:
    """The median over runs, a run that never reached the level counting as infinitely late."""
    return float(np.median([np.inf if v is None else v for v in values]))


def convergence_table(speed: dict[str, Any], policies: list[Policy]) -> list[str]:
    labels = {p.id: p.label for p in policies}
    horizon = speed["auc_frames"]
    lines = [
        "Convergence speed and stability. *Frames to a level*: the median over runs of the frames until the run's "
        "held-out evaluation first reached that reference policy's score on the same evaluation episodes (∞: not "
        "reached by half the runs; in brackets, runs that reached it). *AUC*: the mean evaluation reward over the "
        + (f"first {horizon:.0f} frames (what every off-policy run covers)" if horizon else "frames")
        + ", mean over runs. *Seed spread*: the standard deviation across runs of their held-out mean reward.",
        "",
        "| policy | runs | " + " | ".join(f"frames to {name}" for name in LEVELS.values()) + " | AUC | seed spread |",
        "|---|---|" + "---|" * len(LEVELS) + "---|---|",
    ]
    for pid, entry in speed["policies"].items():
        cells = []
        for level in LEVELS:
            reached = sum(v is not None for v in entry[f"frames_to_{level}"])
            median = median_reach(entry[f"frames_to_{level}"])
            cells.append(f"{'∞' if not np.isfinite(median) else f'{median:.0f}'} ({reached}/{entry['runs']})")
        auc = f"{np.mean(entry['auc']):+.1f}" if entry.get("auc") else "—"
        spread = f"{entry['seed_std']:.1f}" if entry["seed_std"] is not None else "—"
        lines.append(f"| {labels[pid]} | {entry['runs']} | " + " | ".join(cells) + f" | {auc} | {spread} |")
    return [*lines, ""]


# The paper's claims about Fig. 2 (section IV and its abstract), each checked on the metric the paper
# states it for; a claim whose policies are not in the store yet is reported as not checked.
ENERGY_COMPARABLE = 0.05  # "comparable energy": within 5 % of each other's mean


def paper_claims(policies: list[Policy], stats: dict[str, Any], speed: dict[str, Any]) -> list[dict[str, Any]]:
    """Each claim of the paper about Fig. 2: what was measured here and whether it holds."""
    learned = {p.id: p for p in policies if p.kind == "learning"}
    fixed = {p.id: p for p in policies if p.kind == "baseline"}
    means = {pid: {k: stats["means"][pid][k]["estimate"] for k in METRICS} for pid in (*learned, *fixed)}

    def ranked(key: str, reverse: bool = True) -> list[str]:
        return sorted(learned, key=lambda pid: means[pid][key], reverse=reverse)

    def label(pid: str) -> str:
        return (learned | fixed)[pid].label

    claims: list[dict[str, Any]] = []

    def claim(text: str, metric: str, needs: set[str], check) -> None:
        if not needs <= set(learned):
            missing = sorted(needs - set(learned))
            claims.append(
                {"claim": text, "metric": metric, "holds": None, "measured": f"not checked: {missing} not in the store"}
            )
            return
        holds, measured = check()
        claims.append({"claim": text, "metric": metric, "holds": bool(holds), "measured": measured})

    def overlap(a: str, b: str, key: str) -> bool:
        """Whether the 95 % intervals of a's and b's means of ``key`` overlap."""
        (a_low, a_high), (b_low, b_high) = (
            (m.get("low", m["estimate"]), m.get("high", m["estimate"]))
            for m in (stats["means"][a][key], stats["means"][b][key])
        )
        return a_low <= b_high and b_low <= a_high

    def fmt(pid: str, key: str) -> str:
        value = means[pid][key]
        return (
            f"{label(pid)} {value * 1e-6:.1f} Mbit"
            if key == "data_bits"
            else (
                f"{label(pid)} {value / 1e3:.2f} kJ"
                if key == "energy_J"
                else f"{label(pid)} {value:.{1 if key == OBJECTIVE else 3}f}"
            )
        )

    for key, what, metric in (
        (OBJECTIVE, "episode reward", "eval/episode_reward"),
        ("data_bits", "data collected", "eval/data_bits"),
        ("fairness", "fairness", "eval/fairness"),
    ):

        def highest(key: str = key) -> tuple[bool, str]:
            order = ranked(key)
            text = ", ".join(fmt(pid, key) for pid in order)
            if len(order) > 1 and overlap(order[0], order[1], key):
                text += f" ({label(order[0])}'s and {label(order[1])}'s 95 % intervals overlap)"
            return order[0] == "sac_pp", text

        claim(
            f"SAC-PP has the highest {what} of the learning policies",
            metric,
            {"sac_pp", "sac", "tqc", "td3", "ppo"},
            highest,
        )

    def beats_baselines() -> tuple[bool, str]:
        best = max(fixed, key=lambda pid: means[pid][OBJECTIVE])
        return means["sac_pp"][OBJECTIVE] > means[best][
            OBJECTIVE
        ], f"{fmt('sac_pp', OBJECTIVE)} against the best non-learning {fmt(best, OBJECTIVE)}"

    claim(
        "(not a claim of the paper) SAC-PP scores above every non-learning policy here, the planner included",
        "eval/episode_reward",
        {"sac_pp"},
        beats_baselines,
    )

    def most_stable() -> tuple[bool, str]:
        spread = {pid: e["seed_std"] for pid, e in speed["policies"].items() if e["seed_std"] is not None}
        order = sorted(spread, key=spread.get)
        return bool(order) and order[0] == "sac_pp", "std of the held-out reward across seeds: " + ", ".join(
            f"{label(pid)} {spread[pid]:.1f}" for pid in order
        )

    claim(
        "SAC-PP is the most stable learner (smallest spread across seeds)",
        "seed std of eval/episode_reward",
        {"sac_pp", "sac", "tqc", "td3", "ppo"},
        most_stable,
    )

    def weakest(key: str) -> tuple[bool, str]:
        order = ranked(key, reverse=False)
        return set(order[:2]) == {"td3", "ppo"}, "lowest two: " + ", ".join(fmt(pid, key) for pid in order[:2])

    claim(
        "TD3 and PPO collect the least data (perform weakest)",
        "eval/data_bits",
        {"sac_pp", "sac", "tqc", "td3", "ppo"},
        lambda: weakest("data_bits"),
    )

    def comparable_energy() -> tuple[bool, str]:
        mine = means["sac_pp"]["energy_J"]
        gaps = {pid: means[pid]["energy_J"] / mine - 1 for pid in ("sac", "tqc")}
        return all(abs(g) <= ENERGY_COMPARABLE for g in gaps.values()), ", ".join(
            f"{label(pid)} {g:+.1%} against SAC-PP's {mine / 1e3:.2f} kJ" for pid, g in gaps.items()
        )

    claim(
        f"SAC-PP's energy is comparable to SAC's and TQC's (within {ENERGY_COMPARABLE:.0%})",
        "eval/energy_J",
        {"sac_pp", "sac", "tqc"},
        comparable_energy,
    )

    def ppo_least_energy() -> tuple[bool, str]:
        order = ranked("energy_J", reverse=False)
        trade = means["ppo"]["data_bits"] < means["sac_pp"]["data_bits"]
        return order[0] == "ppo" and trade, ", ".join(fmt(pid, "energy_J") for pid in order) + (
            f"; PPO's data {means['ppo']['data_bits'] * 1e-6:.1f} against SAC-PP's {means['sac_pp']['data_bits'] * 1e-6:.1f} Mbit"
        )

    claim(
        "PPO uses the least UAV energy but collects less data than SAC-PP",
        "eval/energy_J, eval/data_bits",
        {"sac_pp", "sac", "tqc", "td3", "ppo"},
        ppo_least_energy,
    )

    def sac_tqc_fair() -> tuple[bool, str]:
        low = max(means["td3"]["fairness"], means["ppo"]["fairness"])
        return min(means["sac"]["fairness"], means["tqc"]["fairness"]) > low, ", ".join(
            fmt(pid, "fairness") for pid in ("sac", "tqc", "td3", "ppo")
        )

    claim(
        "SAC and TQC keep higher fairness than TD3 and PPO", "eval/fairness", {"sac", "tqc", "td3", "ppo"}, sac_tqc_fair
    )
    claim(
        "TD3 and PPO have the lowest fairness",
        "eval/fairness",
        {"sac_pp", "sac", "tqc", "td3", "ppo"},
        lambda: weakest("fairness"),
    )

    def faster(pid: str, than: str = "sac") -> tuple[bool, str]:
        mine, theirs = speed["policies"][pid], speed["policies"][than]
        text, quicker = [], True
        for level, name in LEVELS.items():
            a, b = median_reach(mine[f"frames_to_{level}"]), median_reach(theirs[f"frames_to_{level}"])
            quicker &= a < b  # both never reaching it shows no acceleration
            text.append(f"frames to {name}: {label(pid)} {a:.0f}, {label(than)} {b:.0f}")
        auc_a, auc_b = np.mean(mine.get("auc") or [np.nan]), np.mean(theirs.get("auc") or [np.nan])
        text.append(f"AUC {auc_a:+.1f} against {auc_b:+.1f}")
        return bool(quicker and auc_a > auc_b), "; ".join(text)

    claim(
        "PER and the Performer accelerate convergence (SAC-PP reaches each level in fewer frames than SAC, larger AUC)",
        "frames to the Greedy and Tour levels, AUC",
        {"sac_pp", "sac"},
        lambda: faster("sac_pp"),
    )
    for part, pid in (("PER", "sac_per"), ("the Performer", "sac_performer")):

        def helps(pid: str = pid) -> tuple[bool, str]:
            gain = means[pid][OBJECTIVE] - means["sac"][OBJECTIVE]
            text = f"{fmt(pid, OBJECTIVE)} against {fmt('sac', OBJECTIVE)} ({gain:+.1f})"
            if overlap(pid, "sac", OBJECTIVE):
                text += "; the 95 % intervals overlap"
            return gain > 0, text

        claim(f"{part} alone improves SAC (SAC + it above SAC)", "eval/episode_reward", {pid, "sac"}, helps)
    return claims


def claims_table(claims: list[dict[str, Any]]) -> list[str]:
    lines = ["| the paper says | on | here | measured (means over runs and episodes) |", "|---|---|---|---|"]
    for c in claims:
        verdict = {True: "holds", False: "does not hold", None: "not checked"}[c["holds"]]
        lines.append(f"| {c['claim']} | {c['metric']} | {verdict} | {c['measured']} |")
    return [*lines, ""]


def training_table(policies: list[Policy], cfg: Fig2Config) -> list[str]:
    """How long each learning policy trained and what stopped it, as Markdown lines."""
    lines = [
        "What ended each run: `plateau` (the criterion of `plateau_window`) or `total_frames` (its frame cap). "
        "Seconds are those of the machine that trained the run (one thread, other runs beside it): information, "
        "not a result.",
        "",
        "| policy | runs at plateau | frame cap | frames per run (mean, range) | updates per run (mean) | "
        "training s per run (mean) | final evaluations (mean of last window) |",
        "|---|---|---|---|---|---|---|",
    ]
    window = cfg.plateau_window or 1
    for p in (p for p in policies if p.kind == "learning"):
        summary = plateau_summary(p)
        seconds = [s for s in summary["train_s"] if s is not None]
        frames = summary["frames"]
        tails = [float(np.mean(run["eval_reward"][-window:])) for run in p.runs if run["eval_reward"]]
        lines.append(
            f"| {p.label} | {summary['runs_at_plateau']}/{summary['runs']} | {cfg.frame_caps.get(p.id, cfg.total_frames)} | "
            f"{np.mean(frames):.0f} ({min(frames)}–{max(frames)}) | {np.mean(summary['updates']):.0f} | "
            + (f"{np.mean(seconds):.0f}" if seconds else "—")
            + " | "
            + ", ".join(f"{t:+.0f}" for t in tails)
            + " |"
        )
    return [*lines, ""]


# ---------------------------------------------------------------------------- main
def run_pipeline(cfg: Fig2Config, out_dir: Path, overrides: str) -> dict[str, Any]:
    torch.set_num_threads(cfg.threads)
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    store = store_folder(cfg)
    runs = plan_runs(cfg)
    log.info("%d runs (%s × seeds %s) into the store %s", len(runs), ", ".join(cfg.algorithms), list(cfg.seeds), store)
    # The baselines first: they are quick and deterministic, and a partial study reports against them.
    baseline_records(cfg, study_env(cfg, {}), store, train=True)
    if not cfg.report_only:
        train_all(cfg, runs, out_dir, store)
    records, pending = current_records(runs, store)
    if pending and not cfg.report_only:
        raise RuntimeError(f"runs without a current record after training: {pending}")
    for name, reason in pending.items():
        log.warning("%s is not in the report: %s", name, reason)
    if not records:
        raise RuntimeError(f"the store {store} holds no current record of this study's runs: train them first")
    env = study_env(cfg, records)
    baselines = baseline_records(cfg, env, store, train=False)
    result = analyse(cfg, records, baselines, pending, overrides, env)
    figures = plot_figures(result["policies"], result["curves"], result["stats"], cfg, out_dir, len(pending))
    write_tables(result, cfg, out_dir)
    log.info(
        "wrote %s, results.csv, results.json, results.md and %d figures in %.0f s",
        out_dir,
        len(figures),
        time.perf_counter() - start,
    )
    return result["stats"]


def store_folder(cfg: Fig2Config) -> Path:
    store = Path(cfg.store_dir)
    return store if store.is_absolute() else REPO / store


def analyse(
    cfg: Fig2Config,
    records: dict[str, dict[str, Any]],
    baselines: dict[str, list[dict[str, Any]]],
    pending: dict[str, str],
    overrides: str,
    env_config: dict[str, Any],
) -> dict[str, Any]:
    """Statistics, convergence measures and the paper's claims, from store records alone."""
    policies = collect(cfg, records, baselines, external_records(cfg, store_folder(cfg)))
    generated = torch.tensor(next(iter(baselines.values()))[0]["held_out"]["per_episode"]["generated_bits"])
    bound = float(reward_upper_bound(typed_env(env_config), generated).mean())
    # The outside learners are drawn on the learners' grid, so adding one moves no curve of theirs.
    ours = [p for p in policies if p.kind != "external"]
    outside = [p for p in policies if p.kind == "external"]
    curves = learning_curves(ours, cfg)
    curves["policies"].update(learning_curves(outside, cfg, grid=curves["steps"])["policies"])
    stats = statistics(policies, cfg)
    speed = convergence(policies, cfg)
    claims = paper_claims(policies, stats, speed)
    return {
        "policies": policies,
        "curves": curves,
        "stats": stats,
        "convergence": speed,
        "claims": claims,
        "pending": pending,
        "overrides": overrides,
        "reward_bound": bound,
    }


def typed_env(env_config: dict[str, Any]):
    from uavbls.envs.config import EnvConfig

    typed = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(EnvConfig), env_config))
    assert isinstance(typed, EnvConfig)
    return typed


def store_report(cfg: Fig2Config, overrides: str) -> dict[str, Any] | None:
    """The analysis of a study from its store alone (no training, no baseline evaluated); None
    while the store holds no current record of its runs."""
    records, pending = current_records(plan_runs(cfg), store_folder(cfg))
    if not records:
        return None
    env = study_env(cfg, records)
    baselines = baseline_records(cfg, env, store_folder(cfg), train=False)
    return analyse(cfg, records, baselines, pending, overrides, env)


# ---------------------------------------------------------------------------- docs that cannot drift
DOC_BLOCK = re.compile(
    r"(<!-- generated(?: (?P<view>planner|headline|states))?: python -m experiments\.paper_fig2 (?P<overrides>[^>]*?) -->\n)"
    r"(?P<body>.*?)(<!-- end generated -->)",
    re.S,
)


DECISION_BENCH = REPO / "experiments" / "results" / "bench_decision.json"


def planner_table(result: dict[str, Any], cfg: Fig2Config) -> list[str]:
    """Each learning policy's held-out scores as shares of the MPC planner's on the same episodes,
    and its decision time against the planner's where ``experiments.bench_decision`` timed them."""
    stats, policies = result["stats"], result["policies"]
    if PLANNER not in stats["means"]:
        return ["The study's baselines have no planner.", ""]
    mine = {k: stats["means"][PLANNER][k]["estimate"] for k in METRICS}
    timed = json.loads(DECISION_BENCH.read_text())["studies"].get(cfg.name) if DECISION_BENCH.exists() else None
    compute = (
        f"its decision for the {timed['episodes']} episodes simulates {timed['planner']['slots_per_decision']:.0f} "
        f"slots in {timed['planner']['ms_per_decision']:.0f} ms; the last column is the planner's decision time "
        "over a learner's, through its `eval_policy` and (in brackets) its bare network "
        f"(`{DECISION_BENCH.relative_to(REPO)}`: one thread, the variants taking turns)"
        if timed
        else f"its decision time is not measured for this study (`{DECISION_BENCH.relative_to(REPO)}`)"
    )
    lines = [
        f"`{result['overrides']}`: {cfg.eval_episodes} held-out episodes (seed {cfg.eval_seed}); the MPC planner "
        f"scores {mine[OBJECTIVE]:+.1f} ({mine['data_bits'] * 1e-6:.0f} Mbit, fairness {mine['fairness']:.2f}, "
        f"{100 * mine[COLLECTED_SHARE]:.0f} % collected) at its defaults; {compute}.",
        "",
        "| learner | runs in the store | reward | of planner | data, of planner's | fairness, of planner's | collected "
        "| planner's decision time / learner's |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p in (p for p in policies if p.kind != "baseline"):
        m = {k: stats["means"][p.id][k]["estimate"] for k in METRICS}
        row = timed["learners"].get(p.id) if timed else None
        ratio = f"{row['planner_over_learner']:.0f}× ({row['planner_over_network']:.0f}×)" if row else "—"
        lines.append(
            f"| {p.label} | {len(p.runs)} | {m[OBJECTIVE]:+.1f} | {100 * m[OBJECTIVE] / mine[OBJECTIVE]:.0f} % | "
            f"{100 * m['data_bits'] / mine['data_bits']:.0f} % | {100 * m['fairness'] / mine['fairness']:.0f} % | "
            f"{100 * m[COLLECTED_SHARE]:.0f} % | {ratio} |"
        )
    return [*lines, "", planner_aim(result, mine[OBJECTIVE], timed), "", *external_aim(result)]


def external_aim(result: dict[str, Any]) -> list[str]:
    """[PLANNER]'s other aim, computed: the learners whose mean held-out reward is above each outside
    learner's (SB3 PPO's plateau), on the same episodes."""
    stats, policies = result["stats"], result["policies"]
    learners = [p for p in policies if p.kind == "learning"]
    lines = []
    for outside in (p for p in policies if p.kind == "external"):
        level = stats["means"][outside.id][OBJECTIVE]["estimate"]
        above = [p for p in learners if stats["means"][p.id][OBJECTIVE]["estimate"] > level]
        runs = len(outside.runs)
        lines.append(
            f"Above {outside.label}'s plateau ({level:+.1f}, {runs} run{'s' if runs > 1 else ''}, stopped by "
            f"{', '.join(sorted({r['stopped'] for r in outside.runs}))}): "
            + (
                ", ".join(f"{p.label} ({stats['means'][p.id][OBJECTIVE]['estimate']:+.1f})" for p in above)
                if above
                else "none of the learners above"
            )
            + "."
        )
    return [*lines, ""] if lines else []


def planner_aim(result: dict[str, Any], planner_reward: float, timed: dict[str, Any] | None) -> str:
    """[PLANNER]'s aim, computed: a learner whose mean held-out reward is at or above the planner's
    while its decision (its bare network, as deployed) takes at most a thousandth of the planner's."""
    stats = result["stats"]
    learners = [p for p in result["policies"] if p.kind == "learning"]
    head = "The aim (a learner at or above the planner at a thousandth of its decision time"
    if not learners:
        return f"{head}): no learner yet."
    if planner_reward <= 0:
        return f"{head}): the planner's reward is not positive, so shares of it mean nothing here."
    head += ", through its bare network; means over runs and episodes)"
    reward = {p.id: stats["means"][p.id][OBJECTIVE]["estimate"] for p in learners}
    speed = {
        p.id: timed["learners"][p.id]["planner_over_network"] for p in learners if timed and p.id in timed["learners"]
    }
    label = {p.id: p.label for p in learners}
    at_or_above = [i for i in reward if reward[i] >= planner_reward]
    met = [i for i in at_or_above if speed.get(i, 0.0) >= 1000.0]
    if met:
        return (
            f"{head}: **met** by "
            + ", ".join(
                f"{label[i]} ({100 * reward[i] / planner_reward:.0f} % of the planner's reward, {speed[i]:.0f}× faster)"
                for i in met
            )
            + "."
        )
    if at_or_above:
        why = ", ".join(
            f"{label[i]} ({100 * reward[i] / planner_reward:.0f} %) decides "
            + (f"only {speed[i]:.0f}× faster" if i in speed else "at an unmeasured speed")
            for i in at_or_above
        )
        return f"{head}: **not met**: at or above the planner, {why}."
    best = max(reward, key=reward.get)
    return (
        f"{head}: **not met**: the best learner, {label[best]}, reaches "
        f"{100 * reward[best] / planner_reward:.0f} % of the planner's reward."
    )


def headline(result: dict[str, Any], cfg: Fig2Config) -> list[str]:
    """One paragraph per learning policy: its mean held-out reward with the interval across seeds,
    each seed's, and the baselines' and planner's on the same episodes (the README's headline)."""
    stats, policies = result["stats"], result["policies"]
    lines = []
    for p in (p for p in policies if p.kind == "learning"):
        m = stats["means"][p.id][OBJECTIVE]
        per_seed = p.scores[OBJECTIVE].mean(axis=1)
        seeds = ", ".join(f"{score:+.1f}" for score in per_seed)
        references = [
            f"{q.label} {stats['means'][q.id][OBJECTIVE]['estimate']:+.1f}"
            for q in policies
            if q.kind == "baseline" and q.id in ("tour", "greedy_full", PLANNER)
        ]
        planner = stats["means"].get(PLANNER, {}).get(OBJECTIVE, {}).get("estimate")
        share = f", {100 * m['estimate'] / planner:.0f} % of the planner's" if planner else ""
        lines.append(
            f"{p.label} over {len(per_seed)} seed{'s' if len(per_seed) > 1 else ''} "
            f"({', '.join(str(s) for s in p.seeds)}): **{m['estimate']:+.1f}** "
            f"[{m['low']:+.1f}, {m['high']:+.1f}] ({100 * cfg.confidence:.0f} % hierarchical bootstrap over seeds and episodes; "
            f"each seed {seeds}){share}, on {cfg.eval_episodes} held-out episodes (seed {cfg.eval_seed}) where "
            f"{', '.join(references)}."
        )
    return [*lines, ""]


def compose_fig2(overrides: list[str]) -> Fig2Config:
    config = OmegaConf.to_object(compose_config(REPO / "conf" / "fig2", "paper_fig2", overrides))
    assert isinstance(config, Fig2Config)
    return config


def states_table(rich: dict[str, Any], paper: dict[str, Any] | None, cfg: Fig2Config) -> list[str]:
    """Each learner on the rich state against the same learner on the paper's state: the two
    studies share their episodes, baselines and budgets, so the observation is the one difference.
    P(rich > paper) is rliable's probability of improvement between the two sets of runs, with its
    stratified bootstrap interval (runs resampled within each held-out episode)."""
    if paper is None:
        return ["The paper-state study has no record in the store yet.", ""]
    planner = rich["stats"]["means"].get(PLANNER, {}).get(OBJECTIVE, {}).get("estimate")
    by_id = {p.id: p for p in paper["policies"] if p.kind == "learning"}
    lines = [
        f"Both studies on the same {cfg.eval_episodes} held-out episodes (seed {cfg.eval_seed}); rewards are means "
        "over runs and episodes with their share of the MPC planner's (the planner does not observe, so it is "
        f"the same in both{f': {planner:+.1f}' if planner else ''}). *P(rich > paper)*: the probability that a "
        f"run on the rich state outscores one on the paper's, with its {100 * cfg.confidence:.0f} % stratified "
        "bootstrap interval.",
        "",
        "| learner | paper state: runs, reward | rich state: runs, reward | rich − paper | P(rich > paper) "
        "| fairness, paper → rich | collected, paper → rich |",
        "|---|---|---|---|---|---|---|",
    ]

    def mean(result: dict[str, Any], p: Policy, key: str) -> float:
        return result["stats"]["means"][p.id][key]["estimate"]

    def cell(result: dict[str, Any], p: Policy) -> str:
        reward = mean(result, p, OBJECTIVE)
        share = f" ({100 * reward / planner:.0f} %)" if planner else ""
        return f"{len(p.runs)}, {reward:+.1f}{share}"

    for p in (p for p in rich["policies"] if p.kind == "learning" and p.id in by_id):
        q = by_id[p.id]
        delta = mean(rich, p, OBJECTIVE) - mean(paper, q, OBJECTIVE)
        improvement = stratified_bootstrap_ci(
            p.scores[OBJECTIVE],
            q.scores[OBJECTIVE],
            stat=probability_of_improvement,
            confidence=cfg.confidence,
            n_boot=cfg.n_boot,
            rng=bootstrap_stream(cfg, "rich_over_paper", p.id),
        )
        fairness, collected = ([mean(paper, q, key), mean(rich, p, key)] for key in ("fairness", COLLECTED_SHARE))
        lines.append(
            f"| {p.label} | {cell(paper, q)} | {cell(rich, p)} | {delta:+.1f} | "
            f"{improvement.estimate:.2f} [{improvement.low:.2f}, {improvement.high:.2f}] | "
            f"{fairness[0]:.2f} → {fairness[1]:.2f} | {100 * collected[0]:.0f} % → {100 * collected[1]:.0f} % |"
        )
    return [*lines, ""]


Reports = dict[str, tuple[Fig2Config, dict[str, Any] | None]]


def cached_report(overrides: list[str], reports: Reports) -> tuple[Fig2Config, dict[str, Any] | None]:
    """The study's config and ``store_report``, analysed once per set of overrides in ``reports``
    (a page's blocks, and the checks of its figures, share each study's analysis)."""
    key = " ".join(overrides)
    if key not in reports:
        cfg = compose_fig2(overrides)
        reports[key] = (cfg, store_report(cfg, key))
    return reports[key]


def render_docs(text: str, reports: Reports | None = None) -> str:
    """``text`` with every generated block re-rendered from the results store: a block opened by
    ``<!-- generated: python -m experiments.paper_fig2 <overrides> -->`` holds that study's tables
    (``generated planner``, ``headline`` and ``states`` blocks other views of it). ``reports``
    caches each study's analysis by its overrides, for pages rendered from one unchanged store."""
    reports = {} if reports is None else reports

    def block(match: re.Match) -> str:
        overrides = match["overrides"].split()
        cfg, result = cached_report(overrides, reports)
        if result is not None and match["view"] == "states":
            if cfg.observation != "rich":
                raise ValueError(f"a states block compares a rich-state study with its paper twin: {match[1]!r}")
            paper = [o for o in overrides if not o.startswith("observation=")] + ["observation=paper"]
            body = "\n".join(states_table(result, cached_report(paper, reports)[1], cfg))
        elif result is not None:
            view = {"planner": planner_table, "headline": headline}.get(match["view"], study_tables)
            body = "\n".join(view(result, cfg))
        else:
            body = (
                f"None of this study's {len(cfg.algorithms) * len(cfg.seeds)} runs is in the store yet "
                f"(`{cfg.store_dir}`): `python -m experiments.paper_fig2 {' '.join(overrides)}` trains them.\n"
            )
        return f"{match[1]}{body}\n{match[5]}"

    return DOC_BLOCK.sub(block, text)


@hydra.main(config_path=str(REPO / "conf" / "fig2"), config_name="paper_fig2", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    config = OmegaConf.to_object(cfg)
    assert isinstance(config, Fig2Config)
    # What defines the study, for "Regenerate with": not where it writes or how it is dispatched.
    where = ("out_dir", "store_dir", "report_only", "launcher", "launcher_overrides", "jobs", "docs")
    overrides = " ".join(o for o in HydraConfig.get().overrides.task if o.split("=", 1)[0].lstrip("+~") not in where)
    run_pipeline(config, Path(config.out_dir).resolve(), overrides)
    if config.docs:
        path = Path(config.docs)
        path.write_text(render_docs(path.read_text()))
        log.info("re-rendered the generated blocks of %s from the store", path)


if __name__ == "__main__":
    # Run the importable module, not this __main__ copy of it: a module that imports
    # experiments.paper_fig2 (the outside learners' records do) registers its Fig2Config schema again,
    # and the two copies' classes would then differ.
    from experiments.paper_fig2 import main as module_main

    module_main()
