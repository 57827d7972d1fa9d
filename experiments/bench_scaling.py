"""How the env step and the training update grow with the number of sensors N and the batch size B.

(1) Env step: the raw batched ``UavBlsEnv._step`` and TorchRL's public ``step()`` for every
    N × B on the grid, one fixed random action tensordict, best of ``--repeats`` rounds of
    ``--steps`` steps after as many untimed ones, the two taking turns
    (``uavbls.training.benchmarking.interleaved_ms``; timeit's convention on a shared machine). If the step is linear in N·B, its time per sensor-env,
    ``seconds / (N·B)``, is flat once N·B is large enough to hide the fixed per-call overhead;
    the script fits ``t = c₀ + c₁·N·B`` by least squares and prints c₀, c₁ and R².
(2) Training update: one SAC-PP update (the real ``make_agent``: Performer actor, prioritized
    replay, TorchRL's ``SACLoss``) on a buffer filled by a random-policy rollout, median of
    ``--repeats`` runs of ``--updates`` updates, (a) over N at the default batch of 256, with
    the Performer's tokens ``temporal`` (K = 4 frames of a 3N+3-wide observation: the MLP
    widths grow with N), ``sensors`` (N+1 tokens: FAVOR+ attention over the sensors) and
    ``sensors_set`` (the same actor with the set critic: no width depends on N), and
    (b) over the update's batch size at N = 20, and (c) the token model (``sensors_set``) at
    N = 20 over the set critic's φ width ``model.set_width`` and the batch. The same
    least-squares fit against N and against the batch size.

One torch thread throughout (``--threads``), as our training runs use by default.

Usage (from the repository root)::

    python -m experiments.bench_scaling --out experiments/results/bench_scaling.json
    python -m experiments.bench_scaling --quick
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
from functools import partial
from pathlib import Path
from typing import Any

import torch
import torchrl

from uavbls.config.compose import compose_train_config
from uavbls.config.schema import to_config
from uavbls.envs import UavBlsEnv
from uavbls.training.benchmarking import (
    BENCHMARK_DEFAULTS,
    agent_with_filled_buffer,
    cpu_model,
    interleaved_ms,
    write_json,
)

# The SAC-PP update's models against N: the temporal Performer (flat MLP critic), the sensor-token
# actor with the flat critic, and the fully N-independent token model (set critic).
TOKEN_VARIANTS: dict[str, list[str]] = {
    "temporal": ["model.tokens=temporal"],
    "sensors": ["model.tokens=sensors"],
    "sensors_set": ["model.tokens=sensors", "model.critic=set"],
}
# Only the transitions the filled buffer holds: a 10⁶-transition buffer of N = 400 observations
# would need ≈ 32 GB.
CAPACITY = "replay.capacity=100000"


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sensors", type=int, nargs="+", default=[10, 20, 50, 100, 200, 400])
    parser.add_argument("--env-batch", type=int, nargs="+", default=[16, 64, 256, 1024, 4096])
    parser.add_argument("--update-batch", type=int, nargs="+", default=[64, 128, 256, 512, 1024])
    parser.add_argument("--set-width", type=int, nargs="+", default=[32, 64, 128])
    parser.add_argument("--set-batch", type=int, nargs="+", default=[256, 1024])
    parser.add_argument("--steps", type=int, default=50, help="timed env steps per repeat")
    parser.add_argument("--updates", type=int, default=20, help="timed updates per repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("experiments/results/bench_scaling.json"))
    parser.add_argument("--quick", action="store_true", help="a smoke run: tiny grid, few steps")
    args = parser.parse_args()
    if args.quick:
        args.sensors, args.env_batch, args.update_batch = [10, 20], [16, 64], [64, 128]
        args.set_width, args.set_batch = [8, 16], [32]
        args.steps, args.updates, args.repeats = 5, 2, 1
    return args


def fit_line(x: list[float], y: list[float]) -> dict[str, float]:
    """Least squares y = c0 + c1·x, with R²."""
    n = len(x)
    mean_x, mean_y = sum(x) / n, sum(y) / n
    sxx = sum((a - mean_x) ** 2 for a in x)
    c1 = sum((a - mean_x) * (b - mean_y) for a, b in zip(x, y, strict=True)) / sxx if sxx else 0.0
    c0 = mean_y - c1 * mean_x
    ss_res = sum((b - c0 - c1 * a) ** 2 for a, b in zip(x, y, strict=True))
    ss_tot = sum((b - mean_y) ** 2 for b in y)
    return {"c0": c0, "c1": c1, "r2": 1 - ss_res / ss_tot if ss_tot else 1.0}


def bench_env(args: argparse.Namespace) -> list[dict[str, Any]]:
    rows = []
    for n_sensors in args.sensors:
        env_config = to_config(compose_train_config([*BENCHMARK_DEFAULTS, f"env.n_sensors={n_sensors}"])).env
        for batch in args.env_batch:
            env = UavBlsEnv(env_config, batch_size=batch, device="cpu", seed=0)
            td = env.reset()
            td["action"] = env.action_spec.rand()
            times = interleaved_ms(
                {"raw": partial(env._step, td), "public": partial(env.step, td)},
                args.repeats,
                args.steps,
                warmup=args.steps,
            )
            row = {
                "n_sensors": n_sensors,
                "batch": batch,
                "raw_step_s": min(times["raw"]) / 1e3,
                "raw_step_s_median": statistics.median(times["raw"]) / 1e3,
                "step_s": min(times["public"]) / 1e3,
            }
            row["raw_ns_per_sensor_env"] = 1e9 * row["raw_step_s"] / (n_sensors * batch)
            row["env_steps_per_s"] = batch / row["step_s"]
            rows.append(row)
            print(
                f"env  N={n_sensors:4d} B={batch:5d}  _step {1e3 * row['raw_step_s']:8.3f} ms "
                f"({row['raw_ns_per_sensor_env']:7.1f} ns per sensor·env)  step() {1e3 * row['step_s']:8.3f} ms",
                flush=True,
            )
    return rows


def bench_update(overrides: list[str], args: argparse.Namespace) -> dict[str, Any]:
    _, env, agent = agent_with_filled_buffer(["algo=sac_pp", f"threads={args.threads}", CAPACITY, *overrides])
    times = interleaved_ms({"update": agent.gradient_step}, args.repeats, args.updates, warmup=args.updates)["update"]
    width = env.observation_spec["observation"].shape[-1]
    return {
        "overrides": overrides,
        "observation_width": width,
        "update_s": statistics.median(times) / 1e3,
        "update_s_best": min(times) / 1e3,
    }


def main() -> None:
    args = parse_args()
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()
    env_rows = bench_env(args)
    update_rows: list[dict[str, Any]] = []
    for tokens, variant in TOKEN_VARIANTS.items():
        for n_sensors in args.sensors:
            row = bench_update([f"env.n_sensors={n_sensors}", *variant], args)
            row.update({"sweep": "sensors", "tokens": tokens, "n_sensors": n_sensors, "batch": 256})
            update_rows.append(row)
            print(
                f"update tokens={tokens:8s} N={n_sensors:4d} obs {row['observation_width']:5d}  {1e3 * row['update_s']:8.2f} ms",
                flush=True,
            )
    for batch in args.update_batch:
        row = bench_update([f"algo.batch_size={batch}"], args)
        row.update({"sweep": "batch", "tokens": "temporal", "n_sensors": 20, "batch": batch})
        update_rows.append(row)
        print(f"update batch={batch:5d} N=20  {1e3 * row['update_s']:8.2f} ms", flush=True)
    for width in args.set_width:
        for batch in args.set_batch:
            row = bench_update(
                [*TOKEN_VARIANTS["sensors_set"], f"model.set_width={width}", f"algo.batch_size={batch}"], args
            )
            row.update(
                {"sweep": "set_width", "tokens": "sensors_set", "n_sensors": 20, "batch": batch, "set_width": width}
            )
            update_rows.append(row)
            print(
                f"update sensors_set set_width={width:4d} batch={batch:5d} N=20  {1e3 * row['update_s']:8.2f} ms "
                f"({batch / row['update_s']:7.0f} samples/s)",
                flush=True,
            )

    fits: dict[str, Any] = {
        "env_raw_step_vs_NB": fit_line(
            [r["n_sensors"] * r["batch"] for r in env_rows], [r["raw_step_s"] for r in env_rows]
        ),
        "env_step_vs_NB": fit_line([r["n_sensors"] * r["batch"] for r in env_rows], [r["step_s"] for r in env_rows]),
    }
    for tokens in TOKEN_VARIANTS:
        rows = [r for r in update_rows if r["sweep"] == "sensors" and r["tokens"] == tokens]
        fits[f"update_vs_N_{tokens}"] = fit_line([r["n_sensors"] for r in rows], [r["update_s"] for r in rows])
    rows = [r for r in update_rows if r["sweep"] == "batch"]
    fits["update_vs_batch"] = fit_line([r["batch"] for r in rows], [r["update_s"] for r in rows])

    print()
    for name, fit in fits.items():
        print(f"fit {name:28s} c0 {1e3 * fit['c0']:9.4f} ms  c1 {1e9 * fit['c1']:10.3f} ns/unit  R² {fit['r2']:.4f}")
    result = {
        "benchmark": "bench_scaling",
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
        "machine": {
            "cpu_model": cpu_model(),
            "cpu_count": os.cpu_count(),
            "threads": args.threads,
            "torch": torch.__version__,
            "torchrl": torchrl.__version__,
            "python": platform.python_version(),
            "loadavg_before": load_before,
            "loadavg_after": os.getloadavg(),
        },
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "env": env_rows,
        "update": update_rows,
        "fits": fits,
    }
    write_json(args.out, result)


if __name__ == "__main__":
    main()
