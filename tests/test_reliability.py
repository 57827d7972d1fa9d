"""Crashes lose nothing, bad checkpoints are refused, runs are deterministic."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO, run_cli, tiny_overrides, wait_for_checkpoint_past

from uavbls.training.checkpoint import load_checkpoint
from uavbls.training.loggers import read_metrics

# 4 envs × 20-slot episodes, 8 steps per batch: every env ends an episode each 160 frames.
RESUMABLE = [
    *tiny_overrides("sac_pp"),
    "train.total_frames=640",
    "train.checkpoint_every_frames=160",
    "train.eval_every_frames=160",
    "algo.utd_ratio=0.5",
]


def train_args(run_dir: Path, *extra: str) -> list[str]:
    return [*RESUMABLE, *extra, f"hydra.run.dir={run_dir}"]


def comparable(run_dir: Path) -> tuple[dict, list[tuple]]:
    summary = json.loads((run_dir / "eval_summary.json").read_text())
    records = [tuple(sorted((k, v) for k, v in r.items() if not k.startswith("time/"))) for r in read_metrics(run_dir)]
    return {k: summary[k] for k in ("metrics", "per_episode", "frames", "updates")}, records


@pytest.mark.slow
def test_a_killed_run_resumes_to_the_result_of_an_uninterrupted_run(tmp_path):
    reference = tmp_path / "reference"
    assert run_cli("uavbls.train", train_args(reference), cwd=REPO).returncode == 0

    killed = tmp_path / "killed"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled", "PYTHONWARNINGS": "ignore"}
    process = subprocess.Popen(
        [sys.executable, "-m", "uavbls.train", *train_args(killed)],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    wait_for_checkpoint_past(killed, 320)  # kill once a mid-run checkpoint exists and training went past it
    assert process.poll() is None, "the run ended before it could be killed"
    process.send_signal(signal.SIGKILL)
    process.wait()
    checkpoint_frames = load_checkpoint(killed / "checkpoints" / "latest.json")["agent"]["counters"]["frames"]
    assert 0 < checkpoint_frames < 640

    resumed = run_cli("uavbls.train", [f"resume={killed}"], cwd=REPO)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"at frame {checkpoint_frames}" in resumed.stdout
    summary, records = comparable(killed)
    reference_summary, reference_records = comparable(reference)
    steps = [dict(r)["step"] for r in records]
    assert steps == sorted(set(steps)), "the metrics log has duplicated steps"
    assert records == reference_records, "the resumed metrics log differs from the uninterrupted run's"
    assert summary == reference_summary, "the resumed run does not end where the uninterrupted one does"
    # The clock continues across the resume: the run's seconds count both processes.
    elapsed = [r["time/elapsed_s"] for r in read_metrics(killed) if "time/elapsed_s" in r]
    trained = [r["time/train_s"] for r in read_metrics(killed) if "time/train_s" in r]
    assert elapsed == sorted(elapsed) and trained == sorted(trained), "time/ metrics restarted at the resume"


@pytest.mark.slow
def test_same_config_and_seed_give_identical_metrics(tiny_runs, tmp_path):
    # the shared tiny run's own command, run again in another process
    args = [*tiny_overrides("sac"), "train.plots=true", f"hydra.run.dir={tmp_path / 'again'}"]
    assert run_cli("uavbls.train", args, cwd=REPO).returncode == 0
    assert comparable(tiny_runs.path("sac")) == comparable(tmp_path / "again")


@pytest.mark.slow
def test_evaluate_refuses_a_checkpoint_of_another_environment(tiny_runs, tmp_path):
    small, large = tiny_runs.copy("sac", tmp_path / "small"), tmp_path / "large"  # 4 sensors, 5 sensors
    args = [*tiny_overrides("sac"), "env.n_sensors=5", "train.total_frames=128", f"hydra.run.dir={large}"]
    assert run_cli("uavbls.train", args, cwd=REPO).returncode == 0
    result = run_cli(
        "uavbls.evaluate", [f"run_dir={small}", f"checkpoint={large / 'checkpoints' / 'latest.json'}"], cwd=REPO
    )
    assert result.returncode == 2
    assert "env.n_sensors=5" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.slow
def test_a_non_finite_loss_stops_training_with_a_diagnostic_checkpoint(tmp_path):
    # A reward weight of 1e39 overflows float32 rewards to inf, and with them the critic loss.
    run_dir = tmp_path / "nan"
    result = run_cli(
        "uavbls.train",
        [*tiny_overrides("sac"), "env.reward.beta=1e39", "train.total_frames=640", f"hydra.run.dir={run_dir}"],
        cwd=REPO,
    )
    assert result.returncode == 3, result.stderr[-2000:]
    assert "non-finite" in result.stderr and "at frame" in result.stderr and "Traceback" not in result.stderr
    assert (run_dir / "checkpoints" / "diagnostic_nonfinite.json").exists()


@pytest.mark.slow
def test_an_unreachable_wandb_server_does_not_stop_training(tmp_path):
    run_dir = tmp_path / "offline"
    env_overrides = {"WANDB_BASE_URL": "http://127.0.0.1:9", "WANDB_API_KEY": "x" * 40}
    args = [
        *tiny_overrides("sac"),
        "logger=wandb",
        "logger.mode=online",
        "logger.init_timeout_s=5",
        "train.total_frames=128",
        f"hydra.run.dir={run_dir}",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", **env_overrides}
    env.pop("WANDB_MODE", None)
    start = time.time()
    result = subprocess.run(
        [sys.executable, "-m", "uavbls.train", *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=180
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "wandb could not start" in result.stderr
    assert (run_dir / "eval_summary.json").exists() and read_metrics(run_dir)
    assert time.time() - start < 120


@pytest.mark.slow
def test_resuming_a_finished_run_only_evaluates(tiny_runs, tmp_path):
    run_dir = tiny_runs.copy("sac", tmp_path / "done")
    frames = json.loads((run_dir / "eval_summary.json").read_text())["frames"]
    (run_dir / "eval_summary.json").unlink()  # died before the final evaluation was written
    result = run_cli(
        "uavbls.train", [f"resume={run_dir}", f"hydra.run.dir={run_dir}", "hydra.output_subdir=null"], cwd=REPO
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads((run_dir / "eval_summary.json").read_text())["frames"] == frames


@pytest.mark.parametrize(
    ("extra", "stopped", "frames"),
    [
        # window 1 compares the 2nd evaluation (frame 128) with the 1st (64); any change is below 1e9
        (["train.plateau_window=1", "train.plateau_tolerance=1e9"], "plateau", 128),
        (["train.max_wall_s=1e-9"], "max_wall_s", 32),  # out of time after the first batch of 32
        (["train.total_frames=96"], "total_frames", 96),
    ],
)
def test_the_summary_says_what_ended_training(compose_config, tmp_path, extra, stopped, frames):
    from uavbls.training.loop import Training

    cfg = compose_config(
        [*tiny_overrides("sac"), "train.total_frames=100000", "train.eval_every_frames=64", "train.plots=false", *extra]
    )
    result = Training(cfg, tmp_path).run()
    assert (result["stopped"], result["frames"]) == (stopped, frames)
    assert json.loads((tmp_path / "eval_summary.json").read_text())["stopped"] == stopped


def test_resuming_a_run_that_stopped_at_its_plateau_only_evaluates(compose_config, tmp_path):
    from uavbls.training.loop import Training

    cfg = compose_config(
        [
            *tiny_overrides("sac"),
            "train.total_frames=100000",
            "train.eval_every_frames=64",
            "train.plots=false",
            "train.plateau_window=1",
            "train.plateau_tolerance=1e9",
        ]
    )
    assert Training(cfg, tmp_path).run()["frames"] == 128
    (tmp_path / "eval_summary.json").unlink()  # died before the final evaluation was written
    resumed = Training(cfg, tmp_path, resume=True).run()
    assert (resumed["frames"], resumed["stopped"]) == (128, "plateau")
