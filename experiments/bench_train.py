"""Training throughput of our SAC against Stable-Baselines3's SAC, in one run, one torch thread.

Both sides use the same settings: actor and twin critics 256×256 ReLU, batch 256, Adam 3e-4,
uniform replay, one gradient update per collector step, U timed updates after W untimed
uniformly random warm-up steps. Measured:

(a) SB3 ``SAC("MlpPolicy", gymnasium.make("uavbls/UavBls-v0"), ...).learn(W + U)``: a callback
    stamps the clock when the W-th env step is collected (before SB3's first update, which comes
    after step W + 1 since SB3 trains once ``num_timesteps > learning_starts``); the clock stops
    when ``learn`` returns. The timed span is U env steps and U updates (checked on ``_n_updates``).
(b) ours, the real training loop in-process (``hydra.compose`` of ``conf/``, then
    ``uavbls.training.loop.Training(...).train()``) with ``train.n_envs=1``, ``algo.frames_per_batch=1``,
    ``algo.utd_ratio=1``. A ``uavbls.training.hooks.Stopwatch`` starts the clock after the batch that
    reaches W frames (its learning runs the first update, excluded) and stops it after the last
    batch: U more collector steps = U updates, with the loop's metrics, finite checks and log.
(c) ours with ``train.n_envs=8``, ``algo.frames_per_batch=8``, ``algo.utd_ratio=0.125``: still one
    update per collector step, U updates, but 8 env steps per collector step (8U env steps).
(d) the update alone on a pre-filled buffer: SB3 ``model.train(gradient_steps=U, batch_size=256)``
    on (a)'s buffer; ours ``agent.gradient_step()`` (sample → update → priorities → counters) on (b)'s.

Compute efficiency: FLOPs per SAC update from the layer shapes, divided by the update-only time,
against a 1-thread fp32 matmul peak (1024² and 256²) measured in the same run.

Usage (from the repository root; needs ``pip install -e ".[bench]"`` for SB3)::

    python -m experiments.bench_train --out experiments/results/bench_train.json
    python -m experiments.bench_train --quick
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium
import torch
import torchrl

try:
    import stable_baselines3
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
except ImportError:  # an optional benchmark dependency
    sys.exit(
        "python -m experiments.bench_train needs Stable-Baselines3, an optional benchmark dependency: "
        'pip install -e ".[bench]"  (or: pip install "stable-baselines3>=2.3")'
    )


import uavbls.envs.gym  # noqa: F401 (registers uavbls/UavBls-v0)
from uavbls.config.compose import compose_train_config
from uavbls.training.benchmarking import cpu_model, interleaved_ms, write_json
from uavbls.training.hooks import Stopwatch
from uavbls.training.loop import Training

HIDDEN = [256, 256]
BATCH = 256


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=2000, help="U, timed gradient updates per measurement")
    parser.add_argument("--warmup", type=int, default=1024, help="W, untimed uniformly random env steps first")
    parser.add_argument(
        "--n-envs", type=int, nargs="+", default=[8, 16], help="envs per collector step in measurements (c)"
    )
    parser.add_argument("--rounds", type=int, default=10, help="interleaved rounds of the update-only measurement (d)")
    parser.add_argument("--no-compile", action="store_true", help="skip the compile.enabled=true rows")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--out", type=Path, default=Path("experiments/results/bench_train.json"), help="JSON result file"
    )
    parser.add_argument("--quick", action="store_true", help="a smoke run: U = 300")
    args = parser.parse_args()
    if args.quick:
        args.updates = 300
    if args.warmup < BATCH:
        parser.error(f"--warmup={args.warmup} must be >= the batch size {BATCH}")
    for n_envs in args.n_envs:
        if args.warmup % n_envs:
            parser.error(f"--warmup={args.warmup} must be a multiple of every --n-envs, not of {n_envs}")
    if args.updates % args.rounds:
        parser.error(f"--updates={args.updates} must be a multiple of --rounds={args.rounds}")
    return args


# ---------------------------------------------------------------- analytic FLOPs and matmul peak


def mlp_macs(widths: list[int]) -> int:
    """Multiply-accumulates of one forward pass of one sample through an MLP of these widths."""
    return sum(a * b for a, b in itertools.pairwise(widths))


def sac_update_flops(obs_dim: int, act_dim: int, batch: int) -> dict[str, float]:
    """FLOPs of one SAC update, from the layer shapes (matmuls only; biases, activations, Adam ignored).

    Network passes per update: actor on s (with backward) and on s' (no grad); twin Q on (s, a)
    (backward), twin Q on (s, ã) (backward, for the actor loss), target twin Q on (s', a') (no grad).
    A pass with backward costs ≈ 3× its forward; ``upper`` counts every pass at 3× (the brief's
    convention), ``estimate`` counts the no-grad passes at 1×.
    """
    actor = 2 * mlp_macs([obs_dim, *HIDDEN, 2 * act_dim]) * batch  # forward FLOPs of one actor pass
    q = 2 * mlp_macs([obs_dim + act_dim, *HIDDEN, 1]) * batch  # forward FLOPs of one Q pass
    estimate = 3 * actor + 1 * actor + 2 * 3 * q + 2 * 3 * q + 2 * 1 * q
    upper = 2 * 3 * actor + 6 * 3 * q
    return {"actor_forward": actor, "q_forward": q, "estimate": float(estimate), "upper": float(upper)}


def matmul_gflops(n: int, min_seconds: float = 1.0) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    reps, start = 0, time.perf_counter()
    while time.perf_counter() - start < min_seconds:
        for _ in range(10):
            a @ b
        reps += 10
    return 2 * n**3 * reps / (time.perf_counter() - start) / 1e9


# ---------------------------------------------------------------- Stable-Baselines3


class StampAtStep(BaseCallback):
    """Stamps the clock when ``num_timesteps`` reaches ``at`` (called after each env step)."""

    def __init__(self, at: int):
        super().__init__()
        self.at, self.stamp = at, None

    def _on_step(self) -> bool:
        if self.num_timesteps == self.at:
            self.stamp = time.perf_counter()
        return True


def bench_sb3(args: argparse.Namespace) -> tuple[dict[str, Any], SAC]:
    W, U = args.warmup, args.updates
    env = gymnasium.make("uavbls/UavBls-v0")
    env.reset(seed=args.seed)
    model = SAC(
        "MlpPolicy",
        env,
        policy_kwargs=dict(net_arch=HIDDEN),
        batch_size=BATCH,
        train_freq=1,
        gradient_steps=1,
        learning_starts=W,
        buffer_size=W + U + 10,
        device="cpu",
        seed=args.seed,
        verbose=0,
    )
    torch.set_num_threads(1)
    callback = StampAtStep(W)
    model.learn(total_timesteps=W + U, callback=callback)
    end = time.perf_counter()
    assert callback.stamp is not None
    seconds = end - callback.stamp
    updates = model._n_updates
    assert updates == U, f"SB3 ran {updates} updates, expected {U}"
    out = {"seconds": seconds, "updates": updates, "env_steps": U, "threads": torch.get_num_threads()}
    return out, model


def sb3_updates(model: SAC) -> Callable[[int], None]:
    """``k`` SB3 gradient updates on the model's filled buffer."""
    model.policy.set_training_mode(True)
    return lambda k: model.train(gradient_steps=k, batch_size=BATCH)


