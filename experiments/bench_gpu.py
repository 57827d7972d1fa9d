"""GPU benchmarks: the env, the replay buffer and the networks on one CUDA device, eager and
compiled, with and without CUDA graphs, recorded with the card's name.

One script for the short GPU lease this project sometimes gets: every section writes the JSON
when it ends, and a variant that fails records its error instead of stopping the rest.

1. **Env step.** The batched env on the device: steps per second through ``env.step`` and the
   raw ``env._step`` for batch sizes B (``uavbls.training.benchmarking.bench_batched``).
2. **Update.** One gradient update of SAC and SAC-PP at the training defaults, buffer and
   networks on the device, at batch 256 and a large batch: eager, ``compile.enabled=true``
   (inductor, Triton kernels) and ``compile.mode=reduce-overhead`` (CUDA graphs around the
   compiled loss and its backward). Median milliseconds per update over ``--rounds`` rounds of
   ``--updates`` updates, with a synchronisation before each clock read; the first calls, which
   compile, are timed apart as ``warmup_s``.
3. **Training loop.** ``uavbls.training.loop.Training``'s loop, as ``python -m uavbls.train`` runs it,
   for ``--train-frames`` frames after the random warm-up: frames and updates per second with
   8 envs (the default) and with many envs per collector step.

``--device cpu`` runs the same code on this CPU (CUDA graphs skipped): the smoke test uses it, and
it gives the CPU row to compare a GPU run against when run on the same machine.

Usage (from the repository root)::

    python -m experiments.bench_gpu --out experiments/results/bench_gpu.json
    python -m experiments.bench_gpu --device cpu --quick --out /tmp/bench_gpu.json
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from uavbls.config.compose import compose_train_config
from uavbls.training.benchmarking import (
    agent_with_filled_buffer,
    bench_batched,
    interleaved_ms,
    machine_info,
    write_json,
)
from uavbls.training.hooks import Stopwatch
from uavbls.training.loop import Training

VARIANTS: dict[str, list[str]] = {
    "eager": [],
    "compiled": ["compile.enabled=true"],
    "compiled + CUDA graphs": ["compile.enabled=true", "compile.mode=reduce-overhead"],
}


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", choices=("cuda", "cpu"), default="cuda")
    parser.add_argument("--env-batch-sizes", type=int, nargs="+", default=[64, 1024, 16384, 131072])
    parser.add_argument("--env-steps", type=int, default=200, help="timed env steps per repeat")
    parser.add_argument("--algos", nargs="+", default=["sac", "sac_pp"], choices=["sac", "sac_pp", "td3", "tqc"])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[256, 4096], help="update batch sizes")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--updates", type=int, default=50, help="timed updates per round")
    parser.add_argument("--rounds", type=int, default=5, help="rounds per variant; the median is kept")
    parser.add_argument("--train-n-envs", type=int, nargs="+", default=[8, 256], help="envs of the training-loop rows")
    parser.add_argument("--train-frames", type=int, default=16384, help="timed frames of each training-loop row")
    parser.add_argument("--out", type=Path, default=Path("experiments/results/bench_gpu.json"))
    parser.add_argument("--quick", action="store_true", help="a smoke run: tiny grids, eager only")
    args = parser.parse_args()
    if args.quick:
        args.env_batch_sizes, args.env_steps = [64], 5
        args.algos, args.batch_sizes, args.variants = ["sac"], [64], ["eager"]
        args.updates, args.rounds = 3, 2
        args.train_n_envs, args.train_frames = [8], 64
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.exit(
            2,
            "python -m experiments.bench_gpu --device cuda: no CUDA device is visible here (torch.cuda.is_available() "
            "is False). Run it on a GPU machine, or with --device cpu to run the same code on the CPU.\n",
        )
    if args.device == "cpu" and "compiled + CUDA graphs" in args.variants:
        args.variants = [v for v in args.variants if v != "compiled + CUDA graphs"]  # CUDA graphs need CUDA
    return args


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def guarded(name: str, measure: Callable[..., dict[str, Any]], *args: Any) -> dict[str, Any]:
    """``measure(*args)``, or the error it raised: one failing variant must not lose the others."""
    try:
        return measure(*args)
    except Exception as error:  # recorded in the JSON, then the next variant runs
        traceback.print_exc()
        print(f"  {name}: failed with {type(error).__name__}: {error}", flush=True)
        return {"error": f"{type(error).__name__}: {error}"}


def env_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    settings = argparse.Namespace(device=args.device, steps=args.env_steps, warmup=5, repeats=3)
    rows = []
    for batch in args.env_batch_sizes:
        row = {"batch_size": batch, **guarded(f"env B={batch}", bench_batched, batch, settings)}
        rows.append(row)
        if "error" not in row:
            print(
                f"  env B={batch:>7}: {row['best_step_per_s']:>14,.0f} steps/s via step(), "
                f"{row['best_raw_step_per_s']:>14,.0f} via _step",
                flush=True,
            )
    return rows


def time_update(algo: str, batch: int, variant: str, args: argparse.Namespace, device: torch.device) -> dict[str, Any]:
    _, _, agent = agent_with_filled_buffer(
        [f"algo={algo}", f"algo.batch_size={batch}", *VARIANTS[variant]],
        device=device,
        steps=max(32, -(-2 * batch // 64)),
    )

    update = agent.gradient_step
    start = time.perf_counter()
    for _ in range(3):  # compiles, and CUDA graphs record on their first calls
        update()
    synchronize(device)
    warmup_s = time.perf_counter() - start
    per_update_ms = interleaved_ms({"update": update}, args.rounds, args.updates, warmup=0, device=device)["update"]
    ms = statistics.median(per_update_ms)
    return {"ms_per_update": ms, "updates_per_s": 1e3 / ms, "warmup_s": warmup_s, "rounds_ms": per_update_ms}


def update_rows(args: argparse.Namespace, device: torch.device) -> list[dict[str, Any]]:
    rows = []
    for algo in args.algos:
        for batch in args.batch_sizes:
            for variant in args.variants:
                torch._dynamo.reset()  # each variant compiles its own graph, from cold
                name = f"{algo} batch {batch} {variant}"
                row = {"algo": algo, "batch_size": batch, "variant": variant}
                row.update(guarded(name, time_update, algo, batch, variant, args, device))
                rows.append(row)
                if "error" not in row:
                    print(
                        f"  update {name:40s} {row['ms_per_update']:8.2f} ms  ({row['updates_per_s']:7.0f}/s, "
                        f"first 3 calls {row['warmup_s']:.1f} s)",
                        flush=True,
                    )
    return rows


def time_training(n_envs: int, args: argparse.Namespace, device: torch.device) -> dict[str, Any]:
    """The real training loop (``uavbls.training.loop.Training``), timed by a ``Stopwatch`` hook from the
    end of the random warm-up and the first learning batch (with any compilation) on."""
    warmup_frames = 2048
    frames_per_batch = max(64, n_envs)
    total = warmup_frames + args.train_frames + 2 * frames_per_batch
    overrides = [
        "algo=sac_pp",
        f"train.n_envs={n_envs}",
        f"algo.frames_per_batch={frames_per_batch}",
        f"algo.init_random_frames={warmup_frames}",
        f"train.total_frames={total}",
    ]
    loop_settings = [
        "regime=per_frame",
        "logger=none",
        f"device={device.type}",
        "train.progress=false",
        "train.plots=false",
        "train.checkpoint_replay=false",
        f"train.eval_every_frames={total}",
        f"train.checkpoint_every_frames={total}",
        "eval.episodes=2",
    ]
    stopwatch = Stopwatch(start_frames=warmup_frames + frames_per_batch, timed_frames=args.train_frames)
    with tempfile.TemporaryDirectory() as run_dir:
        training = Training(compose_train_config([*loop_settings, *overrides]), Path(run_dir), hooks=[stopwatch])
        training.train()
        training.close()
    span = stopwatch.span()
    frames, updates, seconds = span["frames"], span["updates"], span["seconds"]
    return {
        "frames": frames,
        "updates": updates,
        "seconds": seconds,
        "frames_per_s": frames / seconds,
        "updates_per_s": updates / seconds,
        "overrides": overrides,
    }


def training_rows(args: argparse.Namespace, device: torch.device) -> list[dict[str, Any]]:
    rows = []
    for n_envs in args.train_n_envs:
        row = {
            "algo": "sac_pp",
            "n_envs": n_envs,
            **guarded(f"train n_envs={n_envs}", time_training, n_envs, args, device),
        }
        rows.append(row)
        if "error" not in row:
            print(
                f"  train sac_pp n_envs={n_envs:>4}: {row['frames_per_s']:8.0f} frames/s, "
                f"{row['updates_per_s']:6.0f} updates/s",
                flush=True,
            )
    return rows


def main() -> None:
    args = parse_args()
    device = torch.device(args.device)
    record: dict[str, Any] = {
        "benchmark": "bench_gpu",
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": machine_info(device),
        "settings": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
    }
    print(f"bench_gpu on {record['machine'].get('gpu', record['machine']['cpu_model'])} ({device})", flush=True)
    for section, measure in (
        ("env", lambda: env_rows(args)),
        ("update", lambda: update_rows(args, device)),
        ("training", lambda: training_rows(args, device)),
    ):
        print(f"{section}:", flush=True)
        record[section] = measure()
        write_json(args.out, record)  # after every section: a lease that ends early keeps what it measured
    record["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    write_json(args.out, record)


if __name__ == "__main__":
    main()
