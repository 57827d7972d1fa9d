"""The paper's claims about Fig. 2 (its section IV and abstract), each checked on the metric the
paper states it for; a claim whose policies are not in the store yet is reported as not checked."""

from __future__ import annotations

from typing import Any

import numpy as np

from uavbls.report.analysis import LEVELS, METRICS, OBJECTIVE, Policy, median_reach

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
