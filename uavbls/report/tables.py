"""A study's tables in Markdown and its results files (``results.csv``, ``results.json``,
``results.md``), from its analysis alone: what the docs' generated blocks show."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from uavbls.policies.registry import PLANNER
from uavbls.report.analysis import (
    COLLECTED_SHARE,
    LEVELS,
    METRICS,
    OBJECTIVE,
    PANELS,
    Policy,
    bootstrap_stream,
    median_reach,
)
from uavbls.report.claims import claims_table
from uavbls.report.stats import probability_of_improvement, stratified_bootstrap_ci
from uavbls.study.config import Fig2Config, budget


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
        "learning_curves_by_axis": result["curves_by_axis"],
        **stats,
        "convergence": result["convergence"],
        "budget_test": result["budget_test"],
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
        f"Regenerate with `{cfg.command} {result['overrides']}` (add `report_only=true` to "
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
        *budget_table(result["budget_test"], policies),
        "The paper's claims about Fig. 2, each checked on the metric the paper states it for:",
        "",
        *claims_table(result["claims"]),
    ]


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


def budget_table(test: dict[str, Any], policies: list[Policy]) -> list[str]:
    """Is the budget enough? The verdict of ``uavbls.report.analysis.budget_test`` per learning policy."""
    labels = {p.id: p.label for p in policies}
    tolerance, share = test["tolerance"], test["from_share"]
    lines = [
        f"Is the budget enough? Each run's change of its held-out evaluation reward over the last "
        f"{1 - share:.0%} of its frames (its last evaluation minus its curve at {share:.0%} of its frames), "
        f"the mean over runs and its 95 % bootstrap interval. *flat*: the whole interval within ±{tolerance:g} "
        "(the plateau rule's tolerance); *rising* / *falling*: the interval above / below zero; *unclear*: "
        "neither. Only a *flat* policy is said to have converged at this budget.",
        "",
        "| policy | runs | change over the last fifth (mean [95 % CI]) | verdict |",
        "|---|---|---|---|",
    ]
    for pid, entry in test["policies"].items():
        lines.append(
            f"| {labels[pid]} | {len(entry['changes'])} | {entry['estimate']:+.1f} "
            f"[{entry['low']:+.1f}, {entry['high']:+.1f}] | {entry['verdict']} |"
        )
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


def planner_table(result: dict[str, Any], cfg: Fig2Config) -> list[str]:
    """Each learning policy's held-out scores as shares of the MPC planner's on the same episodes,
    and its decision time against the planner's where the decision benchmark timed them (``Fig2Config.decision_bench``)."""
    stats, policies = result["stats"], result["policies"]
    if PLANNER not in stats["means"]:
        return ["The study's baselines have no planner.", ""]
    mine = {k: stats["means"][PLANNER][k]["estimate"] for k in METRICS}
    bench = Path(cfg.decision_bench)
    timed = json.loads(bench.read_text())["studies"].get(cfg.name) if bench.exists() else None
    compute = (
        f"its decision for the {timed['episodes']} episodes simulates {timed['planner']['slots_per_decision']:.0f} "
        f"slots in {timed['planner']['ms_per_decision']:.0f} ms; the last column is the planner's decision time "
        "over a learner's, through its `eval_policy` and (in brackets) its bare network "
        f"(`{cfg.decision_bench}`: one thread, the variants taking turns)"
        if timed
        else f"its decision time is not measured for this study (`{cfg.decision_bench}`)"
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