# ---------------------------------------------------------------- ours


def compose_ours(n_envs: int, frames_per_batch: int, utd_ratio: float, args: argparse.Namespace, extra: list[str]):
    W, U = args.warmup, args.updates
    total = W + frames_per_batch * U
    overrides = [
        "regime=per_frame",  # these settings are per-frame batches
        "algo=sac",
        "replay=uniform",
        "logger=none",
        "device=cpu",
        "threads=1",
        f"seed={args.seed}",
        "model.actor=mlp",
        f"model.actor_hidden=[{HIDDEN[0]},{HIDDEN[1]}]",
        f"model.critic_hidden=[{HIDDEN[0]},{HIDDEN[1]}]",
        "model.activation=relu",
        f"train.n_envs={n_envs}",
        f"train.total_frames={total}",
        f"train.eval_every_frames={total}",
        f"train.checkpoint_every_frames={total}",
        "train.checkpoint_replay=false",
        "train.plots=false",
        "eval.episodes=2",
        "train.progress=false",
        f"algo.frames_per_batch={frames_per_batch}",
        f"algo.utd_ratio={utd_ratio}",
        f"algo.batch_size={BATCH}",
        f"algo.init_random_frames={W}",
        f"replay.capacity={total + 10}",
        *extra,
    ]
    return compose_train_config(overrides), overrides


