"""Speed of the batched UAV–BLS env against the one-at-a-time Gymnasium loop.

For each batch size B it times (a) ``env.step`` through TorchRL's public API (spec checks, the
``next`` nesting) and (b) the raw ``env._step`` call, both with one fixed random action
tensordict, and reports environment steps per second = B × steps / seconds. In the same run it
times the Gymnasium view (:class:`uavbls.envs.gym.UavBlsGymEnv`, B = 1, CPU) stepped in a plain
Python loop with ``action_space.sample()`` actions and resets at the end of each episode: the
loop a Stable-Baselines3 user gets. Each figure in the table is the best of ``--repeats`` timed
runs after a warm-up (timeit's convention: on a shared machine the fastest run is the one least
disturbed by other processes), ``step`` and ``_step`` taking turns (``uavbls.training.benchmarking.interleaved_ms``);
the JSON keeps the medians too. Episodes are not reset in the batched timings (a step past the
horizon costs the same); the batched rows are ``uavbls.training.benchmarking.bench_batched``.

Usage (from the repository root)::

    python -m experiments.bench_env --batch-sizes 1 64 1024 4096 --steps 200
    python -m experiments.bench_env --quick
"""

from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path

import gymnasium
import torch

from uavbls.envs import EnvConfig
from uavbls.envs.gym import UavBlsGymEnv
from uavbls.training.benchmarking import bench_batched, interleaved_ms, machine_info, write_json


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64, 1024, 4096], help="batch sizes B to time")
    parser.add_argument("--steps", type=int, default=200, help="timed steps per repeat and batch size")
    parser.add_argument("--gym-steps", type=int, default=2000, help="timed steps of the Gymnasium loop per repeat")
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats; the best is tabulated, the median kept")
    parser.add_argument("--warmup", type=int, default=20, help="untimed steps before each measurement")
    parser.add_argument("--device", choices=["cpu", "cuda", "auto"], default="cpu", help="device of the batched env")
    parser.add_argument(
        "--threads", type=int, default=os.cpu_count() or 1, help="torch intra-op threads (default: all cores)"
    )
    parser.add_argument("--out", type=Path, default=Path("experiments/results/bench_env.json"), help="JSON result file")
    parser.add_argument("--quick", action="store_true", help="a smoke run: B in {1, 64}, few steps, one repeat")
    args = parser.parse_args()
    if args.quick:
        args.batch_sizes, args.steps, args.gym_steps, args.repeats, args.warmup = [1, 64], 10, 50, 1, 2
    if args.device == "auto":
        args.device = "cuda" if torch.cuda.is_available() else "cpu"
    return args


def bench_gym(args: argparse.Namespace) -> dict[str, float]:
    env = UavBlsGymEnv(EnvConfig())
    env.reset(seed=0)
    env.action_space.seed(0)

    def one_step() -> None:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()

    times = interleaved_ms({"gym": one_step}, args.repeats, args.gym_steps, warmup=args.warmup)["gym"]
    step_ms = statistics.median(times)
    return {
        "steps": args.gym_steps,
        "step_per_s": 1e3 / step_ms,
        "best_step_per_s": 1e3 / min(times),
        "step_ms": step_ms,
    }


def main() -> None:
    args = parse_args()
    torch.set_num_threads(args.threads)
    info = {**machine_info(args.device), "gymnasium": gymnasium.__version__}
    load_before = os.getloadavg()
    gym_result = bench_gym(args)
    rows = [bench_batched(batch, args) for batch in args.batch_sizes]
    for row in rows:
        row["step_vs_gym"] = row["best_step_per_s"] / gym_result["best_step_per_s"]
        row["raw_step_vs_gym"] = row["best_raw_step_per_s"] / gym_result["best_step_per_s"]
    # Other processes on the cores slow the batched env far more than the gym loop (the torch
    # threads wait on each other), so the 1-minute load average is stored next to the numbers.
    info["loadavg_1min_before_after"] = [load_before[0], os.getloadavg()[0]]

    print(
        f"{info['cpu_model']} | {info['torch_threads']} threads | torch {info['torch']} | device {args.device} | "
        f"load {info['loadavg_1min_before_after'][0]:.2f} → {info['loadavg_1min_before_after'][1]:.2f}"
    )
    print(f"gymnasium loop (B=1, CPU): {gym_result['best_step_per_s']:,.0f} steps/s (best of {args.repeats})")
    header = f"{'B':>6} | {'steps/s via step()':>18} | {'steps/s via _step':>17} | {'step() / gym':>12} | {'_step / gym':>11}"
    print(header)
    print("-" * len(header))
    for row in rows:
        print(
            f"{row['batch_size']:>6} | {row['best_step_per_s']:>18,.0f} | {row['best_raw_step_per_s']:>17,.0f} | "
            f"{row['step_vs_gym']:>11,.1f}× | {row['raw_step_vs_gym']:>10,.1f}×"
        )

    result = {
        "machine": info,
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "gym_loop": gym_result,
        "batched": rows,
    }
    write_json(args.out, result)


if __name__ == "__main__":
    main()
