"""A study's plan: its runs and their ``uavbls.train`` overrides, the plan every job reads, and
which of its runs the store already holds."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from uavbls.conf import CONF_DIR
from uavbls.config.compose import compose_config, compose_train_config
from uavbls.config.schemas import register_configs
from uavbls.study.config import Fig2Config
from uavbls.study.golden import GOLDEN_FILE, read_golden
from uavbls.study.store import defining_env, read_study, run_key, stale_reason, training_commit


@dataclass
class Run:
    """One run of a study: the golden learner it belongs to, its seed and its ``uavbls.train``
    overrides; named ``<variant>_s<seed>`` unless ``label`` names what it trains instead."""

    variant: str
    seed: int
    overrides: list[str]
    label: str | None = None

    @property
    def name(self) -> str:
        return f"{self.label or self.variant}_s{self.seed}"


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


def build_plan(
    study: str,
    runs: list[Run],
    *,
    store: Path,
    work_dir: Path,
    held_out: dict[str, Any],
    threads: int = 1,
    allow_dirty: bool = False,
) -> dict[str, Any]:
    """The plan every ``uavbls.study.jobs`` job of a study reads: each run's variant, seed and
    overrides, the held-out episodes (``episodes``, ``seed``, ``checkpoint``), the store, the
    committed golden fingerprint of every variant and the commit the records will name (a dirty
    tree refused unless ``allow_dirty``). Every study plans through it."""
    golden = read_golden()["learners"]
    missing = {run.variant for run in runs} - set(golden)
    if missing:
        raise ValueError(
            f"variants {sorted(missing)} have no golden fingerprint in {GOLDEN_FILE}: add them "
            "(their overrides) and run python -m uavbls.golden --write"
        )
    return {
        "study": study,
        "store": str(store),
        "work_dir": str(work_dir),
        "threads": threads,
        "commit": training_commit(allow_dirty),
        "eval": dict(held_out),
        "golden": {run.variant: golden[run.variant]["fingerprint"] for run in runs},
        "runs": {run.name: {"variant": run.variant, "seed": run.seed, "overrides": run.overrides} for run in runs},
    }


def study_plan(cfg: Fig2Config, runs: list[Run], out_dir: Path, store: Path) -> dict[str, Any]:
    """A Fig. 2 study's plan (:func:`build_plan`)."""
    return build_plan(
        cfg.name,
        runs,
        store=store,
        work_dir=out_dir,
        held_out={"episodes": cfg.eval_episodes, "seed": cfg.eval_seed, "checkpoint": cfg.checkpoint},
        threads=cfg.threads,
        allow_dirty=cfg.allow_dirty,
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


def study_env(cfg: Fig2Config, records: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The env config every run trains on, from the config of the first planned run; every
    record's env is checked to be it, so every policy meets the same episodes."""
    env = OmegaConf.to_container(compose_train_config(plan_runs(cfg)[0].overrides).env, resolve=True)
    assert isinstance(env, dict)
    env = defining_env(env)  # the baselines' keys hold it: an option added at its default keys them as before
    for name, record in records.items():
        if defining_env(record["config"]["env"]) != env:
            raise RuntimeError(f"run {name} was trained on another env than the study's; every policy must share one")
    return env


def compose_fig2(overrides: list[str]) -> Fig2Config:
    register_configs()
    config = OmegaConf.to_object(compose_config(CONF_DIR / "fig2", "paper_fig2", overrides))
    assert isinstance(config, Fig2Config)
    return config


def store_folder(cfg: Fig2Config) -> Path:
    """The study's folder of the results store (a relative ``store_dir`` from the current folder)."""
    return Path(cfg.store_dir)
