"""What a Fig. 2 study costs on this machine, measured before it is started.

``python -m experiments.bench_study_cost [--study profile=equal observation=paper] [--frames 153600] [--jobs 2]``

For every learner of the study (its ``algorithms``), seed 0's run exactly as the study plans it
(``uavbls.study.plan.plan_runs``: its overrides, its regime, its evaluation cadence), trained by
``python -m uavbls.train`` for ``--frames`` frames only (``--ppo-frames`` for the on-policy ones), two
at a time as the study runs them, one torch thread each. From each run's own log: seconds of
training per frame after the random warm-up (the learner's steady rate) and seconds per held-out
evaluation. The estimate of the whole study is every run's (rate × its frame budget + its
evaluations × their seconds), summed and divided by the lanes. Writes ``--out`` (JSON) and prints
a table. Seconds depend on the machine and its load: they are an estimate, never a result.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from uavbls.study.plan import compose_fig2, plan_runs
from uavbls.training.benchmarking import machine_info, write_json

REPO = Path(__file__).resolve().parents[1]


def replaced(overrides: list[str], **values: object) -> list[str]:
    keys = {f"train.{k}" if k != "seed" else k: v for k, v in values.items()}
    kept = [o for o in overrides if o.split("=", 1)[0] not in keys]
    return [*kept, *(f"{k}={v}" for k, v in keys.items())]


def measure(overrides: list[str], frames: int, folder: Path) -> dict[str, float]:
    """Train ``frames`` frames of a study's run; its steady seconds per frame and per evaluation."""
    args = replaced(overrides, total_frames=frames, checkpoint_every_frames=10**9, plots="false")
    args = [a for a in args if not a.startswith("logger")] + ["logger=none", f"hydra.run.dir={folder}"]
    env = {"OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled", "PATH": "/usr/bin:/bin"}
    done = subprocess.run(
        [sys.executable, "-m", "uavbls.train", *args], cwd=REPO, capture_output=True, text=True, env=env
    )
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed: {done.stderr[-2000:]}")
    records = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines() if line]
    timed = [r for r in records if "time/train_s" in r and r.get("train/updates", 0) > 0]
    first, last = timed[0], timed[-1]
    rate = (last["time/train_s"] - first["time/train_s"]) / max(last["step"] - first["step"], 1)
    evaluations = [r for r in records if "eval/episode_reward" in r]
    eval_s = (last["time/elapsed_s"] - last["time/train_s"]) / max(len(evaluations), 1)
    return {
        "seconds_per_frame": rate,
        "seconds_per_evaluation": eval_s,
        "frames_measured": last["step"] - first["step"],
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--study", nargs="+", default=["profile=equal", "observation=paper"])
    parser.add_argument("--frames", type=int, default=153_600, help="frames of each off-policy measurement")
    parser.add_argument("--ppo-frames", type=int, default=655_360, help="frames of each on-policy measurement")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=REPO / "experiments" / "results" / "bench_study_cost.json")
    args = parser.parse_args(argv)
    cfg = compose_fig2(args.study)
    runs = plan_runs(cfg)
    first = {run.variant: run for run in runs if run.seed == cfg.seeds[0]}
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(args.jobs) as pool:
        futures = {}
        for variant, run in first.items():
            on_policy = any(o in run.overrides for o in ("algo=ppo",))
            frames = args.ppo_frames if on_policy else args.frames
            futures[variant] = pool.submit(measure, run.overrides, frames, Path(tmp) / variant)
        measured = {variant: future.result() for variant, future in futures.items()}
    rows, total = {}, 0.0
    for variant, m in measured.items():
        budget = cfg.frame_caps.get(variant, cfg.total_frames)
        every = next(
            int(o.split("=", 1)[1]) for o in first[variant].overrides if o.startswith("train.eval_every_frames=")
        )
        evaluations = -(-budget // every) + 1
        run_s = m["seconds_per_frame"] * budget + evaluations * m["seconds_per_evaluation"]
        rows[variant] = {**m, "budget_frames": budget, "evaluations": evaluations, "run_s": run_s}
        total += run_s * len(cfg.seeds)
    record = {
        "about": __doc__.splitlines()[0],
        "command": "python -m experiments.bench_study_cost " + " ".join(argv if argv is not None else sys.argv[1:]),
        "study": cfg.name,
        "seeds": list(cfg.seeds),
        "jobs": args.jobs,
        "machine": machine_info("cpu"),
        "learners": rows,
        "study_s": total / args.jobs,
    }
    write_json(args.out, record)
    print(f"{cfg.name}: {len(cfg.seeds)} seeds, {args.jobs} lanes")
    print(f"{'learner':16s} {'s/Mframe':>9s} {'s/eval':>7s} {'budget':>11s} {'one run [min]':>14s}")
    for variant, row in rows.items():
        print(
            f"{variant:16s} {row['seconds_per_frame'] * 1e6:9.0f} {row['seconds_per_evaluation']:7.1f} "
            f"{row['budget_frames']:11,d} {row['run_s'] / 60:14.1f}"
        )
    print(f"whole study: {record['study_s'] / 3600:.1f} h on {args.jobs} lanes")


if __name__ == "__main__":
    main()
