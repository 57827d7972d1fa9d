"""Sweeps (docs/sweeps.md): the sweep and launcher configs compose, 2-job multiruns finish under the
joblib and submitit-local launchers (and Optuna when installed), and experiments/sweep_pareto
aggregates full and partial sweeps."""

from __future__ import annotations

import csv
import importlib.util
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import CONF, REPO, run_cli, tiny_overrides
from hydra import compose, initialize_config_dir
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf

sys.path.insert(0, str(REPO))
from experiments.sweep_pareto import NO_SUMMARY, NOT_STARTED, non_dominated, report
from experiments.sweep_pareto import main as sweep_pareto
from uavbls.config.schema import Config

HAS_OPTUNA = importlib.util.find_spec("hydra_plugins.hydra_optuna_sweeper") is not None
needs_optuna = pytest.mark.skipif(
    not HAS_OPTUNA, reason='hydra-optuna-sweeper not installed (pip install -e ".[optuna]")'
)
TWO_JOBS = ["env.reward.alpha=0.5,2", "env.reward.beta=1", "env.reward.gamma=1", "seed=0"]


def compose_with_hydra(overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=overrides, return_hydra_config=True)


def grid_size(params) -> int:
    overrides = OverridesParser.create().parse_overrides([f"{key}={value}" for key, value in params.items()])
    return len(BasicSweeper.split_arguments(overrides, max_batch_size=None)[0])


# ---- configs


def test_no_sweep_by_default():
    cfg = compose_with_hydra([])
    assert cfg.hydra.runtime.choices.sweep is None
    assert cfg.logger.group is None and not cfg.hydra.sweeper.params
    assert cfg.threads == Config().threads  # the schema default, untouched by any sweep file


def test_reward_weights_sweep_composes():
    cfg = compose_with_hydra(["sweep=reward_weights"])
    assert str(cfg.hydra.mode) == "MULTIRUN" or cfg.hydra.mode.name == "MULTIRUN"
    params = cfg.hydra.sweeper.params
    assert set(params) == {"env.reward.alpha", "env.reward.beta", "env.reward.gamma", "seed"}
    assert grid_size(params) == 3 * 3 * 2 * 3
    sweep = OmegaConf.to_container(cfg.hydra.sweep, resolve=False)
    assert sweep["dir"].startswith("multirun/reward_weights/")
    assert cfg.logger.group == "reward_weights" and cfg.threads == 1
    assert cfg.train.checkpoint_replay is False and cfg.train.total_frames == compose_with_hydra([]).train.total_frames


@needs_optuna
@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # optuna 2.10 imports SQLAlchemy 2's moved names
def test_optuna_sweep_composes():
    from hydra_plugins.hydra_optuna_sweeper._impl import create_optuna_distribution_from_override

    cfg = compose_with_hydra(["sweep=optuna_sac_pp"])
    sweeper = cfg.hydra.sweeper
    assert sweeper._target_.endswith("OptunaSweeper") and sweeper.direction == "maximize"
    assert sweeper.sampler._target_ == "optuna.samplers.TPESampler"
    assert cfg.algo.name == "sac_pp" and cfg.replay.kind == "prioritized" and cfg.logger.group == "optuna_sac_pp"
    overrides = OverridesParser.create().parse_overrides([f"{key}={value}" for key, value in sweeper.params.items()])
    space = {o.get_key_element(): create_optuna_distribution_from_override(o) for o in overrides}
    assert set(space) == {"algo.lr_actor", "algo.lr_critic", "replay.alpha"}
    for key in ("algo.lr_actor", "algo.lr_critic"):
        assert type(space[key]).__name__ == "LogUniformDistribution" and (space[key].low, space[key].high) == (
            1e-5,
            1e-3,
        )
    assert (space["replay.alpha"].low, space["replay.alpha"].high) == (0.0, 1.0)


