"""Zero-shot transfer: token policies trained at one number of sensors on random layouts,
evaluated at other numbers of sensors and area sizes, next to the Tour, Greedy at full power and
a policy trained at that number; and a fixed-layout policy on new layouts (how much a one-map
policy overfits).

``python -m experiments.transfer_study [--algo sac_pp] [--budget-s 600] [--seeds 0 1] [--parallel 2]``

Training (each a fresh process through ``uavbls.train.Training``, ``train.max_wall_s`` = budget,
one torch thread, ``--parallel`` at once, run folders kept under ``--work-dir`` so a restarted
study reuses finished runs):
- ``tokens_n<N>``: ``model.actor=performer model.tokens=sensors model.critic=set env.layout=resample``
  at ``env.n_sensors=N`` for N in ``--train-n`` (the first is the transfer source, by default 20),
  with batches of 256 (``TOKEN_UPDATES``);
- ``flat_fixed``: the default flat policy on the default fixed layout, at the source N.
Evaluation (``uavbls.evaluate.evaluate_run``, the CLI's code, on held-out episode seeds, so on
layouts never seen in training): every token policy of the source N at each ``--eval-n`` and
``--areas`` (square side, m) on resampled layouts; each ``tokens_n<N>`` at its own N; the flat
policy on resampled layouts of its N and area. The references come from each evaluation's own
report, on the same episodes. Prints the training runs' frames and updates and the transfer
table, writes JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

OBJECTIVE = "eval/episode_reward"
TOKENS = ["model.actor=performer", "model.tokens=sensors", "model.critic=set", "env.layout=resample"]
# A token update costs about the same per sample at any batch (docs/generalisation.md), so the
# off-policy learners train token runs on batches of 256, 4× the updates of the regime's 1024;
# 32 updates per 1024 frames keep its replay ratio (each transition sampled ≈ 8 times).
TOKEN_UPDATES = ["algo.batch_size=256", "algo.utd_ratio=0.03125"]


def train(run_dir: Path, overrides: list[str], seed: int, budget_s: float) -> str:
    """Train one run into ``run_dir``; returns the folder. A finished run is reused only when it
    was trained with these overrides, seed and budget (``study_run.json``), so a study with other
    settings in the same ``--work-dir`` retrains instead of mixing runs."""
    from experiments.learning_curves import compose_run
    from uavbls.train import Training

    settings = {"overrides": overrides, "seed": seed, "budget_s": budget_s}
    record = run_dir / "study_run.json"
    if (run_dir / "eval_summary.json").exists() and record.exists() and json.loads(record.read_text()) == settings:
        return str(run_dir)
    cfg = compose_run(
        [*overrides, f"seed={seed}", f"train.max_wall_s={budget_s}", "threads=1", "train.total_frames=1_000_000_000"]
    )
    cfg.overwrite = True  # a run cut short, or trained with other settings, starts again
    Training(cfg, run_dir).run()
    record.write_text(json.dumps(settings) + "\n")
    return str(run_dir)


def evaluate(run_dir: str, env_overrides: dict[str, Any], episodes: int) -> dict[str, Any]:
    from uavbls.config import EvaluateConfig
    from uavbls.evaluate import evaluate_run

    result = evaluate_run(EvaluateConfig(run_dir=run_dir, episodes=episodes), env_overrides)
    references = {label: summary[OBJECTIVE] for label, summary in result["reference_policies"].items()}
    return {
        "policy": result["metrics"][OBJECTIVE],
        "fairness": result["metrics"]["eval/fairness"],
        "per_episode": result["per_episode"]["episode_reward"],
        **references,
    }


def training_record(run_dir: Path) -> dict[str, Any]:
    """What one training run did: frames, updates, seconds, what stopped it, and its own
    held-out evaluation (on the layouts of its training config)."""
    summary = json.loads((run_dir / "eval_summary.json").read_text())
    return {
        "frames": summary["frames"],
        "updates": summary["updates"],
        "wall_time_s": summary["wall_time_s"],
        "stopped": summary["stopped"],
        "eval_reward": summary["metrics"][OBJECTIVE],
    }


def commit() -> str:
    """The checkout's commit, with a mark when it has uncommitted changes."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True)
    return head + ("+changes" if dirty.stdout.strip() else "")


