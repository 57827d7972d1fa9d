"""The results store, the golden runs that retire its records, and study runs dispatched by
Hydra's launchers (submitit's local executor here, as on a SLURM cluster)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from conftest import REPO, TINY, TINY_ALGO, wait_for_checkpoint_past

from uavbls.config.compose import compose_train_config
from uavbls.study.golden import (
    GOLDEN_FILE,
    GOLDEN_KERNEL_ENV,
    GoldenKernelsUnavailable,
    fingerprint,
    golden_kernels_supported,
    golden_numbers,
    pinned_call,
    read_golden,
)
from uavbls.study.jobs import dispatch, write_plan
from uavbls.study.store import NON_DEFINING, read_record, read_study, run_key, stale_reason, write_record
from uavbls.training.checkpoint import load_checkpoint, manifest_path


def tiny_plan(tmp_path, study: str, runs: dict) -> dict:
    """A study plan of SAC runs into ``tmp_path``'s store and work folder, scored on 3 episodes."""
    return {
        "study": study,
        "store": str(tmp_path / "store"),
        "work_dir": str(tmp_path / "work"),
        "threads": 1,
        "eval": {"episodes": 3, "seed": 5, "checkpoint": "latest"},
        "golden": {"sac": "fingerprint-of-sac"},
        "runs": runs,
    }


def test_the_key_ignores_only_settings_that_cannot_move_a_number():
    base = compose_train_config(["algo=sac"])
    key = run_key(base)
    same = ["logger=none", "run_name=x", "train.progress=false", "train.plots=false", "train.checkpoint_every_frames=7"]
    assert run_key(compose_train_config(["algo=sac", *same])) == key
    for moved in ("seed=1", "train.total_frames=2048", "algo.lr_actor=0.001", "env.observation=paper", "threads=2"):
        assert run_key(compose_train_config(["algo=sac", moved])) != key, moved
    assert {"logger", "run_name", "train.progress"} <= set(NON_DEFINING)


def test_a_record_is_reused_only_with_its_key_and_its_learners_golden_fingerprint(tmp_path):
    path = tmp_path / "study" / "sac_s0.json"
    assert stale_reason(read_record(path), key="k", golden="g") == "no record"
    write_record(path, {"key": "k", "golden": "g", "frames": 3})
    record = read_record(path)
    assert record is not None and record["frames"] == 3 and record["schema"] == 1
    assert stale_reason(record, key="k", golden="g") is None
    assert "config differs" in stale_reason(record, key="other", golden="g")
    assert "retired" in stale_reason(record, key="k", golden="moved")
    assert list(read_study(path.parent)) == ["sac_s0"] and not list(path.parent.glob("*.partial"))


def test_a_damaged_record_is_an_error_that_names_the_file(tmp_path):
    path = tmp_path / "run.json"
    path.write_text('{"key": ')
    with pytest.raises(ValueError, match=r"run\.json is not a valid results record"):
        read_record(path)


def test_every_study_learner_has_a_golden_entry_with_its_overrides():
    from omegaconf import OmegaConf

    variants = OmegaConf.load(REPO / "conf" / "fig2" / "paper_fig2.yaml").variants
    golden = read_golden()["learners"]
    assert {name: list(v.overrides) for name, v in variants.items()} == {
        name: golden[name]["overrides"] for name in variants
    }
    # the fleet study's learners: their golden run flies a fleet of two
    from uavbls.study.config import FleetStudyConfig

    fleet = FleetStudyConfig(store_dir="s", out="o", figures_dir="f", work_dir="w").learner_variants
    assert {name: [*overrides, "env.n_uavs=2"] for name, overrides in fleet.items()} == {
        name: golden[name]["overrides"] for name in fleet
    }


@pytest.mark.slow
@pytest.mark.parametrize("learner", sorted(read_golden()["learners"]))
def test_the_golden_runs_give_the_committed_fingerprints(learner):
    """A change that moves a tiny run's numbers fails here. If it was meant, run
    ``python -m uavbls.golden --write`` and commit: the studies then retrain that learner."""
    entry = read_golden()["learners"][learner]
    try:
        now = fingerprint(entry["overrides"])
    except GoldenKernelsUnavailable as reason:
        pytest.skip(str(reason))
    assert now == entry["fingerprint"], (
        f"{learner}'s golden run moved: its records in the store are retired once {GOLDEN_FILE.name} is rewritten "
        "(python -m uavbls.golden --write)"
    )


