"""The wandb workspace as code: built offline, its panels plot only what training really logs."""

from __future__ import annotations

import json

import pytest
from conftest import REPO, run_cli, tiny_overrides
from hydra import compose, initialize_config_dir

from uavbls import dashboard
from uavbls.training import loggers
from uavbls.training.loop import Training

pytest.importorskip("wandb_workspaces", reason="an optional extra (pip install -e '.[dashboard]')")


def logged_keys(tmp_path, monkeypatch, algo: str) -> set[str]:
    """Every metric and image key a tiny training run of ``algo`` hands its logger."""
    keys: set[str] = set()
    log, log_image = loggers.RunLogger.log, loggers.RunLogger.log_image

    def record_log(self, metrics, step):
        keys.update(metrics)
        return log(self, metrics, step)

    def record_image(self, key, path, step):
        keys.add(key)
        return log_image(self, key, path, step)

    monkeypatch.setattr(loggers.RunLogger, "log", record_log)
    monkeypatch.setattr(loggers.RunLogger, "log_image", record_image)
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=[*tiny_overrides(algo), "train.plots=true", "device=cpu"])
    Training(cfg, tmp_path / algo).run()
    return keys


def test_every_panel_plots_a_metric_that_training_logs(tmp_path, monkeypatch):
    logged = logged_keys(tmp_path, monkeypatch, "sac") | logged_keys(tmp_path, monkeypatch, "ppo")
    workspace = dashboard.build_workspace("an-entity", "uavbls")
    plotted = dashboard.panel_metrics(workspace)
    assert {"eval/episode_reward", "eval/data_bits", "eval/energy_J", "eval/fairness"} <= plotted
    assert plotted - logged == set(), "panels name metrics no run logs"


def test_the_workspace_groups_runs_by_their_wandb_group_and_serialises_offline():
    view = json.loads(dashboard.build_workspace("an-entity", "a-project")._to_model().model_dump_json(by_alias=True))
    assert view["entity"] == "an-entity" and view["project"] == "a-project"
    assert '"group"' in json.dumps(view["spec"]).lower()  # runset grouped by the run's wandb group
    text = json.dumps(view)
    for _, metric in dashboard.FIG2_PANELS:
        assert metric in text


def test_the_cli_dry_run_prints_the_view_without_an_account(tmp_path):
    result = run_cli("uavbls.dashboard", ["--entity", "someone", "--dry-run"], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(result.stdout)["entity"] == "someone"
