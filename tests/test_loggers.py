"""The logger backends (TorchRL's loggers): what a run logs arrives in each backend's own files,
read back by that backend's own reader (TensorBoard's EventAccumulator, the csv module), not by our code."""

from __future__ import annotations

import csv
import json

import pytest
from conftest import REPO, run_cli, tiny_overrides

from uavbls.config.schema import LoggerConfig
from uavbls.config.validation import ConfigError
from uavbls.training.loggers import RunLogger, read_metrics, truncate_metrics


def event_scalars(folder) -> dict[str, list[tuple[int, float]]]:
    """The scalars of the one TensorBoard run under ``folder`` (its hparams live in a sub-run of their own)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    scalars = {}
    for events in {p.parent for p in folder.rglob("events.out.tfevents.*")}:
        accumulator = EventAccumulator(str(events))
        accumulator.Reload()
        for tag in accumulator.Tags()["scalars"]:
            assert tag not in scalars
            scalars[tag] = [(e.step, e.value) for e in accumulator.Scalars(tag)]
    return scalars


def csv_scalars(run_dir) -> dict[str, list[tuple[int, float]]]:
    """TorchRL's CSVLogger files: ``csv/scalars/<namespace>/<name>.csv``, rows ``step,value``."""
    folder = run_dir / "csv" / "scalars"
    scalars = {}
    for path in sorted(folder.rglob("*.csv")):
        with path.open(newline="") as file:
            scalars[path.relative_to(folder).with_suffix("").as_posix()] = [
                (int(s), float(v)) for s, v in csv.reader(file)
            ]
    return scalars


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


def test_csv_backend_writes_torchrls_one_file_per_metric(tmp_path):
    config = {"env": {"n_sensors": 4}, "model": {"actor_hidden": [32, 32]}, "seed": 0}
    logger = RunLogger(LoggerConfig(backend="csv"), tmp_path, config=config, group="g", name="run")
    logger.log({"train/loss_actor": 0.5, "eval/fairness": 0.75}, step=32)
    logger.log({"train/loss_actor": 0.25}, step=64)
    logger.close()
    assert csv_scalars(tmp_path) == {"train/loss_actor": [(32, 0.5), (64, 0.25)], "eval/fairness": [(32, 0.75)]}
    hparams = (tmp_path / "csv" / "texts" / "hparams0.txt").read_text().splitlines()
    assert hparams == ["env.n_sensors: 4", "model.actor_hidden: [32, 32]", "seed: 0"]
    assert not (tmp_path / "metrics.csv").exists()


def test_resume_truncation_cuts_the_csv_files_too(tmp_path):
    logger = RunLogger(LoggerConfig(backend="csv"), tmp_path, config={}, group="g", name="run")
    for step in (32, 64, 96):
        logger.log({"train/loss_actor": step / 100, "eval/fairness": 0.5}, step=step)
    logger.close()
    with (tmp_path / "csv" / "scalars" / "eval" / "fairness.csv").open("a") as file:
        file.write("128,0.")  # the run died mid-write
    truncation = truncate_metrics(tmp_path, after_step=64)
    assert (truncation.kept, truncation.dropped) == (2, 1)
    assert csv_scalars(tmp_path) == {
        "train/loss_actor": [(32, 0.32), (64, 0.64)],
        "eval/fairness": [(32, 0.5), (64, 0.5)],
    }
    resumed = RunLogger(LoggerConfig(backend="csv"), tmp_path, config={}, group="g", name="run")
    resumed.log({"train/loss_actor": 0.96}, step=96)  # logged again by the resumed run
    resumed.close()
    assert csv_scalars(tmp_path)["train/loss_actor"] == [(32, 0.32), (64, 0.64), (96, 0.96)]
    assert [r["step"] for r in read_metrics(tmp_path)] == [32, 64, 96]


def test_a_malformed_csv_row_refuses_the_truncation_before_anything_is_rewritten(tmp_path):
    (tmp_path / "metrics.jsonl").write_text(json.dumps({"step": 32, "train/x": 1.0}) + "\n")
    (tmp_path / "csv" / "scalars" / "train").mkdir(parents=True)
    (tmp_path / "csv" / "scalars" / "train" / "x.csv").write_text("32,1.0\nstep,value\n64,1.0\n")
    with pytest.raises(ValueError, match=r"line 2 of .*x\.csv is not 'step,value'"):
        truncate_metrics(tmp_path, after_step=0)
    assert [r["step"] for r in read_metrics(tmp_path)] == [32]


