"""The paper's claims about Fig. 2 (its section IV and abstract), each checked on the metric the
paper states it for; a claim whose policies are not in the store yet is reported as not checked.

Each claim is one function of a :class:`Measured` (the study's means, intervals and convergence
measures) that returns whether it holds and what was measured; :data:`CLAIMS` lists them in the
order the tables show them, with the metric each is checked on and the learners it needs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from uavbls.report.analysis import LEVELS, METRICS, OBJECTIVE, Policy, median_reach

ENERGY_COMPARABLE = 0.05  # "comparable energy": within 5 % of each other's mean
FIG2_LEARNERS = frozenset({"sac_pp", "sac", "tqc", "td3", "ppo"})  # the paper's five learners


@dataclass
class Measured:
    """What the claims are checked against: the learners' and baselines' means, their intervals
    (``stats``) and the convergence measures (``speed``)."""

    learned: dict[str, Policy]
    fixed: dict[str, Policy]
    stats: dict[str, Any]
    speed: dict[str, Any]

    def __post_init__(self) -> None:
        self.means = {
            pid: {k: self.stats["means"][pid][k]["estimate"] for k in METRICS} for pid in (*self.learned, *self.fixed)
        }

    def label(self, pid: str) -> str:
        return (self.learned | self.fixed)[pid].label

    def ranked(self, key: str, reverse: bool = True) -> list[str]:
        """The learners by their mean of ``key``, highest first (``reverse=False``: lowest first)."""
        return sorted(self.learned, key=lambda pid: self.means[pid][key], reverse=reverse)

    def overlap(self, a: str, b: str, key: str) -> bool:
        """Whether the 95 % intervals of a's and b's means of ``key`` overlap."""
        (a_low, a_high), (b_low, b_high) = (
            (m.get("low", m["estimate"]), m.get("high", m["estimate"]))
            for m in (self.stats["means"][a][key], self.stats["means"][b][key])
        )
        return a_low <= b_high and b_low <= a_high

    def fmt(self, pid: str, key: str) -> str:
        """A policy's mean of ``key`` in words, with its unit."""
        value = self.means[pid][key]
        if key == "data_bits":
            return f"{self.label(pid)} {value * 1e-6:.1f} Mbit"
        if key == "energy_J":
            return f"{self.label(pid)} {value / 1e3:.2f} kJ"
        return f"{self.label(pid)} {value:.{1 if key == OBJECTIVE else 3}f}"


Check = Callable[[Measured], tuple[bool, str]]


def highest(key: str) -> Check:
    """SAC-PP has the highest mean of ``key`` among the learners."""

    def check(m: Measured) -> tuple[bool, str]:
        order = m.ranked(key)
        text = ", ".join(m.fmt(pid, key) for pid in order)
        if len(order) > 1 and m.overlap(order[0], order[1], key):
            text += f" ({m.label(order[0])}'s and {m.label(order[1])}'s 95 % intervals overlap)"
        return order[0] == "sac_pp", text

    return check


def beats_every_baseline(m: Measured) -> tuple[bool, str]:
    best = max(m.fixed, key=lambda pid: m.means[pid][OBJECTIVE])
    return m.means["sac_pp"][OBJECTIVE] > m.means[best][OBJECTIVE], (
        f"{m.fmt('sac_pp', OBJECTIVE)} against the best non-learning {m.fmt(best, OBJECTIVE)}"
    )


def most_stable(m: Measured) -> tuple[bool, str]:
    spread = {pid: e["seed_std"] for pid, e in m.speed["policies"].items() if e["seed_std"] is not None}
    order = sorted(spread, key=spread.get)
    return bool(order) and order[0] == "sac_pp", "std of the held-out reward across seeds: " + ", ".join(
        f"{m.label(pid)} {spread[pid]:.1f}" for pid in order
    )


def td3_and_ppo_lowest(key: str) -> Check:
    """TD3 and PPO are the two lowest learners on ``key``."""

    def check(m: Measured) -> tuple[bool, str]:
        order = m.ranked(key, reverse=False)
        return set(order[:2]) == {"td3", "ppo"}, "lowest two: " + ", ".join(m.fmt(pid, key) for pid in order[:2])

    return check


def comparable_energy(m: Measured) -> tuple[bool, str]:
    mine = m.means["sac_pp"]["energy_J"]
    gaps = {pid: m.means[pid]["energy_J"] / mine - 1 for pid in ("sac", "tqc")}
    return all(abs(g) <= ENERGY_COMPARABLE for g in gaps.values()), ", ".join(
        f"{m.label(pid)} {g:+.1%} against SAC-PP's {mine / 1e3:.2f} kJ" for pid, g in gaps.items()
    )


def ppo_least_energy_less_data(m: Measured) -> tuple[bool, str]:
    order = m.ranked("energy_J", reverse=False)
    trade = m.means["ppo"]["data_bits"] < m.means["sac_pp"]["data_bits"]
    return order[0] == "ppo" and trade, ", ".join(m.fmt(pid, "energy_J") for pid in order) + (
        f"; PPO's data {m.means['ppo']['data_bits'] * 1e-6:.1f} against SAC-PP's "
        f"{m.means['sac_pp']['data_bits'] * 1e-6:.1f} Mbit"
    )


def sac_and_tqc_fairer(m: Measured) -> tuple[bool, str]:
    low = max(m.means["td3"]["fairness"], m.means["ppo"]["fairness"])
    return min(m.means["sac"]["fairness"], m.means["tqc"]["fairness"]) > low, ", ".join(
        m.fmt(pid, "fairness") for pid in ("sac", "tqc", "td3", "ppo")
    )