def test_slurm_launcher_config_composes_and_renders_sbatch(tmp_path, monkeypatch):
    """The cluster launcher cannot run here; its fields must compose and be accepted by submitit."""
    import submitit
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf

    cfg = compose_with_hydra(
        [
            "sweep=reward_weights",
            "hydra/launcher=slurm_cluster",
            "hydra.launcher.partition=gpu",
            f"hydra.sweep.dir={tmp_path}",
        ]
    )
    launcher = cfg.hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    assert (
        launcher.partition,
        launcher.timeout_min,
        launcher.cpus_per_task,
        launcher.gpus_per_node,
        launcher.mem_gb,
    ) == ("gpu", 240, 4, 1, 16)
    assert launcher.array_parallelism == 32 and launcher.max_num_timeout == 0

    # The parameters exactly as SlurmLauncher.launch hands them to submitit, rendered to an sbatch
    # script (a stub `srun` on PATH satisfies the executor's cluster check; nothing is submitted).
    stub = tmp_path / "bin"
    stub.mkdir()
    (stub / "srun").write_text("#!/bin/sh\nexit 0\n")
    (stub / "srun").chmod(0o755)
    monkeypatch.setenv("PATH", f"{stub}:{Path(sys.executable).parent}:/usr/bin:/bin")
    params = OmegaConf.to_container(launcher, resolve=False)
    params.pop("_target_")
    params["name"] = "uavbls"  # ${hydra.job.name}, set when the app runs
    folder = str(tmp_path / ".submitit" / "%j")
    executor = submitit.AutoExecutor(
        cluster="slurm", folder=folder, slurm_max_num_timeout=params.pop("max_num_timeout")
    )
    params.pop("submitit_folder")
    base = set(OmegaConf.structured(BaseQueueConf).keys())
    executor.update_parameters(**{key if key in base else f"slurm_{key}": value for key, value in params.items()})
    sbatch = executor._executor._make_submission_file_text("python -u -m submitit.core._submit", "uid")
    for line in (
        "--partition=gpu",
        "--time=240",
        "--cpus-per-task=4",
        "--gpus-per-node=1",
        "--mem=16GB",
        "--job-name=uavbls",
    ):
        assert f"#SBATCH {line}" in sbatch


# ---- Pareto aggregation (no training)


def test_non_dominated_on_hand_made_points():
    # (data, energy): maximise data, minimise energy
    points = {"a": (10, 5), "b": (8, 5), "c": (12, 7), "d": (12, 8), "e": (10, 5), "f": (1, 1), "g": (0, 1)}
    data, energy = zip(*points.values())
    front = dict(zip(points, non_dominated(data, energy)))
    # b: a has more data at the same energy; d: c has the same data for less energy; g: f beats it on
    # data at the same energy; a and e tie, so neither dominates the other.
    assert front == {"a": True, "b": False, "c": True, "d": False, "e": True, "f": True, "g": False}
    assert non_dominated([3.0], [2.0]).tolist() == [True]


def fake_job(folder: Path, alpha: float, seed: int, data_bits: float | None) -> None:
    folder.mkdir(parents=True)
    overrides = [f"env.reward.alpha={alpha:g}", f"seed={seed}", "env.reward.beta=1"]
    OmegaConf.save(OmegaConf.create(overrides), folder / "overrides.yaml")
    OmegaConf.save(
        OmegaConf.create({"env": {"reward": {"alpha": alpha, "beta": 1.0, "gamma": 1.0}}, "seed": seed}),
        folder / "config.yaml",
    )
    if data_bits is not None:
        metrics = {"eval/data_bits": data_bits, "eval/energy_J": 3e4 / alpha, "eval/fairness": 0.5}
        (folder / "eval_summary.json").write_text(json.dumps({"metrics": metrics}))


def test_partial_sweep_reports_missing_jobs_and_aggregates_the_rest(tmp_path, capsys):
    from experiments.sweep_pareto import main

    # The grid of multirun.yaml has 4 jobs: two finished, one started without a summary, one absent.
    OmegaConf.save(
        OmegaConf.create(
            {
                "hydra": {
                    "sweeper": {
                        "_target_": "hydra._internal.core_plugins.basic_sweeper.BasicSweeper",
                        "params": {"env.reward.alpha": "0.5,2", "seed": "0,1"},
                    },
                    "overrides": {"task": ["env.reward.beta=1"]},
                }
            }
        ),
        tmp_path / "multirun.yaml",
    )
    fake_job(tmp_path / "0", 0.5, 0, 2e6)
    fake_job(tmp_path / "1", 0.5, 1, 4e6)
    fake_job(tmp_path / "2", 2.0, 0, None)
    (tmp_path / "0" / "evaluation").mkdir()  # a job's own sub-folders are not jobs
    (tmp_path / "0" / "evaluation" / "eval_summary.json").write_text("{}")

    result = report(tmp_path, n_boot=200)
    missing = {
        (job.path.name if job.path else " ".join(sorted(job.overrides))): job.status for job in result["missing"]
    }
    assert missing == {"2": NO_SUMMARY, "env.reward.alpha=2 env.reward.beta=1 seed=1": NOT_STARTED}
    [point] = result["points"]
    assert point.setting == (0.5, 1.0, 1.0) and point.seeds == [0, 1] and not point.dominated
    data = point.intervals["eval/data_bits"]
    assert data.estimate == pytest.approx(3e6) and 2e6 <= data.low <= data.estimate <= data.high <= 4e6

    with (tmp_path / "pareto.csv").open() as file:
        [row] = list(csv.DictReader(file))
    assert row["n_seeds"] == "2" and float(row["data_bits_mean"]) == pytest.approx(3e6) and row["dominated"] == "False"
    with (tmp_path / "pareto_jobs.csv").open() as file:
        statuses = sorted(r["status"] for r in csv.DictReader(file))
    assert statuses == sorted(["done", "done", NO_SUMMARY, NOT_STARTED])
    assert (tmp_path / "pareto.png").stat().st_size > 0

    assert main([str(tmp_path), "--n-boot", "200"]) == 0
    out = capsys.readouterr().out
    assert f"missing: 2: {NO_SUMMARY}" in out and "2/4 jobs finished; 2 missing" in out


