"""Tune the model-predictive planner (``uavbls.policies.planner``) honestly, then score it.

``python -m experiments.tune_mpc [--out experiments/results/tune_mpc.json]``

1. **Sweep**, on tuning episodes that no reported number uses (the default scenario, 8 episodes
   of seed 555): one setting at a time around a small base plan, then every change that helped
   alone combined (and with twice the samples), every run's reward, seconds and simulated slots
   per decision recorded: 13 runs in all. The best is the setting a user should start from.
2. **Score** it on the README's 8 held-out episodes (seed 1 000 003, the default env) next to
   the Tour, Greedy at full power, the README's trained policy (its committed summary) and the
   hindsight planner (the same settings, planning on the episodes' true arrivals and fading),
   and on one held-out scenario (40 sensors in the same area).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from uavbls.envs import EnvConfig, UavBlsEnv
from uavbls.policies.planner import MpcConfig
from uavbls.policies.registry import make_baseline
from uavbls.policies.scoring import collected_share, evaluate, reward_upper_bound
from uavbls.training.benchmarking import machine_info

REPO = Path(__file__).resolve().parents[1]
TUNING_SEED, README_SEED, EPISODES = 555, 1_000_003, 8
BASE = {"horizon": 10, "samples": 16, "iterations": 1, "tail": 0}
SWEEP = [
    {},
    {"horizon": 20},
    {"samples": 32},
    {"iterations": 2},
    {"noise_std": 0.15},
    {"noise_std": 0.5},
    {"noise_smoothing": 0.5},
    {"noise_smoothing": 0.95},
    {"tail": 10},
    {"method": "mppi"},
    {"seed_policy": None},
]


def score(env: UavBlsEnv, policy, seed: int) -> dict[str, Any]:
    start = time.perf_counter()
    summary, per_episode, _ = evaluate(env, policy, seed=seed)
    out = {
        "reward": summary["eval/episode_reward"],
        "data_Mbit": summary["eval/data_bits"] / 1e6,
        "energy_kJ": summary["eval/energy_J"] / 1e3,
        "fairness": summary["eval/fairness"],
        "collected_share": collected_share(summary),
        "per_episode": per_episode["episode_reward"],
        "bound": float(reward_upper_bound(env.config, torch.tensor(per_episode["generated_bits"])).mean()),
        "seconds": time.perf_counter() - start,
    }
    if hasattr(policy, "compute"):
        out["compute"] = policy.compute()
    return out


def line(name: str, r: dict[str, Any]) -> str:
    compute = r.get("compute", {})
    extra = f" | {compute['seconds_per_decision']:.3f} | {compute['slots_per_decision']:.0f}" if compute else " | — | —"
    return (
        f"| {name} | {r['reward']:+.1f} | {r['data_Mbit']:.1f} | {r['energy_kJ']:.2f} | {r['fairness']:.3f} | "
        f"{100 * r['collected_share']:.1f} % | {r['bound']:.0f}{extra} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "experiments" / "results" / "tune_mpc.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env = UavBlsEnv(EnvConfig(), batch_size=EPISODES, seed=0)
    header = "| policy | reward | data [Mbit] | energy [kJ] | fairness | collected | bound | s / decision | slots / decision |"
    rule = "|---|---:|---:|---:|---:|---:|---:|---:|---:|"
    sweep = []
    print(f"sweep on the tuning episodes (seed {TUNING_SEED}), around {BASE}:\n{header}\n{rule}")
    for change in SWEEP:
        settings = {**BASE, **change}
        result = score(env, make_baseline("mpc", env, **settings), TUNING_SEED)
        sweep.append({"settings": settings, **result})
        print(line(json.dumps(change) if change else "base", result), flush=True)
    # Then every change that helped alone, combined, and the combination twice as wide.
    base_reward = sweep[0]["reward"]
    helped = {
        k: v for r, change in zip(sweep, SWEEP) if change and r["reward"] > base_reward for k, v in change.items()
    }
    for combined in ({**BASE, **helped}, {**BASE, **helped, "samples": 2 * helped.get("samples", BASE["samples"])}):
        result = score(env, make_baseline("mpc", env, **combined), TUNING_SEED)
        sweep.append({"settings": combined, **result})
        print(
            line("combined " + json.dumps({k: v for k, v in combined.items() if BASE.get(k) != v}), result), flush=True
        )
    best = max(sweep, key=lambda r: r["reward"])["settings"]
    print(f"\nchosen: {best}")
    readme = json.loads((REPO / "docs" / "figures" / "readme_run" / "eval_summary.json").read_text())
    scenarios = {
        "readme": (EnvConfig(), README_SEED),
        "n_sensors=40": (EnvConfig(n_sensors=40), README_SEED),
    }
    scored: dict[str, Any] = {}
    for scenario, (config, seed) in scenarios.items():
        here = UavBlsEnv(config, batch_size=EPISODES, seed=0)
        rows = {
            "mpc": score(here, make_baseline("mpc", here, **best), seed),
            "mpc hindsight": score(here, make_baseline("mpc", here, **best, hindsight=True), seed),
            "tour": score(here, make_baseline("tour", here), seed),
            "greedy_full": score(here, make_baseline("greedy", here, power="full"), seed),
        }
        scored[scenario] = rows
        print(f"\n{scenario} (seed {seed}, {EPISODES} episodes):\n{header}\n{rule}")
        for name, r in rows.items():
            print(line(name, r))
        if scenario == "readme":
            m = readme["metrics"]
            print(
                f"| README's SAC-PP (committed) | {m['eval/episode_reward']:+.1f} | {m['eval/data_bits'] / 1e6:.1f} | "
                f"{m['eval/energy_J'] / 1e3:.2f} | {m['eval/fairness']:.3f} | "
                f"{100 * m['eval/data_bits'] / m['eval/generated_bits']:.1f} % | — | — | — |"
            )
    record = {
        "benchmark": "tune_mpc",
        "command": "python -m experiments.tune_mpc",
        "machine": machine_info("cpu"),
        "base": BASE,
        "defaults": asdict(MpcConfig()),
        "sweep": sweep,
        "chosen": best,
        "scored": scored,
        "readme_policy": readme["metrics"],
    }
    args.out.write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
