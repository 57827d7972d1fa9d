"""Everything measured about a study's policies, from its records alone: score matrices, learning
curves with bootstrap intervals across seeds, means, IQMs and probabilities of improvement, and
convergence speed and stability. Each interval has a random stream of its own."""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uavbls.report.stats import (
    Interval,
    bootstrap_ci,
    hierarchical_bootstrap_ci,
    iqm,
    probability_of_improvement,
    stratified_bootstrap_ci,
)
from uavbls.study.config import CURVE_AXES, Fig2Config

# Per-episode metrics of the bar panels (b)–(d), then the objective; SI units as in eval_summary.json.
PANELS = {
    "data_bits": ("(b) data collected per episode [bit]", "data [Mbit]", 1e-6),
    "energy_J": ("(c) UAV energy per episode [J]", "energy [kJ]", 1e-3),
    "fairness": ("(d) Jain fairness at episode end", "fairness", 1.0),
}

OBJECTIVE = "episode_reward"

COLLECTED_SHARE = "collected_share"  # data collected / data the sensors generated in the episode

METRICS = (OBJECTIVE, *PANELS, COLLECTED_SHARE)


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
                        "updates_curve": r["curve"].get("updates", []),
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


RUN_CURVE = {"frames": "curve_frames", "updates": "updates_curve", "train_s": "train_s_curve"}  # in Policy.runs


def curves_by_axis(policies: list[Policy], cfg: Fig2Config) -> dict[str, dict[str, Any]]:
    """The learners' held-out reward curves (:func:`learning_curves`) against each of
    :data:`~uavbls.study.config.CURVE_AXES`: frames (the budget's unit), gradient updates (what an
    update-bound CPU run buys) and seconds of training (information only)."""
    out = {}
    for axis in CURVE_AXES:
        on_axis = []
        for policy in policies:
            runs = [r for r in policy.runs if len(r[RUN_CURVE[axis]]) == len(r["eval_reward"]) > 0]
            if policy.kind == "learning" and runs:
                curves = [(np.asarray(r[RUN_CURVE[axis]], float), np.asarray(r["eval_reward"], float)) for r in runs]
                on_axis.append(dataclasses.replace(policy, curves=curves))
        out[axis] = learning_curves(on_axis, dataclasses.replace(cfg, curve_axis=axis, curve_key=f"eval/{OBJECTIVE}"))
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


LAST_FIFTH = 0.8  # the budget test compares each run's end with its evaluation at this share of its frames


def budget_test(policies: list[Policy], cfg: Fig2Config) -> dict[str, Any]:
    """Is the budget enough? Per learning policy: each run's change of its held-out evaluation
    reward over the last fifth of its frames (its last evaluation minus its curve at 80 % of its
    frames, interpolated), the mean change over runs with its bootstrap interval, and the verdict:
    ``flat`` when the whole interval lies within ±``cfg.plateau_tolerance`` (the plateau rule's
    tolerance, in reward units), else ``rising`` or ``falling`` (the interval's side of zero) or
    ``unclear`` (it straddles zero but reaches past the tolerance)."""
    tolerance = cfg.plateau_tolerance
    out: dict[str, Any] = {"tolerance": tolerance, "from_share": LAST_FIFTH, "policies": {}}
    for p in (p for p in policies if p.kind == "learning"):
        changes = []
        for run in p.runs:
            frames, reward = np.asarray(run["curve_frames"], float), np.asarray(run["eval_reward"], float)
            if len(frames) < 2:
                continue
            changes.append(float(reward[-1] - np.interp(LAST_FIFTH * frames[-1], frames, reward)))
        if not changes:
            continue
        interval = bootstrap_ci(
            np.asarray(changes), confidence=cfg.confidence, n_boot=cfg.n_boot, rng=bootstrap_stream(cfg, "budget", p.id)
        )
        if -tolerance <= interval.low and interval.high <= tolerance:
            verdict = "flat"
        elif interval.low > 0:
            verdict = "rising"
        elif interval.high < 0:
            verdict = "falling"
        else:
            verdict = "unclear"
        out["policies"][p.id] = {"changes": changes, **as_dict(interval), "verdict": verdict}
    return out


def median_reach(values: list[float | None]) -> float:
    """The median over runs, a run that never reached the level counting as infinitely late."""
    return float(np.median([np.inf if v is None else v for v in values]))