def converges_faster(pid: str, than: str = "sac") -> Check:
    """``pid`` reaches every reference level in fewer frames than ``than``, with a larger AUC."""

    def check(m: Measured) -> tuple[bool, str]:
        mine, theirs = m.speed["policies"][pid], m.speed["policies"][than]
        text, quicker = [], True
        for level, name in LEVELS.items():
            a, b = median_reach(mine[f"frames_to_{level}"]), median_reach(theirs[f"frames_to_{level}"])
            quicker &= a < b  # both never reaching it shows no acceleration
            text.append(f"frames to {name}: {m.label(pid)} {a:.0f}, {m.label(than)} {b:.0f}")
        auc_a, auc_b = np.mean(mine.get("auc") or [np.nan]), np.mean(theirs.get("auc") or [np.nan])
        text.append(f"AUC {auc_a:+.1f} against {auc_b:+.1f}")
        return bool(quicker and auc_a > auc_b), "; ".join(text)

    return check


def improves_sac(pid: str) -> Check:
    """SAC with one of SAC-PP's parts (``pid``) scores above SAC."""

    def check(m: Measured) -> tuple[bool, str]:
        gain = m.means[pid][OBJECTIVE] - m.means["sac"][OBJECTIVE]
        text = f"{m.fmt(pid, OBJECTIVE)} against {m.fmt('sac', OBJECTIVE)} ({gain:+.1f})"
        if m.overlap(pid, "sac", OBJECTIVE):
            text += "; the 95 % intervals overlap"
        return gain > 0, text

    return check


@dataclass(frozen=True)
class Claim:
    text: str  # what the paper says (or, marked so, what we ask beside it)
    metric: str  # the metric it is checked on
    needs: frozenset[str]  # the learners whose records it needs
    check: Check


CLAIMS: list[Claim] = [
    *(
        Claim(f"SAC-PP has the highest {what} of the learning policies", metric, FIG2_LEARNERS, highest(key))
        for key, what, metric in (
            (OBJECTIVE, "episode reward", "eval/episode_reward"),
            ("data_bits", "data collected", "eval/data_bits"),
            ("fairness", "fairness", "eval/fairness"),
        )
    ),
    Claim(
        "(not a claim of the paper) SAC-PP scores above every non-learning policy here, the planner included",
        "eval/episode_reward",
        frozenset({"sac_pp"}),
        beats_every_baseline,
    ),
    Claim(
        "SAC-PP is the most stable learner (smallest spread across seeds)",
        "seed std of eval/episode_reward",
        FIG2_LEARNERS,
        most_stable,
    ),
    Claim(
        "TD3 and PPO collect the least data (perform weakest)",
        "eval/data_bits",
        FIG2_LEARNERS,
        td3_and_ppo_lowest("data_bits"),
    ),
    Claim(
        f"SAC-PP's energy is comparable to SAC's and TQC's (within {ENERGY_COMPARABLE:.0%})",
        "eval/energy_J",
        frozenset({"sac_pp", "sac", "tqc"}),
        comparable_energy,
    ),
    Claim(
        "PPO uses the least UAV energy but collects less data than SAC-PP",
        "eval/energy_J, eval/data_bits",
        FIG2_LEARNERS,
        ppo_least_energy_less_data,
    ),
    Claim(
        "SAC and TQC keep higher fairness than TD3 and PPO",
        "eval/fairness",
        frozenset({"sac", "tqc", "td3", "ppo"}),
        sac_and_tqc_fairer,
    ),
    Claim("TD3 and PPO have the lowest fairness", "eval/fairness", FIG2_LEARNERS, td3_and_ppo_lowest("fairness")),
    Claim(
        "PER and the Performer accelerate convergence (SAC-PP reaches each level in fewer frames than SAC, larger AUC)",
        "frames to the Greedy and Tour levels, AUC",
        frozenset({"sac_pp", "sac"}),
        converges_faster("sac_pp"),
    ),
    *(
        Claim(
            f"{part} alone improves SAC (SAC + it above SAC)",
            "eval/episode_reward",
            frozenset({pid, "sac"}),
            improves_sac(pid),
        )
        for part, pid in (("PER", "sac_per"), ("the Performer", "sac_performer"))
    ),
]


def paper_claims(policies: list[Policy], stats: dict[str, Any], speed: dict[str, Any]) -> list[dict[str, Any]]:
    """Each claim of :data:`CLAIMS`: what was measured here and whether it holds."""
    learned = {p.id: p for p in policies if p.kind == "learning"}
    measured = Measured(learned, {p.id: p for p in policies if p.kind == "baseline"}, stats, speed)
    claims = []
    for claim in CLAIMS:
        if not claim.needs <= set(learned):
            missing = sorted(claim.needs - set(learned))
            claims.append(
                {
                    "claim": claim.text,
                    "metric": claim.metric,
                    "holds": None,
                    "measured": f"not checked: {missing} not in the store",
                }
            )
            continue
        holds, text = claim.check(measured)
        claims.append({"claim": claim.text, "metric": claim.metric, "holds": bool(holds), "measured": text})
    return claims


def claims_table(claims: list[dict[str, Any]]) -> list[str]:
    lines = ["| the paper says | on | here | measured (means over runs and episodes) |", "|---|---|---|---|"]
    for c in claims:
        verdict = {True: "holds", False: "does not hold", None: "not checked"}[c["holds"]]
        lines.append(f"| {c['claim']} | {c['metric']} | {verdict} | {c['measured']} |")
    return [*lines, ""]
