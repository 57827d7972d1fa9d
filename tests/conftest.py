"""Shared fixtures: compose the real Hydra config and shrink it for fast tests."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

# Inductor compiles on one thread per xdist worker, as torch runs on one (below): its default
# pool of a process per core would only contend with the other worker on 2 cores.
os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")

import pytest
import torch
from filelock import FileLock
from hydra import compose, initialize_config_dir

from uavbls.config.schemas import register_configs

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"

# A small scenario and budget that every algorithm can train on in seconds.
TINY = [
    "env.n_sensors=4",
    "env.horizon_slots=20",
    "train.n_envs=4",
    "train.total_frames=256",
    "train.eval_every_frames=128",
    "train.checkpoint_every_frames=128",
    "train.progress=false",
    "train.plots=false",  # a second or more per run; the tests of the figures turn them on
    "eval.episodes=2",
    "model.actor_hidden=[32,32]",
    "model.critic_hidden=[32,32]",
    "model.d_model=16",
    "model.n_heads=2",
    "model.n_features=8",
    "replay.capacity=10000",
    "logger=none",
]

TINY_ALGO = {
    "ppo": ["algo.frames_per_batch=64", "algo.minibatch_size=32", "algo.epochs=2"],
    "default": ["algo.frames_per_batch=32", "algo.batch_size=32", "algo.init_random_frames=64"],
}

register_configs()
torch.set_num_threads(1)  # tests run on a shared 2-core machine


def pytest_collection_modifyitems(config, items):
    # Slow tests first: xdist hands ungrouped tests out in this order (loadgroup sends multi-test
    # xdist_groups first), and a long one started last keeps the suite waiting on one worker.
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


def tiny_overrides(algo: str) -> list[str]:
    from uavbls.algos import get_algorithm

    on_policy = not get_algorithm(algo).uses_replay  # ppo and the fleet's mappo and ippo
    return [f"algo={algo}", *TINY, *TINY_ALGO["ppo" if on_policy else "default"]]


@pytest.fixture
def compose_config():
    def _compose(overrides: list[str] | None = None):
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            return compose("config", overrides=overrides or [])

    return _compose


def run_cli(module: str, args: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run ``python -m <module> <args>`` as a user would, one torch thread, wandb off."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled", "PYTHONWARNINGS": "ignore"}
    return subprocess.run(
        [sys.executable, "-m", module, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


def wait_for_checkpoint_past(run_dir: Path, step: int, timeout_s: float = 120) -> None:
    """Wait until a training run in ``run_dir`` holds a checkpoint and has logged past ``step``
    (the moment tests stop or kill it mid-run)."""
    from uavbls.training.loggers import read_metrics

    deadline = time.time() + timeout_s
    while time.time() < deadline:
        steps = [r["step"] for r in read_metrics(run_dir)] if (run_dir / "metrics.jsonl").exists() else []
        if (run_dir / "checkpoints" / "latest.json").exists() and steps and steps[-1] >= step:
            return
        time.sleep(0.1)


class TinyRuns:
    """Tiny runs, one per algorithm, trained by the real CLI (``tiny_overrides(algo)`` with plots
    on) once per test session and shared by every xdist worker: tests that only read a run use
    :meth:`path`; tests that change it (resume it, evaluate into it, plant files) take a
    :meth:`copy`."""

    def __init__(self, root: Path):
        self.root = root
        root.mkdir(parents=True, exist_ok=True)

    def path(self, algo: str) -> Path:
        run_dir = self.root / algo
        with FileLock(str(self.root / f"{algo}.lock")):  # one worker trains it, the other waits
            if not (self.root / f"{algo}.stdout").exists():
                shutil.rmtree(run_dir, ignore_errors=True)
                args = [*tiny_overrides(algo), "train.plots=true", f"hydra.run.dir={run_dir}"]
                result = run_cli("uavbls.train", args, cwd=REPO)
                assert result.returncode == 0, result.stderr[-3000:]
                (self.root / f"{algo}.stdout").write_text(result.stdout)
        return run_dir

    def stdout(self, algo: str) -> str:
        """What the CLI printed when it trained the run."""
        self.path(algo)
        return (self.root / f"{algo}.stdout").read_text()

    def copy(self, algo: str, destination: Path) -> Path:
        shutil.copytree(self.path(algo), destination)
        return destination


@pytest.fixture(scope="session")
def tiny_runs(request, tmp_path_factory) -> TinyRuns:
    # xdist workers each have their own base folder under one per-session parent: share that
    base = tmp_path_factory.getbasetemp()
    worker = hasattr(request.config, "workerinput")
    return TinyRuns((base.parent if worker else base) / "tiny_runs")