@pytest.mark.slow
def test_the_fingerprints_do_not_depend_on_the_kernels_of_the_calling_process():
    """torch picks vector kernels by the CPU, and a tiny run's numbers move with them (scalar
    kernels move the baselines' too): a process on unvectorised kernels still gets the committed
    fingerprints, a learner's and the baselines', from a child pinned to AVX2 ones."""
    entry = read_golden()["learners"]["ppo"]
    baseline_record = read_record(
        REPO / "experiments" / "results" / "store" / "paper_fig2-converged-paper" / "baseline_tour.json"
    )
    script = (
        "import json, sys\nfrom uavbls.study.golden import baseline_fingerprint, fingerprint\n"
        "print(fingerprint(json.loads(sys.argv[1])), baseline_fingerprint())"
    )
    parent = subprocess.run(
        [sys.executable, "-c", script, json.dumps(entry["overrides"])],
        env={**os.environ, "ATEN_CPU_CAPABILITY": "default"},
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    if parent.returncode != 0 and "GoldenKernelsUnavailable" in parent.stderr:
        pytest.skip(parent.stderr.strip().splitlines()[-1])
    assert parent.returncode == 0, parent.stderr[-3000:]
    assert parent.stdout.strip().splitlines()[-1].split() == [entry["fingerprint"], baseline_record["golden"]]


def test_a_pinned_child_refuses_to_answer_on_unpinned_kernels():
    """The child checks its pin: without it, it names the variables instead of printing a
    fingerprint of other kernels (which a test would compare, and fail on, or worse, skip)."""
    unpinned = {name: value for name, value in os.environ.items() if name not in GOLDEN_KERNEL_ENV}
    command = [sys.executable, "-m", "uavbls.study.golden", "--call", "os:getcwd", "[]"]
    refused = subprocess.run(command, env=unpinned, capture_output=True, text=True, cwd=REPO)
    assert refused.returncode == 1 and "ATEN_CPU_CAPABILITY" in refused.stderr and "pinned result" not in refused.stdout
    if golden_kernels_supported():
        assert pinned_call("os:getcwd") == os.getcwd()  # the child runs where its caller does


def test_a_cpu_without_the_golden_kernels_reports_from_the_store_unchecked(monkeypatch):
    """ARM or an x86 CPU before AVX2: fingerprints cannot be taken there, which is said by name;
    a report still reads the committed baseline records, while evaluating a baseline refuses."""
    from uavbls.study import golden, plan, records

    monkeypatch.setattr("uavbls.study.golden.golden_kernels_supported", lambda: False)
    golden.baseline_fingerprint.cache_clear()
    with pytest.raises(GoldenKernelsUnavailable, match="cannot be recomputed here"):
        pinned_call("os:getcwd")
    cfg = plan.compose_fig2(["profile=converged", "observation=paper"])
    env = plan.study_env(cfg, {})
    stored = records.baseline_records(cfg, env, plan.store_folder(cfg), train=False)
    assert set(stored) == set(cfg.baselines) and all(stored.values())
    with pytest.raises(GoldenKernelsUnavailable):
        records.baseline_records(cfg, env, plan.store_folder(cfg), train=True)


def test_a_run_gives_the_same_numbers_on_a_loaded_machine():
    """Budgets count frames and evaluations happen at fixed frames, so load changes no number:
    the same tiny run, once alone and once beside two processes that keep every core busy."""
    quiet = golden_numbers(["algo=sac", "train.plateau_window=1", "train.plateau_tolerance=1e9"], "paper")
    burners = [
        subprocess.Popen([sys.executable, "-c", "import time\nend = time.time() + 120\nwhile time.time() < end: pass"])
        for _ in range(2)
    ]
    try:
        loaded = golden_numbers(["algo=sac", "train.plateau_window=1", "train.plateau_tolerance=1e9"], "paper")
    finally:
        for burner in burners:
            burner.kill()
    assert loaded == quiet and quiet["metrics"] and quiet["updates"] > 0


@pytest.mark.slow
def test_study_runs_dispatched_by_submitit_local_executor_write_records_and_are_reused(tmp_path):
    overrides = ["algo=sac", *TINY, *TINY_ALGO["default"], "regime=per_frame", "threads=1", "device=cpu"]
    runs = {
        f"sac_s{seed}": {"variant": "sac", "seed": seed, "overrides": [*overrides, f"seed={seed}"]} for seed in (0, 1)
    }
    plan = {
        "study": "dispatch-test",
        "store": str(tmp_path / "store"),
        "work_dir": str(tmp_path / "work"),
        "threads": 1,
        "commit": "test",
        "eval": {"episodes": 3, "seed": 5, "checkpoint": "latest"},
        "golden": {"sac": "fingerprint-of-sac"},
        "runs": runs,
    }
    plan_path = write_plan(tmp_path / "plan.json", plan)
    dispatch(plan_path, list(runs), launcher="submitit_local", launcher_overrides=["hydra.launcher.timeout_min=10"])
    records = read_study(tmp_path / "store")
    assert sorted(records) == ["sac_s0", "sac_s1"]
    for name, record in records.items():
        assert record["seed"] == runs[name]["seed"] and record["golden"] == "fingerprint-of-sac"
        assert record["held_out"]["episodes"] == 3 and record["held_out"]["eval_seed"] == 5
        assert record["frames"] == 256 and record["curve"]["frames"] == [128, 256]
    assert (tmp_path / "work" / "launcher" / ".submitit").is_dir()  # submitit ran them
    assert records["sac_s0"]["held_out"]["per_episode"] != records["sac_s1"]["held_out"]["per_episode"]
    # A finished run keeps its policy, verified, and not its replay buffer.
    for run_dir in (tmp_path / "work" / "runs").iterdir():
        latest = load_checkpoint(manifest_path(run_dir / "checkpoints", "latest"))
        assert latest["manifest"]["replay_transitions"] is None and not (latest["folder"] / "replay").exists()
    # Dispatched again, both are reused; a moved golden fingerprint retires them.
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "store").glob("*.json")}
    dispatch(plan_path, list(runs), launcher="joblib", jobs=1)
    assert stamps == {p: p.stat().st_mtime_ns for p in stamps}
    assert (tmp_path / "work" / "logs" / "dispatch.log").read_text().count("reusing its record") == 2
    plan["golden"]["sac"] = "moved"
    write_plan(plan_path, plan)
    dispatch(plan_path, ["sac_s0"], launcher="basic")
    assert read_study(tmp_path / "store")["sac_s0"]["golden"] == "moved"
    assert stamps[tmp_path / "store" / "sac_s1.json"] == (tmp_path / "store" / "sac_s1.json").stat().st_mtime_ns


