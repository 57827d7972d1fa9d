"""The logger backends: what a run logs arrives in each backend's own files, read back by that
backend's own reader (TensorBoard's EventAccumulator, the csv module), not by our code."""

from __future__ import annotations

import csv
import json

import pytest
from conftest import REPO, run_cli, tiny_overrides

from uavbls.config import LoggerConfig
from uavbls.loggers import RunLogger, read_metrics
from uavbls.validation import ConfigError


def event_scalars(folder) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (events,) = [p.parent for p in folder.rglob("events.out.tfevents.*")]
    accumulator = EventAccumulator(str(events))
    accumulator.Reload()
    return {tag: [(e.step, e.value) for e in accumulator.Scalars(tag)] for tag in accumulator.Tags()["scalars"]}


def test_tensorboard_backend_writes_the_logged_scalars_at_their_steps(tmp_path):
    pytest.importorskip("tensorboard")
    logger = RunLogger(LoggerConfig(backend="tensorboard"), tmp_path, config={}, group="g", name="run")
    logger.log({"train/loss_actor": 0.5, "eval/episode_reward": -3.25}, step=64)
    logger.log({"train/loss_actor": 0.25}, step=128)
    logger.close()
    scalars = event_scalars(tmp_path / "tensorboard")
    assert scalars["train/loss_actor"] == [(64, 0.5), (128, 0.25)]
    assert scalars["eval/episode_reward"] == [(64, -3.25)]
    assert [r["step"] for r in read_metrics(tmp_path)] == [64, 128]  # metrics.jsonl is written too


def test_csv_backend_writes_one_row_per_metric(tmp_path):
    logger = RunLogger(LoggerConfig(backend="csv"), tmp_path, config={}, group="g", name="run")
    logger.log({"train/loss_actor": 0.5, "eval/fairness": 0.75}, step=32)
    logger.close()
    with (tmp_path / "metrics.csv").open() as file:
        rows = list(csv.DictReader(file))
    assert [(r["step"], r["metric"], float(r["value"])) for r in rows] == [
        ("32", "train/loss_actor", 0.5),
        ("32", "eval/fairness", 0.75),
    ]


def test_an_unknown_backend_is_refused_naming_the_choices():
    with pytest.raises(ConfigError, match="'wandb', 'tensorboard', 'csv' or 'none'"):
        LoggerConfig(backend="tensorbord")


@pytest.mark.slow
def test_logger_tensorboard_through_the_cli_logs_what_metrics_jsonl_holds(tmp_path):
    pytest.importorskip("tensorboard")
    run_dir = tmp_path / "run"
    overrides = [o for o in tiny_overrides("sac") if o != "logger=none"]
    result = run_cli("uavbls.train", [*overrides, "logger=tensorboard", f"hydra.run.dir={run_dir}"], cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    scalars = event_scalars(run_dir / "tensorboard")
    logged = [(r["step"], r["eval/episode_reward"]) for r in read_metrics(run_dir) if "eval/episode_reward" in r]
    assert logged and scalars["eval/episode_reward"] == [(s, pytest.approx(v)) for s, v in logged]
    assert json.loads((run_dir / "eval_summary.json").read_text())["algo"] == "sac"
