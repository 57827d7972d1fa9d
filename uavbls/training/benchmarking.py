"""The package's benchmark API: what the repository's benchmark scripts share, so that they import
the package and never each other. The one timing loop (``interleaved_ms``), the machine record,
the env-throughput row (``bench_batched``), an agent with a filled buffer, and a training trial
with its evaluation curve (``run_trial``, ``Curve``: a ``TrainingHook``). A user's own benchmark
imports it the same way."""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import tensordict
import torch
import torchrl

from uavbls.config.compose import compose_train_config
from uavbls.config.schema import Config, to_config
from uavbls.envs import EnvConfig, UavBlsEnv
from uavbls.training.builders import make_agent, make_env, resolve_choices, seed_everything
from uavbls.training.hooks import TrainingHook
from uavbls.training.loop import Training

# Under the overrides of every benchmark's config (``uavbls.config.compose.compose_train_config``): the
# logger off, on the CPU unless the overrides say otherwise, and in the per-frame regime, which
# the benchmarks of docs/performance.md measure (``regime=parallel`` measures the default).
BENCHMARK_DEFAULTS = ["logger=none", "device=cpu", "regime=per_frame"]
# Under the overrides of every learning-curve run (:func:`run_trial`): the logger off, on the CPU,
# in the regime the overrides choose (the default: parallel), no progress bar, no plots.
TRIAL_DEFAULTS = ["logger=none", "device=cpu", "train.progress=false", "train.plots=false"]
OBJECTIVE = "eval/episode_reward"


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (``platform.processor()`` elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info(device: str | torch.device) -> dict[str, Any]:
    """What a benchmark's numbers were measured on: CPU, versions, threads, and the GPU if ``device`` is CUDA."""
    device = torch.device(device)
    info: dict[str, Any] = {
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "torchrl": torchrl.__version__,
        "tensordict": tensordict.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "device": str(device),
    }
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        info.update(
            gpu=props.name,
            gpu_memory_GiB=round(props.total_memory / 2**30, 1),
            gpu_multiprocessors=props.multi_processor_count,
            cuda=torch.version.cuda,
        )
    return info


def write_json(path: Path, record: dict) -> None:
    """Write a benchmark's result record (creating its folder) and say where."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {path}")


def agent_with_filled_buffer(
    overrides: list[str], *, device: str | torch.device = "cpu", n_envs: int = 64, steps: int | None = None
) -> tuple[Config, Any, Any]:
    """(config, env, agent) of ``overrides``, seeded, with a random rollout of ``n_envs`` envs
    stored in the agent's buffer: by default enough distinct transitions for two batches. The
    set-up every update benchmark starts from."""

    device = torch.device(device)
    config = to_config(
        compose_train_config([*BENCHMARK_DEFAULTS, f"device={device.type}", "train.progress=false", *overrides])
    )
    seed_everything(0)
    choices = resolve_choices(config)
    env = make_env(config, choices, batch_size=n_envs, device=device, seed=0)
    agent = make_agent(config, choices, env, device)
    if not agent.uses_replay:
        raise ValueError(f"algo={config.algo.name} has no replay buffer to fill")
    if steps is None:
        steps = max(8, -(-2 * getattr(config.algo, "batch_size", n_envs) // n_envs))
    agent.store(env.rollout(steps, break_when_any_done=False))
    return config, env, agent


def interleaved_ms(
    variants: dict[str, Callable[[], object]],
    rounds: int,
    per_round: int,
    *,
    warmup: int = 2,
    device: str | torch.device | None = None,
) -> dict[str, list[float]]:
    """Milliseconds per call of each variant in each of ``rounds`` rounds of ``per_round`` calls,
    after ``warmup`` untimed calls of each, the variants taking turns, so that load on a shared
    machine falls on all of them alike (compare their ratios). On a CUDA ``device`` it
    synchronises after the warm-up and before every clock read, so that a round holds the kernels
    its calls queued. The one timing loop of the benchmarks: take the median of a variant's
    rounds, or the minimum (timeit's convention: the round least disturbed by other processes)."""
    cuda = device is not None and torch.device(device).type == "cuda"

    def sync() -> None:
        if cuda:
            torch.cuda.synchronize(device)

    for run in variants.values():
        for _ in range(warmup):
            run()
    sync()
    times: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(rounds):
        for name, run in variants.items():
            start = time.perf_counter()
            for _ in range(per_round):
                run()
            sync()
            times[name].append(1e3 * (time.perf_counter() - start) / per_round)
    return times


def bench_batched(batch: int, settings: argparse.Namespace) -> dict[str, float]:
    """Steps per second of the batched env at batch size ``batch`` on ``settings.device``:
    through TorchRL's public ``env.step`` (spec checks, the ``next`` nesting) and the raw
    ``env._step``, both with one fixed random action tensordict, in ``settings.repeats`` rounds of
    ``settings.steps`` steps after ``settings.warmup`` (the two taking turns); the best round and
    the median. Episodes are not reset (a step past the horizon costs the same)."""

    env = UavBlsEnv(EnvConfig(), batch_size=batch, device=settings.device, seed=0)
    td = env.reset()
    td["action"] = env.action_spec.rand()
    times = interleaved_ms(
        {"step": partial(env.step, td), "raw": partial(env._step, td)},
        settings.repeats,
        settings.steps,
        warmup=settings.warmup,
        device=settings.device,
    )
    step_ms, raw_ms = statistics.median(times["step"]), statistics.median(times["raw"])
    return {
        "batch_size": batch,
        "steps": settings.steps,
        "step_per_s": 1e3 * batch / step_ms,
        "raw_step_per_s": 1e3 * batch / raw_ms,
        "best_step_per_s": 1e3 * batch / min(times["step"]),
        "best_raw_step_per_s": 1e3 * batch / min(times["raw"]),
        "step_ms": step_ms,
        "raw_step_ms": raw_ms,
    }


# ---------------------------------------------------------------------------- learning curves
class Curve(TrainingHook):
    """A training hook: the evaluation metrics against training wall seconds."""

    def __init__(self) -> None:
        self.points: list[dict[str, float]] = []

    def on_metrics(self, training: Training, metrics: dict[str, float]) -> None:
        if OBJECTIVE in metrics:
            self.points.append(
                {
                    "wall_s": metrics["time/train_s"],
                    "frames": training.agent.frames,
                    "updates": training.agent.updates,
                    **{
                        k: v for k, v in metrics.items() if k.startswith(("eval/", "train/")) and not k.endswith("_std")
                    },
                }
            )


def first_time_reaching(points: list[dict[str, float]], threshold: float) -> float | None:
    """The training wall seconds of a curve's first evaluation at or above ``threshold``, or None."""
    return next((p["wall_s"] for p in points if p[OBJECTIVE] >= threshold), None)


def run_trial(name: str, overrides: list[str], seed: int, budget_s: float) -> dict[str, Any]:
    """Train ``overrides`` (over :data:`TRIAL_DEFAULTS`) on ``seed`` in this process through
    ``uavbls.training.loop.Training`` for ``budget_s`` training wall seconds (``train.max_wall_s``), and
    return its record: the learning curve, the final evaluation, the references (Tour, Greedy at
    full power, random) of the run's own report on its held-out episodes, and the first time the
    curve reached Greedy and the Tour."""

    cfg = compose_train_config([*TRIAL_DEFAULTS, *overrides, f"seed={seed}", f"train.max_wall_s={budget_s}"])
    curve = Curve()
    with tempfile.TemporaryDirectory() as run_dir:
        start = time.perf_counter()  # building the run (env, agent, collector, logger) counts, as before
        result = Training(cfg, Path(run_dir), hooks=[curve]).run()
        total_s = time.perf_counter() - start
    references = result["reference_policies"]  # evaluated by the run's own report, on its episodes
    record: dict[str, Any] = {
        "trial": name,
        "overrides": overrides,
        "seed": seed,
        "frames": result["frames"],
        "updates": result["updates"],
        "total_s": total_s,
        "final": result["metrics"],
        "curve": curve.points,
        "references": {k: v[OBJECTIVE] for k, v in references.items()},
    }
    for label in ("greedy_full", "tour"):
        if label in record["references"]:
            record[f"time_to_{label}_s"] = first_time_reaching(curve.points, record["references"][label])
    return record