def test_a_backend_that_fails_to_start_or_to_log_warns_once_and_the_jsonl_log_goes_on(tmp_path, monkeypatch):
    blocked = tmp_path / "blocked"
    blocked.mkdir()
    (blocked / "csv").write_text("a file where the csv folder would go")
    with pytest.warns(RuntimeWarning, match="csv could not start"):
        logger = RunLogger(LoggerConfig(backend="csv"), blocked, config={}, group="g", name="run")
    logger.log({"train/x": 1.0}, step=32)
    logger.close()
    assert [r["step"] for r in read_metrics(blocked)] == [32]

    logger = RunLogger(LoggerConfig(backend="csv"), tmp_path, config={}, group="g", name="run")

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(logger._backend, "log_metrics", broken)
    with pytest.warns(RuntimeWarning, match=r"csv logging failed \(OSError: disk full\)") as caught:
        for step in (32, 64, 96):
            logger.log({"train/x": 1.0}, step=step)
    assert len([w for w in caught if issubclass(w.category, RuntimeWarning)]) == 1
    logger.log_image("eval/trajectory", tmp_path / "missing.png", step=96)
    logger.close()
    assert [r["step"] for r in read_metrics(tmp_path)] == [32, 64, 96]


def test_wandb_offline_resumes_the_run_id_with_the_configured_run(tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.delenv("WANDB_MODE", raising=False)
    cfg = LoggerConfig(backend="wandb", mode="offline", project="p", tags=["t1"])
    config = {"env": {"n_sensors": 4}, "seed": 0}
    logger = RunLogger(cfg, tmp_path, config=config, group="sac-n4", name="sac-s0")
    assert logger.run_id is not None
    run = logger._backend.experiment
    assert (run.project, run.group, run.name, list(run.tags)) == ("p", "sac-n4", "sac-s0", ["t1"])
    assert dict(run.config)["env"] == {"n_sensors": 4}  # TorchRL's package metadata does not replace it
    logger.log({"train/loss_actor": 0.5}, step=32)
    logger.close()
    first = logger.run_id
    resumed = RunLogger(cfg, tmp_path, config=config, group="sac-n4", name="sac-s0", run_id=first)
    assert resumed.run_id == first
    resumed.log({"train/loss_actor": 0.25}, step=64)
    resumed.close()
    assert [r["step"] for r in read_metrics(tmp_path)] == [32, 64]
    assert len(list((tmp_path / "wandb").glob(f"offline-run-*-{first}"))) == 2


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


@pytest.mark.slow
def test_logger_csv_through_the_cli_logs_what_metrics_jsonl_holds(tmp_path):
    run_dir = tmp_path / "run"
    overrides = [o for o in tiny_overrides("sac") if o != "logger=none"]
    result = run_cli("uavbls.train", [*overrides, "logger=csv", f"hydra.run.dir={run_dir}"], cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    scalars = csv_scalars(run_dir)
    logged = [(r["step"], r["eval/episode_reward"]) for r in read_metrics(run_dir) if "eval/episode_reward" in r]
    assert logged and scalars["eval/episode_reward"] == [(s, pytest.approx(v)) for s, v in logged]


def test_the_training_curve_draws_the_reference_levels_and_short_step_ticks():
    from uavbls.training.plots import short_count, training_curve_figure

    assert [short_count(v) for v in (512, 50_000, 150_000, 1_500_000, 409_600)] == [
        "512",
        "50k",
        "150k",
        "1.5M",
        "410k",
    ]
    records = [{"step": s, "eval/episode_reward": r} for s, r in ((51_200, -50.0), (204_800, 120.0), (409_600, 270.0))]
    figure = training_curve_figure(records, levels={"tour": 259.8, "greedy_full": 209.0})
    reward = figure.axes[0]
    labels = [line.get_label() for line in reward.get_lines()]
    assert labels == ["eval/episode_reward", "Tour +259.8", "Greedy (P_max) +209.0"]
    assert [line.get_ydata()[0] for line in reward.get_lines()[1:]] == [259.8, 209.0]
    bottom = figure.axes[2].xaxis.get_major_formatter()
    assert bottom(200_000, 0) == "200k"  # not "200000" run into its neighbours
    import matplotlib.pyplot as plt

    plt.close(figure)