def area_overrides(side_m: float) -> dict[str, Any]:
    return {"env.area.size_x_m": side_m, "env.area.size_y_m": side_m}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", default="sac_pp")
    parser.add_argument("--train-n", type=int, nargs="+", default=[20, 5, 10, 30, 50])
    parser.add_argument("--eval-n", type=int, nargs="+", default=[5, 10, 20, 30, 50])
    parser.add_argument("--areas", type=float, nargs="+", default=[400.0, 600.0], help="square area sides [m]")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--budget-s", type=float, default=600.0)
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--work-dir", type=Path, default=Path("outputs/transfer_study"))
    parser.add_argument("--out", type=Path, default=Path("experiments/results/transfer_study.json"))
    parser.add_argument("--quick", action="store_true", help="a smoke run: tiny scenario and budget, one seed")
    parser.add_argument("--report", action="store_true", help="only print the table and draw the figure of --out")
    args = parser.parse_args()
    if args.report:
        report(json.loads(args.out.read_text()), args.out.with_suffix(".png"))
        return
    common, token_updates = [f"algo={args.algo}"], TOKEN_UPDATES
    if args.quick:
        args.train_n, args.eval_n, args.areas, args.seeds = [4, 6], [4, 6], [400.0, 500.0], [0]
        args.budget_s, args.episodes = 5.0, 2
        common += ["env.horizon_slots=20", "train.n_envs=8", "algo.frames_per_batch=32", "algo.batch_size=32"]
        common += ["algo.init_random_frames=64", "train.eval_every_frames=256", "eval.episodes=2"]
        common += ["model.d_model=16", "model.n_features=8", "replay.capacity=10000"]
        token_updates = ["algo.batch_size=16", "algo.utd_ratio=0.0625"]
    from uavbls.algos import get_algorithm

    if not get_algorithm(args.algo).uses_replay:
        token_updates = []  # PPO has minibatches, not replayed batches
    source = args.train_n[0]
    runs: dict[str, tuple[list[str], int]] = {}
    for seed in args.seeds:
        for n in args.train_n:
            runs[f"tokens_n{n}/s{seed}"] = ([*common, *TOKENS, *token_updates, f"env.n_sensors={n}"], seed)
        runs[f"flat_fixed/s{seed}"] = ([*common, f"env.n_sensors={source}"], seed)
    start, trained_at = time.time(), commit()
    with ProcessPoolExecutor(args.parallel, mp_context=get_context("spawn"), max_tasks_per_child=1) as pool:
        futures = {
            name: pool.submit(train, args.work_dir / name.replace("/", "_"), overrides, seed, args.budget_s)
            for name, (overrides, seed) in runs.items()
        }
        folders = {name: future.result() for name, future in futures.items()}
    results: dict[str, Any] = {
        "command": " ".join(["python -m experiments.transfer_study", *sys.argv[1:]]),
        "commit": trained_at,
        "train_s": time.time() - start,
        "budget_s": args.budget_s,
        "runs": {name: training_record(Path(folder)) for name, folder in folders.items()},
        "rows": [],
    }
    for seed in args.seeds:
        for n in args.eval_n:
            for side in args.areas:
                overrides = {"env.n_sensors": n, "env.layout": "resample", **area_overrides(side)}
                row = {"seed": seed, "eval_n": n, "area_m": side, "trained": f"tokens_n{source}"}
                row.update(evaluate(folders[f"tokens_n{source}/s{seed}"], overrides, args.episodes))
                own = f"tokens_n{n}/s{seed}"
                if own in folders and side == args.areas[0]:
                    row["trained_at_this_n"] = evaluate(folders[own], overrides, args.episodes)["policy"]
                results["rows"].append(row)
        flat = {"env.layout": "resample", **area_overrides(args.areas[0])}
        row = {"seed": seed, "eval_n": source, "area_m": args.areas[0], "trained": "flat_fixed"}
        results["rows"].append({**row, **evaluate(folders[f"flat_fixed/s{seed}"], flat, args.episodes)})
        fixed = evaluate(folders[f"flat_fixed/s{seed}"], {}, args.episodes)["policy"]
        results["rows"][-1]["on_its_training_layout"] = fixed
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {args.out}")
    report(results, args.out.with_suffix(".png"))


