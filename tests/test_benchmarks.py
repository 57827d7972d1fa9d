"""The benchmark scripts run and write the JSON docs/performance.md reads (tiny grids; the numbers
themselves live in experiments/results/, measured, not asserted here)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch
from conftest import REPO

from experiments.bench_scaling import fit_line
from experiments.profile_update import plain_torch_sac_update


def run_script(script: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m experiments.<script>`` from the repository root, as the docs run them."""
    return subprocess.run(
        [sys.executable, "-m", f"experiments.{script.removesuffix('.py')}", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )


def test_fit_line_recovers_a_line_and_scores_noise_lower():
    x = [1.0, 2.0, 4.0, 8.0]
    exact = fit_line(x, [3.0 + 2.0 * v for v in x])
    assert exact["c0"] == pytest.approx(3.0) and exact["c1"] == pytest.approx(2.0) and exact["r2"] == pytest.approx(1.0)
    assert fit_line(x, [1.0, 5.0, 2.0, 4.0])["r2"] < 0.5


@pytest.mark.slow
def test_bench_scaling_quick_writes_rows_and_fits(tmp_path):
    out = tmp_path / "scaling.json"
    result = run_script("bench_scaling.py", "--quick", "--out", str(out))
    assert result.returncode == 0, result.stderr[-2000:]
    record = json.loads(out.read_text())
    assert {(row["n_sensors"], row["batch"]) for row in record["env"]} == {(10, 16), (10, 64), (20, 16), (20, 64)}
    assert all(row["raw_step_s"] > 0 and row["step_s"] > 0 for row in record["env"])
    assert {
        "env_raw_step_vs_NB",
        "update_vs_N_temporal",
        "update_vs_N_sensors",
        "update_vs_N_sensors_set",
        "update_vs_batch",
    } <= set(record["fits"])
    widths = {row["n_sensors"]: row["observation_width"] for row in record["update"] if row["tokens"] == "temporal"}
    assert widths[20] > widths[10]  # the observation grows with the number of sensors


@pytest.mark.slow
def test_bench_quality_quick_runs_the_grid_then_the_chosen_point_against_sb3(tmp_path):
    pytest.importorskip("stable_baselines3", reason="an optional benchmark dependency (pip install -e '.[bench]')")
    out = tmp_path / "quality.json"
    args = ["-m", "experiments.bench_quality", "--quick", "--learners", "ppo", "sb3_sac", "--out", str(out)]
    args += ["--work-dir", str(tmp_path / "work")]
    result = subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=400)
    assert result.returncode == 0, result.stderr[-2000:]
    record = json.loads(out.read_text())
    rows = {row["learner"]: row for row in record["rows"]}
    for learner in ("ppo", "sb3_sac"):
        # Both grid points on seed 0, then seed 1 of the point with the better plateau.
        assert {f"{learner}/paper/0", f"{learner}/rich/0"} <= set(record["runs"])
        plateaus = rows[learner]["grid_plateaus"]
        assert rows[learner]["point"] == max(plateaus, key=plateaus.get)
        assert f"{learner}/{rows[learner]['point']}/1" in record["runs"]
        assert rows[learner]["seeds"] == [0, 1]
    for run in record["runs"].values():
        # Every run is held to the same references on its own episodes, and has a curve to judge.
        assert run["references"]["tour"] > run["references"]["random"] and run["curve"]
    # Every trial ran as a job of Hydra's joblib launcher and left its own record.
    assert "python -m uavbls.study.launch -m" in (tmp_path / "work" / "logs" / "dispatch.log").read_text()
    assert len(list((tmp_path / "work" / "trials").glob("budget-*s/*.json"))) == len(record["runs"])
    # A second start finds every run done and trains nothing.
    again = subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "start " not in again.stdout


