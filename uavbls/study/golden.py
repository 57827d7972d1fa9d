"""Golden runs: a tiny training run per learner whose numbers, hashed, say whether code moved them.

``python -m uavbls.golden`` trains each learner of ``golden.json`` (beside this module) for a
few hundred frames of a 4-sensor env, on the paper's state and on the rich one, with one thread
and pinned AVX2 kernels, and hashes every logged number (timings excluded) and the final
evaluation. A refactor leaves each fingerprint bit-identical; a change that moves a number
changes its learner's fingerprint, which retires that learner's records in the results store
(``uavbls.study.store``). The test suite recomputes them (tests/test_store.py) and fails on a moved
one; after a deliberate change, ``python -m uavbls.golden --write`` commits the new fingerprints
and the studies retrain what moved.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import logging
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import torch

from uavbls.envs import UavBlsEnv
from uavbls.envs.config import AreaConfig, EnvConfig
from uavbls.policies.registry import make_baseline
from uavbls.policies.scoring import evaluate
from uavbls.study.store import digest

log = logging.getLogger("uavbls.study.golden")

# The committed fingerprints ship with the code they fingerprint (``--file`` reads another).
GOLDEN_FILE = Path(__file__).resolve().with_name("golden.json")
# The folder holding this package, so that a pinned child imports this very code.
PACKAGE_ROOT = Path(__file__).resolve().parents[2]

# The tiny run every fingerprint is taken on. Never change it: every record would retire.
SETTINGS = [
    "regime=per_frame",
    "env.n_sensors=4",
    "env.horizon_slots=20",
    "train.n_envs=4",
    "train.total_frames=256",
    "train.eval_every_frames=128",
    "train.checkpoint_every_frames=1_000_000",
    "train.progress=false",
    "train.plots=false",
    "eval.episodes=2",
    "model.actor_hidden=[32,32]",
    "model.critic_hidden=[32,32]",
    "model.d_model=16",
    "model.n_heads=2",
    "model.n_features=8",
    "replay.capacity=10000",
    "logger=csv",
    "device=cpu",
    "threads=1",
    "seed=0",
]
SETTINGS_BY_ALGO = {
    "ppo": ["algo.frames_per_batch=64", "algo.minibatch_size=32", "algo.epochs=2"],
    "mappo": ["algo.frames_per_batch=64", "algo.minibatch_size=32", "algo.epochs=2"],
    "ippo": ["algo.frames_per_batch=64", "algo.minibatch_size=32", "algo.epochs=2"],
    "default": ["algo.frames_per_batch=32", "algo.batch_size=32", "algo.init_random_frames=64"],
}
OBSERVATIONS = ("paper", "rich")
# The CPU kernels every fingerprint is taken with. torch, MKL and oneDNN each pick vector kernels
# by the CPU (AVX2, AVX512, ...), and the same tiny run comes out a few ulps apart on each set,
# which the hash sees; AVX2 is the widest set that x86-64 servers of the last decade share. Each
# library reads its variable once, at its first kernel, so a fingerprint is taken in a child
# process. Never change these either: every record would retire.
GOLDEN_KERNELS = "AVX2"
GOLDEN_KERNEL_ENV = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"}
RESULT_PREFIX = "pinned result: "  # marks the child's answer among whatever else it prints


class GoldenKernelsUnavailable(RuntimeError):
    """This machine's CPU cannot run the kernels the fingerprints are taken with."""


def algo_of(overrides: list[str]) -> str:
    return next((o.split("=", 1)[1] for o in overrides if o.startswith("algo=")), "sac_pp")