def test_the_golden_file_ships_with_the_package():
    assert GOLDEN_FILE == REPO / "uavbls" / "study" / "golden.json"
    assert json.loads(GOLDEN_FILE.read_text())["learners"]


def test_a_study_job_that_cannot_train_says_why_in_one_line_and_in_its_log(tmp_path):
    from uavbls.study.jobs import train_run

    log = tmp_path / "logs" / "bad_train.log"
    overrides = ["algo=sac", *TINY, "env.uav.tx_power_min_W=20"]  # above tx_power_max_W
    with pytest.raises(RuntimeError) as raised:
        train_run(overrides, tmp_path / "runs" / "bad", threads=1, log_path=log)
    message = str(raised.value)
    assert message.startswith("Invalid configuration: ") and "env.uav.tx_power_min_W" in message
    assert message.endswith(f"(log: {log})") and "\n" not in message
    text = log.read_text()
    assert text.startswith("$ python -m uavbls.train algo=sac") and "Invalid configuration: " in text
    assert not (tmp_path / "runs" / "bad" / "metrics.jsonl").exists()


@pytest.mark.slow
def test_a_study_job_stopped_by_a_signal_resumes_to_the_record_of_an_unbroken_run(tmp_path):
    """The long studies' path: a job's run is stopped mid-training (SIGINT, as Ctrl-C or SLURM's
    SIGTERM), the next dispatch resumes its folder in the job's process, and the record equals
    that of the same run trained unbroken."""
    import os
    import signal

    overrides = ["algo=sac", *TINY, *TINY_ALGO["default"], "regime=per_frame", "threads=1", "device=cpu"]
    overrides = [*overrides, "train.total_frames=640", "seed=0"]  # checkpoints every 128 frames
    runs = {name: {"variant": "sac", "seed": 0, "overrides": overrides} for name in ("stopped", "unbroken")}
    plan = tiny_plan(tmp_path, "resume-test", runs)
    plan_path = write_plan(tmp_path / "plan.json", plan)
    # one job for both runs, as a local lane runs its queue: the signal must stop the job, not
    # only its current run (the next one queued on it is not started)
    job = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "uavbls.study.jobs",
            "-m",
            f"plan={plan_path}",
            "run=stopped,unbroken",
            "hydra/launcher=basic",
            "hydra.sweep.dir=" + str(tmp_path / "h"),
        ],
        cwd=REPO,
        env={**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    run_dir = tmp_path / "work" / "runs" / f"stopped-{run_key(compose_train_config(overrides))}"
    wait_for_checkpoint_past(run_dir, 128)  # stop it once a mid-run checkpoint exists
    assert job.poll() is None, "the job ended before it could be stopped"
    job.send_signal(signal.SIGINT)
    _, stderr = job.communicate(timeout=120)
    assert job.returncode == 128 + signal.SIGINT and "Training interrupted by SIGINT at frame" in stderr, stderr[-2000:]
    assert not (tmp_path / "store" / "stopped.json").exists()
    assert not list((tmp_path / "work" / "runs").glob("unbroken-*")), "the job went on to its next run"
    frames = load_checkpoint(manifest_path(run_dir / "checkpoints", "latest"))["agent"]["counters"]["frames"]
    assert 0 < frames < 640

    dispatch(plan_path, ["stopped", "unbroken"], launcher="basic")
    records = read_study(tmp_path / "store")
    log = (tmp_path / "work" / "logs" / f"stopped-{records['stopped']['key']}_train.log").read_text()
    assert f"$ python -m uavbls.train resume={run_dir}" in log and f"at frame {frames}" in log

    def numbers(record: dict) -> dict:
        curve = {k: v for k, v in record["curve"].items() if k != "train_s"}
        return {
            "frames": record["frames"],
            "updates": record["updates"],
            "curve": curve,
            "held_out": record["held_out"],
        }

    assert numbers(records["stopped"]) == numbers(records["unbroken"])


def test_a_run_that_another_process_holds_is_skipped_not_resumed(tmp_path):
    """Two launches of one study into one work folder: the second skips the run the first is
    training (its lock is held) instead of resuming a folder that is being written."""
    from filelock import FileLock

    from uavbls.study.jobs import train_or_reuse

    overrides = ["algo=sac", *TINY, *TINY_ALGO["default"], "regime=per_frame", "threads=1", "device=cpu", "seed=0"]
    plan = tiny_plan(tmp_path, "lock-test", {"sac_s0": {"variant": "sac", "seed": 0, "overrides": overrides}})
    folder = f"sac_s0-{run_key(compose_train_config(overrides))}"
    (tmp_path / "work" / "locks").mkdir(parents=True)
    with FileLock(tmp_path / "work" / "locks" / f"{folder}.lock"):  # the first launch, training it
        assert train_or_reuse(plan, "sac_s0")["action"] == "held"
    assert not (tmp_path / "work" / "runs" / folder).exists() and not (tmp_path / "store").exists()


def test_a_study_refuses_to_train_from_a_dirty_tree_unless_told(monkeypatch, tmp_path):
    from uavbls.study import plan, store

    monkeypatch.setattr(store, "code_commit", lambda: "0123abc+dirty")
    with pytest.raises(store.DirtyTree, match="allow_dirty=true"):
        store.training_commit(allow_dirty=False)
    assert store.training_commit(allow_dirty=True) == "0123abc+dirty"
    cfg = plan.compose_fig2(["profile=quick"])
    runs = plan.plan_runs(cfg)[:1]
    with pytest.raises(store.DirtyTree):
        plan.study_plan(cfg, runs, tmp_path, tmp_path)
    allowed = plan.compose_fig2(["profile=quick", "allow_dirty=true"])
    assert plan.study_plan(allowed, runs, tmp_path, tmp_path)["commit"] == "0123abc+dirty"