def interval(rows: list[dict[str, Any]], key: str = "per_episode") -> str:
    """Mean over seeds and episodes with its 95 % interval (runs, then episodes resampled)."""
    from uavbls.stats import hierarchical_bootstrap_ci

    scores = [r[key] for r in rows if key in r]
    if not scores:
        return "—"
    ci = hierarchical_bootstrap_ci(np.asarray(scores), rng=0)
    return f"{ci.estimate:+.1f} [{ci.low:+.1f}, {ci.high:+.1f}]"


def report(results: dict[str, Any], figure: Path) -> None:
    """The study's table (printed, markdown) and its figure, from the JSON record."""
    rows = results["rows"]
    print("| training run | frames | updates | seconds | stopped by | its own held-out evaluation |")
    print("|---|---:|---:|---:|---|---:|")
    for name, run in sorted(results.get("runs", {}).items()):
        print(
            f"| {name} | {run['frames']} | {run['updates']} | {run['wall_time_s']:.0f} | {run['stopped']} "
            f"| {run['eval_reward']:+.1f} |"
        )
    print()
    print(
        "| trained | eval N | area (m) | policy (95 % CI over seeds and episodes) | trained at this N "
        "| on its training layout | Tour | Greedy P_max | random |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    keys = sorted({(r["trained"], r["eval_n"], r["area_m"]) for r in rows})
    for trained, n, side in keys:
        mine = [r for r in rows if (r["trained"], r["eval_n"], r["area_m"]) == (trained, n, side)]

        def mean(key: str, mine: list[dict[str, Any]] = mine) -> str:
            values = [r[key] for r in mine if key in r]
            return f"{statistics.mean(values):+.1f}" if values else "—"

        print(
            f"| {trained} | {n} | {side:.0f} | {interval(mine)} | {mean('trained_at_this_n')} "
            f"| {mean('on_its_training_layout')} | {mean('tour')} | {mean('greedy_full')} | {mean('random')} |"
        )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    token_rows = [r for r in rows if r["trained"].startswith("tokens")]
    areas = sorted({r["area_m"] for r in token_rows})
    fig, axes = plt.subplots(1, len(areas), figsize=(5.2 * len(areas), 4), squeeze=False, sharey=True)
    for ax, side in zip(axes[0], areas):
        at = [r for r in token_rows if r["area_m"] == side]
        ns = sorted({r["eval_n"] for r in at})

        def series(key: str, at: list[dict[str, Any]] = at, ns: list[int] = ns) -> list[float]:
            return [
                statistics.mean(r[key] for r in at if r["eval_n"] == n and key in r)
                if any(key in r for r in at if r["eval_n"] == n)
                else np.nan
                for n in ns
            ]

        policy = series("policy")
        spread = [[r["policy"] for r in at if r["eval_n"] == n] for n in ns]
        ax.errorbar(
            ns,
            policy,
            yerr=[[p - min(v) for p, v in zip(policy, spread)], [max(v) - p for p, v in zip(policy, spread)]],
            marker="o",
            capsize=3,
            label=f"{at[0]['trained']} (mean, range over seeds)",
        )
        ax.plot(ns, series("trained_at_this_n"), "s--", label="trained at this N")
        for key, label, style in (
            ("tour", "Tour", "k-"),
            ("greedy_full", "Greedy (P_max)", "k:"),
            ("random", "random", "k-."),
        ):
            ax.plot(ns, series(key), style, lw=1, label=label)
        ax.set_title(f"area {side:.0f} m × {side:.0f} m, new layouts", fontsize=9)
        ax.set_xlabel("sensors N at evaluation")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("held-out episode reward")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(figure, dpi=120)
    plt.close(fig)
    print(f"wrote {figure}")


if __name__ == "__main__":
    main()