def golden_numbers(overrides: list[str], observation: str) -> dict[str, Any]:
    """Every number a tiny run of ``overrides`` logs (timings excluded) and its final evaluation."""
    # Here, not at the top: the training stack is only needed where a fingerprint is taken (the
    # pinned child), and every study module imports this one for its fingerprints' file.
    from uavbls.config.compose import compose_train_config
    from uavbls.training.loggers import read_metrics
    from uavbls.training.loop import Training

    settings = [*SETTINGS, *SETTINGS_BY_ALGO.get(algo_of(overrides), SETTINGS_BY_ALGO["default"])]
    cfg = compose_train_config([*overrides, *settings, f"env.observation={observation}"])
    threads = torch.get_num_threads()
    with tempfile.TemporaryDirectory() as folder:
        try:
            result = Training(cfg, Path(folder) / "run").run()
        finally:
            torch.set_num_threads(threads)
        metrics = [
            {k: v for k, v in row.items() if not k.startswith("time/")} for row in read_metrics(Path(folder) / "run")
        ]
    return {"metrics": metrics, "final": result["metrics"], "frames": result["frames"], "updates": result["updates"]}


def fingerprint(overrides: list[str]) -> str:
    """The learner's fingerprint: the hash of its tiny runs' numbers on both states, taken on
    ``GOLDEN_KERNELS``."""
    return pinned_call("uavbls.study.golden:fingerprint_here", overrides)


def fingerprint_here(overrides: list[str]) -> str:
    """``fingerprint`` in this process: only meaningful in ``pinned_call``'s child."""
    return digest({observation: golden_numbers(overrides, observation) for observation in OBSERVATIONS})


def golden_kernels_supported() -> bool:
    """Whether this CPU runs ``GOLDEN_KERNELS``: an x86-64 one with AVX2 (torch reads its flags;
    ``ATEN_CPU_CAPABILITY`` would let an older one ask for AVX2 and die of an illegal instruction)."""
    return platform.machine().lower() in ("x86_64", "amd64") and bool(torch.cpu._is_avx2_supported())


def pinned_call(function: str, *args: Any) -> str:
    """``function(*args)`` (``"module:name"``, JSON arguments, a ``str`` result) in a child process
    pinned to ``GOLDEN_KERNELS`` with one torch thread: every fingerprint of the code is taken so."""
    if not golden_kernels_supported():
        raise GoldenKernelsUnavailable(
            f"fingerprints are taken on {GOLDEN_KERNELS} kernels, which this {platform.machine()} CPU does not run: "
            "they cannot be recomputed here"
        )
    # The child imports this package, as the caller does, and runs where the caller runs.
    path = os.pathsep.join(filter(None, [str(PACKAGE_ROOT), os.environ.get("PYTHONPATH")]))
    child = subprocess.run(
        [sys.executable, "-m", "uavbls.study.golden", "--call", function, json.dumps(args)],
        env={**os.environ, **GOLDEN_KERNEL_ENV, "PYTHONPATH": path},
        capture_output=True,
        text=True,
    )
    answers = [line.removeprefix(RESULT_PREFIX) for line in child.stdout.splitlines() if line.startswith(RESULT_PREFIX)]
    if child.returncode != 0 or len(answers) != 1:
        raise RuntimeError(
            f"{function} with arguments {json.dumps(args)} failed in its pinned child process "
            f"(exit status {child.returncode}):\n{child.stderr[-4000:]}"
        )
    return answers[0]


def run_pinned_child(function: str, args: list[Any]) -> int:
    """The child process of ``pinned_call``: checks that its kernels are pinned, then prints the result."""
    kernels = torch.backends.cpu.get_cpu_capability()
    unpinned = {
        name: os.environ.get(name) for name, value in GOLDEN_KERNEL_ENV.items() if os.environ.get(name) != value
    }
    if unpinned or kernels != GOLDEN_KERNELS:
        print(
            f"the pinned child runs torch's {kernels} kernels (wants {GOLDEN_KERNELS}), and its environment "
            f"differs from {GOLDEN_KERNEL_ENV} in {unpinned}: run it through uavbls.study.golden.pinned_call",
            file=sys.stderr,
        )
        return 1
    torch.set_num_threads(1)
    module, name = function.split(":")
    print(RESULT_PREFIX + str(getattr(importlib.import_module(module), name)(*args)))
    return 0