@pytest.mark.parametrize("compiled", [False, True])
def test_the_framework_free_floor_update_moves_every_part(compiled):
    """The floor that bounds time to quality does a whole SAC update: actor, critics, temperature, targets."""
    run = plain_torch_sac_update(obs_dim=6, action_dim=2, hidden=8, batch=16, compiled=compiled)
    before = {name: [t.detach().clone() for t in tensors] for name, tensors in run.state.items()}
    run()
    for name, tensors in run.state.items():
        assert all(not torch.equal(a, b) for a, b in zip(before[name], tensors, strict=True)), f"{name} did not move"


def test_sb3_benchmarks_say_how_to_install_sb3_when_it_is_missing(tmp_path):
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        result = run_script("bench_train.py", "--quick", "--out", str(tmp_path / "x.json"))
        assert result.returncode != 0 and 'pip install -e ".[bench]"' in result.stderr
    else:
        pytest.skip("Stable-Baselines3 is installed here")


@pytest.mark.slow
def test_bench_gpu_runs_its_sections_on_the_cpu(tmp_path):
    out = tmp_path / "gpu.json"
    result = run_script("bench_gpu.py", "--device", "cpu", "--quick", "--out", str(out))
    assert result.returncode == 0, result.stderr[-2000:]
    record = json.loads(out.read_text())
    assert record["machine"]["device"] == "cpu" and "finished_utc" in record
    (env_row,) = record["env"]
    assert env_row["batch_size"] == 64 and env_row["best_step_per_s"] > 0
    (update_row,) = record["update"]
    assert update_row["variant"] == "eager" and update_row["ms_per_update"] > 0
    (train_row,) = record["training"]
    assert "error" not in train_row and train_row["frames"] >= 64 and train_row["updates"] > 0


@pytest.mark.slow
def test_bench_gpu_without_cuda_says_so_instead_of_failing_inside(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("a CUDA device is visible here")
    result = run_script("bench_gpu.py", "--device", "cuda", "--out", str(tmp_path / "gpu.json"))
    assert result.returncode == 2
    assert "no CUDA device is visible here" in result.stderr and "--device cpu" in result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "gpu.json").exists()


@pytest.mark.slow
def test_bench_decision_times_the_planner_and_each_learner_on_one_state(tmp_path):
    from uavbls.policies.planner import MpcConfig

    out = tmp_path / "decision.json"
    # an entry of another study, written before entries named their own command: kept, not re-measured
    earlier = {"command": "an earlier command", "machine": {"cpu_count": 2}, "studies": {"other": {"episodes": 3}}}
    out.write_text(json.dumps(earlier))
    learners = ["sac_pp", "td3", "sac_pp_tour"]  # the last: SAC-PP's network, with another warm-up
    args = ["--studies", "readme-default", "--learners", *learners, "--rounds", "2", "--out", str(out)]
    result = run_script("bench_decision.py", *args)
    assert result.returncode == 0, result.stderr[-2000:]
    studies = json.loads(out.read_text())["studies"]
    assert studies["other"] == {"command": "an earlier command", "machine": {"cpu_count": 2}, "episodes": 3}
    study = studies["readme-default"]
    assert "--studies readme-default" in study["command"] and study["machine"]["torch_threads"] == 1
    mpc = MpcConfig()
    # the planner forks every episode into its samples over its horizon, once per iteration
    assert study["planner"]["slots_per_decision"] == study["episodes"] * mpc.samples * mpc.horizon * mpc.iterations
    assert set(study["learners"]) == set(learners)  # a stochastic actor's bare network, and TD3's own
    # the same network is timed once, and other networks are not taken for it
    tour, sac_pp = study["learners"]["sac_pp_tour"], study["learners"]["sac_pp"]
    assert tour.pop("timed_as") == "sac_pp" and tour == sac_pp
    assert "timed_as" not in sac_pp and "timed_as" not in study["learners"]["td3"]
    for row in study["learners"].values():
        assert len(row["rounds_ms"]) == len(row["network_rounds_ms"]) == 2
        assert row["planner_over_learner"] == pytest.approx(
            study["planner"]["ms_per_decision"] / row["ms_per_decision"]
        )
