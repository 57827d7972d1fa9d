"""Time to quality: training wall seconds until the deterministic evaluation on the held-out
episodes first reaches Greedy at full power and the planned Tour, for each of our five learners in
its ``regime=parallel`` settings, next to Stable-Baselines3's SAC and PPO on the Gymnasium view.

``python -m experiments.bench_quality [--budget-s 300] [--parallel 2] [--launcher joblib] [--work-dir DIR] [--learners ...] [--out FILE]``
(``--quick``: 8-second budgets, a smoke run)

**One search, the same for every learner.** Each learner (ours and SB3's) gets the same grid of
``GRID`` points (today the observation: the paper's state or ``rich``), each trained once on
seed 0 for ``--budget-s`` wall seconds of training; the point with the best *plateau* (the mean of
the last ``PLATEAU_POINTS`` evaluations, robust to the ±50 swings between evaluations) is then
trained on ``--seeds`` (1 and 2 by default), and the learner's time-to-quality row is taken over
seed 0's run of that point and those seeds: three seeds in all. Seed 0 chose the point, for every
learner alike; the per-seed numbers are in the JSON.

**Protocol.** Every run evaluates deterministically on the same ``eval.episodes`` = 16 held-out
episodes of its seed (``seed + eval.seed_offset``), with the clock paused while it evaluates,
and is compared with Greedy at full power and the Tour evaluated on those same episodes.
- Ours: ``uavbls.training.loop.Training`` (the CLI's pipeline) with ``train.max_wall_s`` = budget, every
  ``train.eval_every_frames`` of the regime; ``uavbls.training.benchmarking.run_trial`` records the curve.
- SB3: its defaults (``SAC("MlpPolicy", env)``: one env, one 256-sample update per step, 256×256
  networks; ``PPO("MlpPolicy", ...)`` on ``make_vec_env(n_envs=8)``: 2048-step rollouts, 10
  epochs of 64), on ``gymnasium.make("uavbls/UavBls-v0", config=<the same env config>)``,
  evaluated every ``--sb3-eval-every-s`` seconds of training with its deterministic policy
  (``policy._predict``, squashed or clipped into the action box as ``predict`` does).
Each run is a fresh process (``python -m experiments.bench_quality --trial <learner/point/seed>``,
as a fresh ``python -m uavbls.train`` would be), ``threads=1`` (our default), dispatched by
Hydra's ``--launcher`` (``uavbls.study.launch``: ``joblib`` with ``--parallel`` lanes by default; on the
2-core CPU that is one core per run, the same for every learner). Each trial writes its own JSON
into ``--work-dir`` as it ends; the results file is rebuilt from them after every dispatch and
read back at start, so an interrupted benchmark keeps what it measured and runs only what is
missing.

Needs ``pip install -e ".[bench]"`` (Stable-Baselines3).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import time
from pathlib import Path
from typing import Any

from uavbls.study.launch import LAUNCHERS

OBJECTIVE = "eval/episode_reward"
OURS = ("sac_pp", "sac", "td3", "tqc", "ppo")
SB3_LEARNERS = ("sb3_sac", "sb3_ppo")
# The grid every learner is tuned over, as overrides of our config (SB3 gets the same env config).
GRID: dict[str, list[str]] = {"paper": ["env.observation=paper"], "rich": ["env.observation=rich"]}
PLATEAU_POINTS = 3
COMMON = [
    "eval.episodes=16",
    "threads=1",
    "train.total_frames=1_000_000_000",  # the wall budget ends every run
    "train.checkpoint_every_frames=1_000_000_000",
    "train.checkpoint_replay=false",
]


def plateau(curve: list[dict[str, float]]) -> float:
    """The mean objective of the last ``PLATEAU_POINTS`` evaluations of a curve."""
    tail = [p[OBJECTIVE] for p in curve[-PLATEAU_POINTS:]]
    return sum(tail) / len(tail) if tail else float("-inf")


# ---------------------------------------------------------------------------------------- runs
def run_ours(learner: str, point: str, seed: int, budget_s: float) -> dict[str, Any]:
    from uavbls.training.benchmarking import run_trial

    overrides = [f"algo={learner}", *GRID[point], *COMMON]
    return run_trial(f"{learner}/{point}", overrides, seed, budget_s)


def run_sb3(learner: str, point: str, seed: int, budget_s: float, eval_every_s: float) -> dict[str, Any]:
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from uavbls.config.compose import compose_train_config
    from uavbls.config.schema import to_config
    from uavbls.policies.scoring import evaluate, reference_summaries
    from uavbls.training.benchmarking import TRIAL_DEFAULTS, first_time_reaching
    from uavbls.training.builders import make_env, resolve_choices
    from uavbls.training.sb3 import Clock, sb3_eval_policy, sb3_model

    torch.set_num_threads(1)
    # Our config with an MLP actor gives the env config and the evaluation episodes SB3 is held to.
    config = to_config(
        compose_train_config([*TRIAL_DEFAULTS, "algo=sac", "model.actor=mlp", *GRID[point], *COMMON, f"seed={seed}"])
    )
    eval_env = make_env(config, resolve_choices(config), batch_size=config.eval.episodes, device="cpu", seed=seed)
    eval_seed = seed + config.eval.seed_offset
    model = sb3_model(learner, config.env, seed)
    policy = sb3_eval_policy(model)
    assert model.observation_space.shape[-1] == eval_env.observation_spec["observation"].shape[-1]

    curve: list[dict[str, float]] = []
    clock = Clock()

    def evaluation() -> dict[str, float]:
        resume = clock.pause()
        metrics = evaluate(eval_env, policy, seed=eval_seed)[0]
        counters = {"wall_s": clock.seconds(), "frames": model.num_timesteps, "updates": model._n_updates}
        curve.append({**counters, **{k: v for k, v in metrics.items() if not k.endswith("_std")}})
        print(f"  {learner}/{point} seed {seed}: {curve[-1]['wall_s']:.0f} s {metrics[OBJECTIVE]:+.1f}", flush=True)
        resume()
        return metrics

    class Watch(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_eval = eval_every_s

        def _on_step(self) -> bool:
            seconds = clock.seconds()
            if seconds >= self.next_eval or seconds >= budget_s:
                self.next_eval += eval_every_s
                evaluation()
            return clock.seconds() < budget_s

    start = time.perf_counter()
    model.learn(total_timesteps=10**12, callback=Watch())
    final = evaluation() if not curve or curve[-1]["frames"] != model.num_timesteps else curve[-1]
    references = reference_summaries(eval_env, seed=eval_seed)
    record: dict[str, Any] = {
        "trial": f"{learner}/{point}",
        "overrides": GRID[point],
        "seed": seed,
        "frames": model.num_timesteps,
        "updates": model._n_updates,
        "total_s": time.perf_counter() - start,
        "final": final,
        "curve": curve,
        "references": {k: v[OBJECTIVE] for k, v in references.items()},
        "sb3": {"class": type(model).__name__, "n_envs": model.n_envs, "defaults": True},
    }
    for label in ("greedy_full", "tour"):
        record[f"time_to_{label}_s"] = first_time_reaching(curve, record["references"][label])
    return record


def run_job(learner: str, point: str, seed: int, budget_s: float, sb3_eval_every_s: float) -> dict[str, Any]:
    if learner in SB3_LEARNERS:
        return run_sb3(learner, point, seed, budget_s, sb3_eval_every_s)
    return run_ours(learner, point, seed, budget_s)


# ---------------------------------------------------------------------------------------- table
def chosen_point(runs: dict[str, dict[str, Any]], learner: str, points: list[str]) -> str | None:
    """The grid point whose seed-0 run has the best plateau, once every point has run."""
    scores = {p: runs.get(key(learner, p, 0)) for p in points}
    if any(r is None for r in scores.values()):
        return None
    return max(points, key=lambda p: plateau(scores[p]["curve"]))


def parse_key(trial: str) -> tuple[str, str, int]:
    """``learner/point/seed`` → its parts, checked."""
    parts = trial.split("/")
    if len(parts) != 3 or parts[0] not in (*OURS, *SB3_LEARNERS) or parts[1] not in GRID or not parts[2].isdigit():
        raise ValueError(f"--trial {trial!r} is invalid: write learner/point/seed, e.g. sac_pp/rich/0")
    return parts[0], parts[1], int(parts[2])


def trial_file(work_dir: Path, trial: str, budget_s: float) -> Path:
    """Where a trial's job writes its record: a folder per budget, so a trial of another budget
    (an earlier ``--quick`` run, say) is never taken for this one."""
    return work_dir / "trials" / f"budget-{budget_s:g}s" / f"{trial.replace('/', '-')}.json"


def key(learner: str, point: str, seed: int) -> str:
    return f"{learner}/{point}/{seed}"


def learner_rows(results: dict[str, Any], seeds: list[int]) -> list[dict[str, Any]]:
    rows = []
    points = results["points"]
    for learner in results["learners"]:
        point = chosen_point(results["runs"], learner, points)
        if point is None:
            continue
        runs = [results["runs"][k] for s in [0, *seeds] if (k := key(learner, point, s)) in results["runs"]]
        row: dict[str, Any] = {"learner": learner, "point": point, "seeds": [r["seed"] for r in runs]}
        row["grid_plateaus"] = {p: plateau(results["runs"][key(learner, p, 0)]["curve"]) for p in points}
        for label in ("greedy_full", "tour"):
            times = [r[f"time_to_{label}_s"] for r in runs]
            reached = [t for t in times if t is not None]
            row[f"{label}_reached"] = len(reached)
            row[f"{label}_median_s"] = statistics.median(reached) if len(reached) == len(runs) else None
            row[f"{label}_times_s"] = times
        row["plateaus"] = [plateau(r["curve"]) for r in runs]
        row["references"] = {
            label: statistics.mean(r["references"][label] for r in runs) for label in ("greedy_full", "tour", "random")
        }
        row["frames"] = [r["frames"] for r in runs]
        rows.append(row)
    return rows


def format_table(rows: list[dict[str, Any]], budget_s: float) -> str:
    def times(values: list[float | None]) -> str:
        return ", ".join(f"{t:.0f}" if t is not None else f">{budget_s:.0f}" for t in values)

    lines = [
        "| learner | chosen point (seed-0 plateau of each point) | plateau per seed | "
        "reached Greedy | s to Greedy (per seed) | reached Tour | s to Tour (per seed) |",
        "|---|---|---|---:|---|---:|---|",
    ]
    for row in rows:
        grid = ", ".join(f"{p} {v:+.0f}" for p, v in row["grid_plateaus"].items())
        n = len(row["seeds"])
        lines.append(
            f"| {row['learner']} | {row['point']} ({grid}) | {', '.join(f'{v:+.0f}' for v in row['plateaus'])} "
            f"| {row['greedy_full_reached']}/{n} | {times(row['greedy_full_times_s'])} "
            f"| {row['tour_reached']}/{n} | {times(row['tour_times_s'])} |"
        )
    return "\n".join(lines)


def speedups(rows: list[dict[str, Any]], budget_s: float) -> dict[str, Any]:
    """Best of ours against best of SB3 at each threshold: medians where every seed reached it; a
    learner that never reached it counts as > the budget, so its ratio is a lower bound."""
    out: dict[str, Any] = {}

    def best(label: str, names: tuple[str, ...]) -> tuple[float | None, str | None]:
        reached = [(r[f"{label}_median_s"], r["learner"]) for r in rows if r["learner"] in names]
        reached = [c for c in reached if c[0] is not None]
        return min(reached) if reached else (None, None)

    for label in ("greedy_full", "tour"):
        ours_s, ours = best(label, OURS)
        sb3_s, sb3 = best(label, SB3_LEARNERS)
        entry = {"ours": ours, "ours_s": ours_s, "sb3": sb3, "sb3_s": sb3_s}
        if ours_s is not None:
            entry["speedup"] = sb3_s / ours_s if sb3_s is not None else None
            entry["speedup_at_least"] = budget_s / ours_s if sb3_s is None else None
        out[label] = entry
    return out


# ---------------------------------------------------------------------------------------- main
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learners", nargs="+", default=[*OURS, *SB3_LEARNERS], choices=[*OURS, *SB3_LEARNERS])
    parser.add_argument("--seeds", type=int, nargs="*", default=[1, 2], help="seeds after seed 0 chose the grid point")
    parser.add_argument("--points", nargs="+", default=list(GRID), choices=list(GRID), help="the grid points to run")
    parser.add_argument("--budget-s", type=float, default=300.0, help="training wall seconds per run")
    parser.add_argument(
        "--sb3-eval-every-s", type=float, default=20.0, help="SB3: training seconds between evaluations"
    )
    parser.add_argument("--parallel", type=int, default=2, help="joblib lanes: runs at once, each a fresh process")
    parser.add_argument("--launcher", default="joblib", choices=LAUNCHERS, help="the Hydra launcher of the trials")
    parser.add_argument(
        "--work-dir", type=Path, default=Path("outputs/bench_quality"), help="each trial's JSON and log (not in git)"
    )
    parser.add_argument("--trial", help=argparse.SUPPRESS)  # one job of a dispatch: learner/point/seed
    parser.add_argument("--trial-out", type=Path, help=argparse.SUPPRESS)  # where that job writes its record
    parser.add_argument("--out", type=Path, default=Path("experiments/results/bench_quality.json"))
    parser.add_argument("--quick", action="store_true", help="a smoke run: 8 s budgets, seed 1 after seed 0")
    args = parser.parse_args()
    if args.quick:
        args.budget_s, args.seeds, args.sb3_eval_every_s = 8.0, [1], 4.0
    if 0 in args.seeds:
        parser.error("--seeds: seed 0 is the grid's seed; give the others")
    if args.trial is not None:  # a job of the dispatch below: one trial, its record to --trial-out
        try:
            learner, point, seed = parse_key(args.trial)
        except ValueError as error:
            parser.error(str(error))
        if args.trial_out is None:
            parser.error("--trial needs --trial-out, the file its record goes to")
        record = run_job(learner, point, seed, args.budget_s, args.sb3_eval_every_s)
        args.trial_out.parent.mkdir(parents=True, exist_ok=True)
        partial = args.trial_out.with_suffix(".partial")
        partial.write_text(json.dumps(record, indent=1) + "\n")
        partial.replace(args.trial_out)  # whole or absent: a restart never reads half a record
        return

    from uavbls.study.launch import launch, write_call_plan
    from uavbls.training.benchmarking import machine_info, write_json

    results: dict[str, Any] = json.loads(args.out.read_text()) if args.out.exists() else {"runs": {}}
    if results.get("budget_s", args.budget_s) != args.budget_s:
        parser.error(f"{args.out} holds runs of --budget-s {results['budget_s']}: use another --out")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    results.update(
        benchmark="bench_quality",
        commit=commit or "unknown",
        machine=machine_info("cpu"),
        budget_s=args.budget_s,
        grid=GRID,
        points=args.points,
        learners=args.learners,
        seeds=[0, *args.seeds],
        command="python -m experiments.bench_quality "
        + " ".join(
            f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
            for k, v in vars(args).items()
            if k not in ("trial", "trial_out")
        ),
    )

    def pending() -> list[tuple[str, str, int]]:
        jobs = [(learner, p, 0) for learner in args.learners for p in args.points]
        for learner in args.learners:
            if (point := chosen_point(results["runs"], learner, args.points)) is not None:
                jobs += [(learner, point, s) for s in args.seeds]
        return [job for job in jobs if key(*job) not in results["runs"]]

    def collect() -> None:
        """Every finished trial's JSON of the work folder into the results file (a chosen point's
        seeds become pending once its grid is in, hence the loop)."""
        while found := [
            (key(*job), path)
            for job in pending()
            if (path := trial_file(args.work_dir, key(*job), args.budget_s)).exists()
        ]:
            for name, path in found:
                results["runs"][name] = json.loads(path.read_text())
        rows = learner_rows(results, args.seeds)
        results["rows"], results["speedups"] = rows, speedups(rows, args.budget_s)
        write_json(args.out, results)

    # Two dispatches at most: the grid on seed 0, then the chosen point's other seeds.
    collect()
    while jobs := pending():
        names = [key(*job) for job in jobs]
        print("start " + " ".join(names), flush=True)
        calls = {
            name: {
                "module": "experiments.bench_quality",
                "args": [
                    f"--trial={name}",
                    f"--budget-s={args.budget_s}",
                    f"--sb3-eval-every-s={args.sb3_eval_every_s}",
                    f"--trial-out={trial_file(args.work_dir, name, args.budget_s).resolve()}",
                ],
            }
            for name in names
        }
        plan = write_call_plan(args.work_dir.resolve() / "plan.json", args.work_dir.resolve(), calls, threads=1)
        try:
            launch(plan, names, launcher=args.launcher, jobs=args.parallel)
        finally:
            collect()  # what finished is kept, even when another trial failed
        if missing := [name for name in names if name not in results["runs"]]:
            raise SystemExit(f"the launcher returned, but trials {missing} wrote no record in {args.work_dir}")

    print(format_table(results["rows"], args.budget_s))
    print(json.dumps(results["speedups"], indent=1))


if __name__ == "__main__":
    main()