@functools.cache  # a function of the code alone: every store block a render reads shares it
def baseline_fingerprint() -> str:
    """The numbers of a short Tour and Greedy on a tiny env, on the golden runs' pinned CPU kernels
    (scalar kernels move them): a change to the env or the baselines moves it."""
    return pinned_call("uavbls.study.golden:baseline_fingerprint_here")


def baseline_fingerprint_here() -> str:
    """``baseline_fingerprint`` in this process."""
    env = UavBlsEnv(EnvConfig(n_sensors=4, horizon_slots=20, area=AreaConfig()), batch_size=2, seed=0)
    small_planner = {"horizon": 3, "samples": 4, "iterations": 1, "elites": 2}
    scores = {name: evaluate(env, make_baseline(name, env), seed=1)[1] for name in ("tour", "greedy", "sweep")}
    scores["mpc"] = evaluate(env, make_baseline("mpc", env, **small_planner), seed=1)[1]
    # The paper's density over more slots: float32 rounding of the geometry (e.g. the cover
    # power's slant distance) shows in a few of its episodes, where the tiny env may not reach.
    dense = UavBlsEnv(EnvConfig(n_sensors=20, horizon_slots=60, area=AreaConfig()), batch_size=8, seed=0)
    scores["dense"] = {name: evaluate(dense, make_baseline(name, dense), seed=1)[1] for name in ("greedy", "tour")}
    return digest(scores)


def checkable_baseline_fingerprint() -> str | None:
    """``baseline_fingerprint``, or None on a CPU that cannot take it (logged): a report then reads
    the stored baseline records unchecked, while evaluating a baseline needs the fingerprint."""
    try:
        return baseline_fingerprint()
    except GoldenKernelsUnavailable as reason:
        log.warning("%s; the stored baseline records are read unchecked", reason)
        return None


def platform_info() -> dict[str, Any]:
    """This process's torch and CPU kernels, for the record it writes: torch, MKL and oneDNN pick
    vector kernels by the CPU, and a run comes out a few ulps apart on each set (this module
    pins them for its fingerprints; a study run takes the machine's own). MKL's and oneDNN's own
    choice is not observable; their pinning variables are recorded when set."""
    return {
        "machine": platform.machine(),
        "torch": torch.__version__,
        "aten_kernels": torch.backends.cpu.get_cpu_capability(),
        "kernel_env": {name: os.environ[name] for name in GOLDEN_KERNEL_ENV if name in os.environ},
    }


def read_golden(path: Path = GOLDEN_FILE) -> dict[str, Any]:
    if not path.exists():
        raise SystemExit(f"{path} does not exist: pass the golden fingerprints' file (python -m uavbls.golden --file)")
    return json.loads(path.read_text())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m uavbls.golden", description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help="write the recomputed fingerprints to the golden file")
    parser.add_argument("--file", type=Path, default=GOLDEN_FILE)
    parser.add_argument("learners", nargs="*", help="learners to recompute (default: all in the file)")
    parser.add_argument("--call", nargs=2, metavar=("MODULE:FUNCTION", "ARGS"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.call is not None:  # the child process of pinned_call
        return run_pinned_child(args.call[0], json.loads(args.call[1]))
    golden = read_golden(args.file)
    moved = []
    for name, entry in golden["learners"].items():
        if args.learners and name not in args.learners:
            continue
        now = fingerprint(entry["overrides"])
        status = "unchanged" if now == entry["fingerprint"] else f"MOVED (was {entry['fingerprint']})"
        print(f"{name:<16}{now}  {status}")
        if now != entry["fingerprint"]:
            moved.append(name)
            entry["fingerprint"] = now
    if args.write:
        args.file.write_text(json.dumps(golden, indent=1) + "\n")
        print(f"wrote {args.file}: the records of {moved or 'no learner'} are retired")
    return 1 if moved and not args.write else 0


if __name__ == "__main__":
    sys.exit(main())