def bench_ours(n_envs: int, args: argparse.Namespace, extra: list[str]) -> tuple[dict[str, Any], Any]:
    """Our real training loop (``uavbls.training.loop.Training``) timed by a ``Stopwatch`` hook."""
    W, U = args.warmup, args.updates
    cfg, overrides = compose_ours(n_envs, n_envs, 1.0 / n_envs, args, extra)
    stopwatch = Stopwatch(start_frames=W)
    with tempfile.TemporaryDirectory() as run_dir:
        training = Training(cfg, Path(run_dir), hooks=[stopwatch])
        training.train()
        training.close()
    span = stopwatch.span()
    assert span["updates"] == U, f"ours ran {span['updates']} timed updates, expected {U}"
    out = {
        "seconds": span["seconds"],
        "updates": span["updates"],
        "env_steps": span["frames"],
        "threads": torch.get_num_threads(),
        "overrides": overrides,
    }
    return out, training.agent


def ours_updates(agent: Any) -> Callable[[int], None]:
    """``k`` of our gradient updates on the agent's filled buffer, as ``agent.learn`` runs them."""

    def run(k: int) -> None:
        for _ in range(k):
            agent.gradient_step()

    return run


def bench_update_only(
    variants: dict[str, Callable[[int], None]], args: argparse.Namespace
) -> dict[str, dict[str, Any]]:
    """The update alone, the variants interleaved: ``rounds`` × (U / rounds updates of each), so
    a change in machine load hits every variant alike; reports the median round."""
    per_round = args.updates // args.rounds
    for run in variants.values():
        run(20)  # untimed warm-up
    rounds_ms = interleaved_ms(
        {name: (lambda run=run: run(per_round)) for name, run in variants.items()}, args.rounds, 1, warmup=0
    )
    times = {name: [ms / 1e3 for ms in values] for name, values in rounds_ms.items()}
    out = {}
    for name, seconds in times.items():
        median = statistics.median(seconds) / per_round
        out[name] = {
            "seconds": sum(seconds),
            "updates": args.updates,
            "env_steps": 0,
            "ms_per_update_median": 1e3 * median,
            "ms_per_update_min": 1e3 * min(seconds) / per_round,
            "ms_per_update_max": 1e3 * max(seconds) / per_round,
            "updates_per_s_median": 1.0 / median,
        }
    return out


# ---------------------------------------------------------------- main


def rates(result: dict[str, Any]) -> dict[str, Any]:
    result["updates_per_s"] = result["updates"] / result["seconds"]
    result["env_steps_per_s"] = result["env_steps"] / result["seconds"]
    return result