# ---- real multiruns through the CLI


def check_sweep(sweep_dir: Path, n_jobs: int, capsys) -> list[Path]:
    job_dirs = sorted(p.parent for p in sweep_dir.glob("*/eval_summary.json"))
    assert len(job_dirs) == n_jobs, sorted(p.name for p in sweep_dir.iterdir())
    alphas = sorted(OmegaConf.load(d / "config.yaml").env.reward.alpha for d in job_dirs)
    assert alphas == [0.5, 2.0]
    assert (sweep_dir / "multirun.yaml").is_file()
    capsys.readouterr()
    assert sweep_pareto([str(sweep_dir), "--n-boot", "200"]) == 0  # its CLI, in this process
    printed = capsys.readouterr().out
    assert (sweep_dir / "pareto.png").stat().st_size > 0
    with (sweep_dir / "pareto.csv").open() as file:
        rows = list(csv.DictReader(file))
    assert sorted(float(r["env.reward.alpha"]) for r in rows) == [0.5, 2.0] and all(r["n_seeds"] == "1" for r in rows)
    assert not np.all([r["dominated"] == "True" for r in rows])  # some setting is always on the front
    assert f"{n_jobs}/{n_jobs} jobs finished; 0 missing" in printed
    return job_dirs


def run_sweep(sweep_dir: Path, *args: str) -> Path:
    """``python -m uavbls.train <args>`` on the tiny SAC-PP setup, writing into ``sweep_dir``."""
    result = run_cli("uavbls.train", [*args, *tiny_overrides("sac_pp"), f"hydra.sweep.dir={sweep_dir}"], cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    return sweep_dir


@pytest.fixture(scope="module")
def joblib_sweep(tmp_path_factory) -> Path:
    sweep_dir = tmp_path_factory.mktemp("joblib") / "sweep"
    return run_sweep(sweep_dir, "sweep=reward_weights", *TWO_JOBS, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")


@pytest.mark.slow
@pytest.mark.xdist_group("joblib_sweep")  # one worker runs the module-scoped sweep once for both
def test_reward_weights_sweep_with_joblib(joblib_sweep, capsys):
    for job_dir in check_sweep(joblib_sweep, 2, capsys):
        config = OmegaConf.load(job_dir / "config.yaml")
        assert config.logger.group == "reward_weights" and config.threads == 1  # one wandb group, one thread
        assert config.run_name == f"a{config.env.reward.alpha}_b1.0_g1.0_s0" and job_dir.name.endswith(config.run_name)


@pytest.mark.slow
@pytest.mark.xdist_group("joblib_sweep")
def test_partial_real_sweep_still_aggregates(joblib_sweep, tmp_path, capsys):
    sweep_dir = tmp_path / "partial"
    shutil.copytree(joblib_sweep, sweep_dir, ignore=shutil.ignore_patterns("checkpoints", "pareto*"))
    failed = sorted(sweep_dir.glob("*/eval_summary.json"))[0]
    failed.unlink()
    capsys.readouterr()
    assert sweep_pareto([str(sweep_dir), "--n-boot", "200"]) == 0
    printed = capsys.readouterr().out
    assert f"missing: {failed.parent.name}: {NO_SUMMARY}" in printed and "1/2 jobs finished; 1 missing" in printed
    with (sweep_dir / "pareto.csv").open() as file:
        [row] = list(csv.DictReader(file))
    assert row["dominated"] == "False"


@pytest.mark.slow
def test_plain_multirun_with_submitit_local(tmp_path, capsys):
    sweep_dir = run_sweep(
        tmp_path / "sweep",
        "-m",
        "env.reward.alpha=0.5,2",
        "hydra/launcher=submitit_local",
        "hydra.launcher.timeout_min=5",
    )
    assert len(list((sweep_dir / ".submitit").glob("*/*_result.pkl"))) == 2  # each job was a submitit subprocess
    check_sweep(sweep_dir, 2, capsys)


@pytest.mark.slow
@needs_optuna
def test_optuna_sweep_runs_two_trials(tmp_path):
    sweep_dir = run_sweep(
        tmp_path / "optuna", "sweep=optuna_sac_pp", "hydra.sweeper.n_trials=2", "hydra.sweeper.n_jobs=1"
    )
    best = OmegaConf.load(sweep_dir / "optimization_results.yaml")
    assert set(best.best_params) == {"algo.lr_actor", "algo.lr_critic", "replay.alpha"}
    rewards = [
        json.loads(p.read_text())["metrics"]["eval/episode_reward"] for p in sweep_dir.glob("*/eval_summary.json")
    ]
    assert len(rewards) == 2 and best.best_value == pytest.approx(max(rewards))  # the objective is main's return value
