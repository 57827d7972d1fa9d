"""A study's report from the results store: its policies, statistics, convergence and claims,
analysed once per set of overrides."""

from __future__ import annotations

from typing import Any

import torch

from uavbls.envs.config import env_config_from_dict
from uavbls.policies.scoring import reward_upper_bound
from uavbls.report.analysis import budget_test, collect, convergence, curves_by_axis, learning_curves, statistics
from uavbls.report.claims import paper_claims
from uavbls.study.config import Fig2Config
from uavbls.study.plan import compose_fig2, current_records, plan_runs, store_folder, study_env
from uavbls.study.records import baseline_records, external_records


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
    bound = float(reward_upper_bound(env_config_from_dict(env_config), generated).mean())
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
        "curves_by_axis": curves_by_axis(ours, cfg),
        "stats": stats,
        "convergence": speed,
        "budget_test": budget_test(policies, cfg),
        "claims": claims,
        "pending": pending,
        "overrides": overrides,
        "reward_bound": bound,
    }


def store_report(cfg: Fig2Config, overrides: str) -> dict[str, Any] | None:
    """The analysis of a study from its store alone (no training, no baseline evaluated); None
    while the store holds no current record of its runs."""
    records, pending = current_records(plan_runs(cfg), store_folder(cfg))
    if not records:
        return None
    env = study_env(cfg, records)
    baselines = baseline_records(cfg, env, store_folder(cfg), train=False)
    return analyse(cfg, records, baselines, pending, overrides, env)


Reports = dict[str, tuple[Fig2Config, dict[str, Any] | None]]


def cached_report(overrides: list[str], reports: Reports) -> tuple[Fig2Config, dict[str, Any] | None]:
    """The study's config and ``store_report``, analysed once per set of overrides in ``reports``
    (a page's blocks, and the checks of its figures, share each study's analysis)."""
    key = " ".join(overrides)
    if key not in reports:
        cfg = compose_fig2(overrides)
        reports[key] = (cfg, store_report(cfg, key))
    return reports[key]
