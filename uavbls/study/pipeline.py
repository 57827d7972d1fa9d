"""A study from start to end: the baselines on the held-out episodes, every run trained or reused
through the store by its own job, then the report, tables and figures from the store alone."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Any

import torch

from uavbls.report.figures import plot_figures
from uavbls.report.study_report import analyse
from uavbls.report.tables import write_tables
from uavbls.study.config import Fig2Config
from uavbls.study.jobs import dispatch, write_plan
from uavbls.study.plan import Run, current_records, plan_runs, store_folder, study_env, study_plan
from uavbls.study.records import baseline_records
from uavbls.study.store import training_commit

log = logging.getLogger("uavbls.study.pipeline")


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


def run_pipeline(cfg: Fig2Config, out_dir: Path, overrides: str) -> dict[str, Any]:
    torch.set_num_threads(cfg.threads)
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    store = store_folder(cfg)
    if not cfg.report_only:
        training_commit(cfg.allow_dirty)  # refuse a dirty tree before anything is evaluated or trained
    runs = plan_runs(cfg)
    log.info("%d runs (%s × seeds %s) into the store %s", len(runs), ", ".join(cfg.algorithms), list(cfg.seeds), store)
    # The baselines first: they are quick and deterministic, and a partial study reports against them.
    baseline_records(cfg, study_env(cfg, {}), store, train=True)
    if not cfg.report_only:
        train_all(cfg, runs, out_dir, store)
    records, pending = current_records(runs, store)
    if pending and not cfg.report_only:
        raise RuntimeError(
            f"runs without a current record after training: {pending} (a run another process was training is "
            f"skipped, not resumed: see {out_dir / 'logs' / 'dispatch.log'})"
        )
    for name, reason in pending.items():
        log.warning("%s is not in the report: %s", name, reason)
    if not records:
        raise RuntimeError(f"the store {store} holds no current record of this study's runs: train them first")
    env = study_env(cfg, records)
    baselines = baseline_records(cfg, env, store, train=False)
    result = analyse(cfg, records, baselines, pending, overrides, env)
    figures = plot_figures(
        result["policies"], result["curves"], result["stats"], cfg, out_dir, len(pending), result["curves_by_axis"]
    )
    write_tables(result, cfg, out_dir)
    log.info(
        "wrote %s, results.csv, results.json, results.md and %d figures in %.0f s",
        out_dir,
        len(figures),
        time.perf_counter() - start,
    )
    return result["stats"]
