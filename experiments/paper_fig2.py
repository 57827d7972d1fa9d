"""Reproduce the paper's Fig. 2: ``python -m experiments.paper_fig2 profile=converged|held_out|readme|quick|full|tiny``.

The pipeline, top to bottom (config: ``conf/fig2/paper_fig2.yaml`` and ``conf/fig2/profile/``):

1. **baselines**: the non-learning policies (``uavbls.policies.baselines``, the MPC planner included) on
   the study's held-out episodes, each kept as a record of the results store
   (``uavbls.study.records``, ``<store_dir>/baseline_<name>.json``) and reused while current;
2. **train** every learning policy (SAC-PP, SAC, TQC, TD3, PPO and the ablations SAC + PER and
   SAC + Performer) on every seed with the same budget, counted in frames: one job per run of
   ``python -m uavbls.study.jobs -m ... hydra/launcher=<launcher>`` (``uavbls.study.jobs``), which reuses the
   store's record of a run while its config and its learner's golden fingerprint match, and
   otherwise trains it, scores it on the held-out episodes and writes its record;
3. **statistics** (``uavbls.report.analysis``, ``uavbls.report.claims``), from the store's records alone: learning curves with
   bootstrap intervals across seeds, per-episode means with run-and-episode bootstrap intervals,
   rliable's IQM and probability of improvement with stratified bootstrap intervals (one stratum
   per held-out episode), convergence speed and stability, and the paper's claims, each checked
   on the metric it is stated for;
4. **outputs** in ``<out_dir>``: ``fig2.png`` (a–d, also as ``fig2a.png`` … ``fig2d.png``),
   ``aggregates.png``, ``plateaus.png``, ``trajectories/<policy>.png``, ``results.csv``,
   ``results.json`` and ``results.md``; ``docs=docs/results.md`` re-renders that page's blocks.

``report_only=true`` skips training and redraws everything from the store, on any machine.

This script only composes the study's config and calls the package: the study framework is
``uavbls.study`` (config, plan, jobs, launchers, store, records, pipeline) and its report
``uavbls.report`` (analysis, claims, tables, figures, docs).
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from uavbls.conf import CONF_DIR

from uavbls.config.schemas import register_configs
from uavbls.report.docs import render_docs
from uavbls.study.config import Fig2Config
from uavbls.study.pipeline import run_pipeline

log = logging.getLogger("paper_fig2")
register_configs()


@hydra.main(config_path=str(CONF_DIR / "fig2"), config_name="paper_fig2", version_base="1.3")
def main(cfg: DictConfig) -> None:
    config = OmegaConf.to_object(cfg)
    assert isinstance(config, Fig2Config)
    # What defines the study, for "Regenerate with": not where it writes or how it is dispatched.
    where = ("out_dir", "store_dir", "report_only", "allow_dirty", "launcher", "launcher_overrides", "jobs", "docs")
    overrides = " ".join(o for o in HydraConfig.get().overrides.task if o.split("=", 1)[0].lstrip("+~") not in where)
    run_pipeline(config, Path(config.out_dir).resolve(), overrides)
    if config.docs:
        path = Path(config.docs)
        path.write_text(render_docs(path.read_text()))
        log.info("re-rendered the generated blocks of %s from the store", path)


if __name__ == "__main__":
    main()
