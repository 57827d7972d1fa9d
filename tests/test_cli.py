"""The real CLI, run as a user would, small: every algorithm trains and writes its run folder;
evaluation reloads it; the parallel regime learns."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import REPO, run_cli

from uavbls.algos import ALGORITHMS
from uavbls.training.loggers import read_metrics

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_every_algorithm_trains_through_the_cli_and_writes_its_run_folder(tiny_runs, algo):
    run_dir = tiny_runs.path(algo)  # trained by python -m uavbls.train (conftest.TinyRuns)
    for relative in (
        "config.yaml",
        "metrics.jsonl",
        "eval_summary.json",
        "checkpoints/latest.json",
        "checkpoints/best.json",
        "plots/training_curve.png",
        "plots/trajectory.png",
    ):
        assert (run_dir / relative).exists(), relative
    records = read_metrics(run_dir)
    losses = [v for r in records for k, v in r.items() if k.startswith("train/loss_")]
    assert losses and all(isinstance(v, float) for v in losses), "no finite loss was logged"
    steps = [r["step"] for r in records]
    assert steps == sorted(set(steps)), "logged steps repeat or go backwards"
    summary = json.loads((run_dir / "eval_summary.json").read_text())
    assert summary["algo"] == algo and summary["frames"] >= 256
    for key in ("eval/data_bits", "eval/energy_J", "eval/fairness", "eval/episode_reward"):
        assert key in summary["metrics"]
    assert str(run_dir) in tiny_runs.stdout(algo), "the run folder is not printed"


@pytest.mark.parametrize("algo", ["sac_pp", "ppo"])
def test_evaluate_reloads_a_run_on_held_out_seeds(tiny_runs, tmp_path, algo):
    from uavbls.config.schema import EvaluateConfig
    from uavbls.evaluate import evaluate_run

    run_dir = tiny_runs.copy(algo, tmp_path / "run")
    result = run_cli("uavbls.evaluate", [f"run_dir={run_dir}", "episodes=3", "seed=5"], cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((run_dir / "evaluation" / "eval_summary.json").read_text())
    assert summary["eval_seed"] == 5 and len(summary["per_episode"]["data_bits"]) == 3
    with torch.no_grad():  # again, in this process: the same numbers
        again = evaluate_run(EvaluateConfig(run_dir=str(run_dir), episodes=3, seed=5))
    assert again["metrics"] == summary["metrics"]
    # It prints the training run's comparison table: the policy beside each reference, from the file it wrote.
    table = result.stdout.split("evaluated on 3 held-out episodes (seed 5):\n", 1)[1]
    header, reward_row = table.splitlines()[:2]
    assert header.split()[-3:] == list(summary["reference_policies"])
    assert f"{summary['metrics']['eval/episode_reward']:.2f}" in reward_row
    for reference in summary["reference_policies"].values():
        assert f"{reference['eval/episode_reward']:.2f}" in reward_row


def test_bad_config_stops_before_training_with_a_short_message(tmp_path):
    result = run_cli(
        "uavbls.train", ["logger=none", "env.uav.tx_power_min_W=20", f"hydra.run.dir={tmp_path / 'bad'}"], cwd=REPO
    )
    assert result.returncode != 0
    assert "env.uav.tx_power_min_W" in result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "bad" / "metrics.jsonl").exists()


SMALL_SCENARIO = [
    "logger=none",
    "threads=1",
    "train.progress=false",
    "train.plots=false",
    "eval.episodes=16",
    "env.n_sensors=5",
    "env.horizon_slots=50",
    "env.area.size_x_m=250",
    "env.area.size_y_m=250",
]
# The parallel regime (the default), scaled to the small scenario, for as long as each needs to be
# well clear of both references: twice these budgets added at most 2 reward to the final
# evaluation (PPO +12.1 at 64 000 frames, SAC-PP +16.6 at 25 600, random -25.0 ± 11.7).
PARALLEL_SMALL = {
    "ppo": [
        "train.n_envs=128",
        "algo.frames_per_batch=6400",
        "algo.minibatch_size=1600",
        "algo.epochs=4",
        "train.total_frames=96000",
        "train.eval_every_frames=32000",
    ],
    "sac_pp": [
        "train.n_envs=64",
        "algo.frames_per_batch=256",
        "algo.batch_size=512",
        "algo.utd_ratio=0.015625",
        "algo.init_random_frames=2560",
        "train.total_frames=25600",
        "train.eval_every_frames=12800",
        "model.actor_hidden=[64,64]",
        "model.critic_hidden=[64,64]",
    ],
}


@pytest.mark.parametrize("algo", sorted(PARALLEL_SMALL))
def test_the_parallel_regime_learns_beyond_random_and_hovering(tmp_path, algo):
    """A real learning check, seeded, against a random and a hovering policy on the same
    held-out episodes."""
    from uavbls.config.schema import to_config
    from uavbls.envs import UavBlsEnv
    from uavbls.policies.registry import make_baseline
    from uavbls.policies.scoring import evaluate
    from uavbls.training.builders import load_run_config

    run_dir = tmp_path / "learn"
    result = run_cli(
        "uavbls.train", [f"algo={algo}", *SMALL_SCENARIO, *PARALLEL_SMALL[algo], f"hydra.run.dir={run_dir}"], cwd=REPO
    )
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((run_dir / "eval_summary.json").read_text())
    env = UavBlsEnv(to_config(load_run_config(run_dir)).env, batch_size=16, device=torch.device("cpu"))
    hover = evaluate(env, make_baseline("hover", env), seed=summary["eval_seed"])[0]
    trained, random = summary["metrics"], summary["reference_policies"]["random"]
    for name, other in (("random", random), ("hover", hover)):
        # three standard errors of the difference of the two means over 16 episodes
        margin = 3 * ((trained["eval/episode_reward_std"] ** 2 + other["eval/episode_reward_std"] ** 2) / 16) ** 0.5
        assert trained["eval/episode_reward"] > other["eval/episode_reward"] + margin, (name, trained, other)