def main() -> None:
    args = parse_args()
    torch.set_num_threads(1)
    load_before = os.getloadavg()
    probe = gymnasium.make("uavbls/UavBls-v0")
    obs_dim, act_dim = int(probe.observation_space.shape[0]), int(probe.action_space.shape[0])
    probe.close()

    results: dict[str, dict[str, Any]] = {}
    compiled = [] if args.no_compile else ["compile.enabled=true"]
    print(f"W={args.warmup} warm-up steps, U={args.updates} timed updates, batch {BATCH}, nets {HIDDEN}, 1 thread")
    print("(a) SB3 SAC learn ...", flush=True)
    sb3, sb3_model = bench_sb3(args)
    results["a_sb3_learn"] = rates(sb3)
    agents = {}
    for suffix, extra in [("", []), *([("_compiled", compiled)] if compiled else [])]:
        print(f"(b) ours SAC{suffix}, n_envs=1 ...", flush=True)
        result, agents[suffix] = bench_ours(1, args, extra)
        results[f"b_ours_n1{suffix}"] = rates(result)
        for n_envs in args.n_envs:
            print(f"(c) ours SAC{suffix}, n_envs={n_envs} ...", flush=True)
            results[f"c_ours_n{n_envs}{suffix}"] = rates(bench_ours(n_envs, args, extra)[0])
    print(f"(d) update only, interleaved in {args.rounds} rounds ...", flush=True)
    variants = {"d_sb3_update_only": sb3_updates(sb3_model), "d_ours_update_only": ours_updates(agents[""])}
    if compiled:
        variants["d_ours_update_only_compiled"] = ours_updates(agents["_compiled"])
    for key, result in bench_update_only(variants, args).items():
        results[key] = rates(result)
    ours_obs = agents[""].layout  # the same env config on both sides: check the widths agree
    print("matmul peak ...", flush=True)
    peak = {"1024": matmul_gflops(1024), "256": matmul_gflops(256)}
    load_after = os.getloadavg()

    flops = sac_update_flops(obs_dim, act_dim, BATCH)
    efficiency = {}
    for key in [k for k in results if k.startswith(("d_", "a_", "b_"))]:
        per_update_s = (
            results[key]["ms_per_update_median"] / 1e3
            if "ms_per_update_median" in results[key]
            else results[key]["seconds"] / results[key]["updates"]
        )
        gflops = flops["estimate"] / per_update_s / 1e9
        efficiency[key] = {
            "ms_per_update": 1e3 * per_update_s,
            "gflops": gflops,
            "gflops_upper_count": flops["upper"] / per_update_s / 1e9,
            "of_peak_1024": gflops / peak["1024"],
            "of_peak_256": gflops / peak["256"],
        }

    sb3_rates = results["a_sb3_learn"]
    ratios = {}
    for key, result in results.items():
        if key.startswith(("b_", "c_")):
            ratios[f"updates_per_s_{key}_over_a"] = result["updates_per_s"] / sb3_rates["updates_per_s"]
            ratios[f"env_steps_per_s_{key}_over_a"] = result["env_steps_per_s"] / sb3_rates["env_steps_per_s"]
    sb3_update = results["d_sb3_update_only"]["updates_per_s_median"]
    for key in variants:
        if key != "d_sb3_update_only":
            variant = key.removeprefix("d_ours_update_only").lstrip("_") or "eager"
            ratios[f"update_only_{variant}_ours_over_sb3"] = results[key]["updates_per_s_median"] / sb3_update

    print()
    print(f"{'measurement':<28} {'seconds':>8} {'updates':>8} {'env steps':>9} {'updates/s':>10} {'env steps/s':>12}")
    for key, r in results.items():
        print(
            f"{key:<28} {r['seconds']:>8.2f} {r['updates']:>8d} {r['env_steps']:>9d} "
            f"{r['updates_per_s']:>10.1f} {r['env_steps_per_s']:>12.1f}"
        )
    print()
    for key, value in ratios.items():
        print(f"ratio {key:<30} {value:6.2f}×")
    print()
    print(
        f"FLOPs per update (obs {obs_dim}, act {act_dim}, batch {BATCH}): {flops['estimate'] / 1e6:.1f} MFLOP "
        f"(all passes at 3×: {flops['upper'] / 1e6:.1f})"
    )
    print(f"matmul peak, 1 thread fp32: 1024² {peak['1024']:.1f} GFLOP/s, 256² {peak['256']:.1f} GFLOP/s")
    for key, e in efficiency.items():
        print(
            f"{key:<28} {e['ms_per_update']:6.2f} ms/update  {e['gflops']:6.2f} GFLOP/s  "
            f"{100 * e['of_peak_1024']:5.1f}% of 1024² peak  {100 * e['of_peak_256']:5.1f}% of 256² peak"
        )
    print(f"load average before {load_before}, after {load_after}")

    record = {
        "settings": {
            "updates": args.updates,
            "warmup": args.warmup,
            "batch_size": BATCH,
            "hidden": HIDDEN,
            "n_envs_c": args.n_envs,
            "rounds_d": args.rounds,
            "compiled_rows": bool(compiled),
            "seed": args.seed,
            "obs_dim": obs_dim,
            "act_dim": act_dim,
            "ours_layout_sensors": getattr(ours_obs, "n_sensors", None),
            "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
        },
        "machine": {
            "cpu_model": cpu_model(),
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "torchrl": torchrl.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gymnasium.__version__,
            "python": platform.python_version(),
            "platform": platform.platform(),
            "loadavg_before": load_before,
            "loadavg_after": load_after,
        },
        "results": results,
        "ratios": ratios,
        "flops_per_update": flops,
        "matmul_peak_gflops": peak,
        "efficiency": efficiency,
    }
    write_json(args.out, record)


if __name__ == "__main__":
    main()
