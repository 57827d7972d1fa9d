"""Training throughput of our SAC against Stable-Baselines3's SAC, in one run, one torch thread.

Both sides use the same settings: actor and twin critics 256×256 ReLU, batch 256, Adam 3e-4,
uniform replay, one gradient update per collector step, U timed updates after W untimed
uniformly random warm-up steps. Measured:

(a) SB3 ``SAC("MlpPolicy", gymnasium.make("uavbls/UavBls-v0"), ...).learn(W + U)``: a callback
    stamps the clock when the W-th env step is collected (before SB3's first update, which comes
    after step W + 1 since SB3 trains once ``num_timesteps > learning_starts``); the clock stops
    when ``learn`` returns. The timed span is U env steps and U updates (checked on ``_n_updates``).
(b) ours, built in-process with the real factories (``hydra.compose`` of ``conf/``, then
    ``uavbls.builders.make_env / make_agent / make_collector``) with ``train.n_envs=1``,
    ``algo.frames_per_batch=1``, ``algo.utd_ratio=1``, looping ``agent.learn(batch)`` over the
    collector. The clock starts after the learn call that reaches W frames (it runs the first
    update, excluded), and stops after U more collector steps = U updates.
(c) ours with ``train.n_envs=8``, ``algo.frames_per_batch=8``, ``algo.utd_ratio=0.125``: still one
    update per collector step, U updates, but 8 env steps per collector step (8U env steps).
(d) the update alone on a pre-filled buffer: SB3 ``model.train(gradient_steps=U, batch_size=256)``
    on (a)'s buffer; ours ``buffer.sample() → agent.update(sample) → _after_update()`` on (b)'s.

Compute efficiency: FLOPs per SAC update from the layer shapes, divided by the update-only time,
against a 1-thread fp32 matmul peak (1024² and 256²) measured in the same run.

Usage (from the repository root; needs ``pip install -e ".[bench]"`` for SB3)::

    python experiments/bench_train.py --out experiments/results/bench_train.json
    python experiments/bench_train.py --quick
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import sys
import time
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
        "experiments/bench_train.py needs Stable-Baselines3, an optional benchmark dependency: "
        'pip install -e ".[bench]"  (or: pip install "stable-baselines3>=2.3")'
    )

from hydra import compose, initialize_config_dir

import uavbls.envs.gym  # noqa: F401 (registers uavbls/UavBls-v0)
from uavbls.benchmarking import cpu_model
from uavbls.builders import make_agent, make_collector, make_env, resolve_choices, seed_everything
from uavbls.config import register_configs, to_config

REPO = Path(__file__).resolve().parents[1]
HIDDEN = [256, 256]
BATCH = 256


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=2000, help="U, timed gradient updates per measurement")
    parser.add_argument("--warmup", type=int, default=1000, help="W, untimed uniformly random env steps first")
    parser.add_argument("--n-envs", type=int, default=8, help="envs per collector step in measurement (c)")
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
    if args.warmup % args.n_envs:
        parser.error(f"--warmup={args.warmup} must be a multiple of --n-envs={args.n_envs}")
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


def bench_sb3_update_only(model: SAC, args: argparse.Namespace) -> dict[str, Any]:
    model.policy.set_training_mode(True)
    model.train(gradient_steps=20, batch_size=BATCH)  # untimed warm-up
    start = time.perf_counter()
    model.train(gradient_steps=args.updates, batch_size=BATCH)
    return {"seconds": time.perf_counter() - start, "updates": args.updates, "env_steps": 0}


# ---------------------------------------------------------------- ours


def compose_ours(n_envs: int, frames_per_batch: int, utd_ratio: float, args: argparse.Namespace):
    W, U = args.warmup, args.updates
    total = W + frames_per_batch * U
    overrides = [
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
        "train.progress=false",
        f"algo.frames_per_batch={frames_per_batch}",
        f"algo.utd_ratio={utd_ratio}",
        f"algo.batch_size={BATCH}",
        f"algo.init_random_frames={W}",
        f"replay.capacity={total + 10}",
    ]
    register_configs()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    return to_config(cfg), overrides


def bench_ours(n_envs: int, args: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    W, U = args.warmup, args.updates
    config, overrides = compose_ours(n_envs, n_envs, 1.0 / n_envs, args)
    torch.set_num_threads(1)
    seed_everything(config.seed)
    device = torch.device("cpu")
    choices = resolve_choices(config)
    env = make_env(config, choices, batch_size=config.train.n_envs, device=device, seed=config.seed)
    agent = make_agent(config, choices, env, device)
    collector = make_collector(config, env, agent, device)
    start = None
    updates_at_start = 0
    for batch in collector:
        agent.learn(batch)
        if start is None and agent.frames >= W:
            start, updates_at_start = time.perf_counter(), agent.updates
    end = time.perf_counter()
    collector.shutdown()
    assert start is not None
    updates = agent.updates - updates_at_start
    env_steps = agent.frames - W
    assert updates == U, f"ours ran {updates} timed updates, expected {U}"
    out = {
        "seconds": end - start,
        "updates": updates,
        "env_steps": env_steps,
        "threads": torch.get_num_threads(),
        "overrides": overrides,
    }
    return out, agent


def bench_ours_update_only(agent: Any, args: argparse.Namespace) -> dict[str, Any]:
    def one() -> None:
        sample = agent.buffer.sample().to(agent.device)
        agent.update(sample)
        agent._after_update()

    for _ in range(20):  # untimed warm-up
        one()
    start = time.perf_counter()
    for _ in range(args.updates):
        one()
    return {"seconds": time.perf_counter() - start, "updates": args.updates, "env_steps": 0}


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
    print(f"W={args.warmup} warm-up steps, U={args.updates} timed updates, batch {BATCH}, nets {HIDDEN}, 1 thread")
    print("(a) SB3 SAC learn ...", flush=True)
    sb3, sb3_model = bench_sb3(args)
    results["a_sb3_learn"] = rates(sb3)
    print("(b) ours SAC, n_envs=1 ...", flush=True)
    ours1, agent1 = bench_ours(1, args)
    results["b_ours_n1"] = rates(ours1)
    print(f"(c) ours SAC, n_envs={args.n_envs} ...", flush=True)
    ours8, _ = bench_ours(args.n_envs, args)
    results[f"c_ours_n{args.n_envs}"] = rates(ours8)
    print("(d) update only, SB3 then ours ...", flush=True)
    results["d_sb3_update_only"] = rates(bench_sb3_update_only(sb3_model, args))
    results["d_ours_update_only"] = rates(bench_ours_update_only(agent1, args))
    ours_obs = agent1.layout  # the same env config on both sides: check the widths agree
    print("matmul peak ...", flush=True)
    peak = {"1024": matmul_gflops(1024), "256": matmul_gflops(256)}
    load_after = os.getloadavg()

    flops = sac_update_flops(obs_dim, act_dim, BATCH)
    efficiency = {}
    for key in ("d_sb3_update_only", "d_ours_update_only", "a_sb3_learn", "b_ours_n1"):
        per_update_s = results[key]["seconds"] / results[key]["updates"]
        gflops = flops["estimate"] / per_update_s / 1e9
        efficiency[key] = {
            "ms_per_update": 1e3 * per_update_s,
            "gflops": gflops,
            "gflops_upper_count": flops["upper"] / per_update_s / 1e9,
            "of_peak_1024": gflops / peak["1024"],
            "of_peak_256": gflops / peak["256"],
        }

    sb3_key, n1_key, nb_key = "a_sb3_learn", "b_ours_n1", f"c_ours_n{args.n_envs}"
    ratios = {
        "updates_per_s_b_over_a": results[n1_key]["updates_per_s"] / results[sb3_key]["updates_per_s"],
        "updates_per_s_c_over_a": results[nb_key]["updates_per_s"] / results[sb3_key]["updates_per_s"],
        "env_steps_per_s_b_over_a": results[n1_key]["env_steps_per_s"] / results[sb3_key]["env_steps_per_s"],
        "env_steps_per_s_c_over_a": results[nb_key]["env_steps_per_s"] / results[sb3_key]["env_steps_per_s"],
        "update_only_ours_over_sb3": results["d_ours_update_only"]["updates_per_s"]
        / results["d_sb3_update_only"]["updates_per_s"],
    }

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
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
