"""The tool attacked and misused as a careless or hostile user would ([RELY-2]): code smuggled into
checkpoints, corrupted files, reused folders, crashes mid-save, signals, absurd values."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import REPO, run_cli, tiny_overrides
from omegaconf import OmegaConf
from tensordict import TensorDict

import uavbls.training.checkpoint as checkpoint_module
from uavbls.algos import ALGORITHMS
from uavbls.algos.replay import make_replay_buffer
from uavbls.config.schema import ReplayConfig, to_config
from uavbls.config.validation import ConfigError
from uavbls.training.checkpoint import (
    CheckpointError,
    drop_replay,
    load_checkpoint,
    load_replay,
    manifest_path,
    save_checkpoint,
)
from uavbls.training.loggers import read_metrics, truncate_metrics
from uavbls.training.loop import NonFiniteError, Training

PWNED = Path("/tmp/uavbls_pwned")


class Exploit:
    def __reduce__(self):
        return (os.system, (f"echo pwned > {PWNED}",))


@pytest.fixture(autouse=True)
def no_leftover_marker():
    PWNED.unlink(missing_ok=True)
    yield
    assert not PWNED.exists(), "code from a checkpoint ran"


def agent_state(frames: int, updates: int, weight: float) -> dict:
    return {
        "agent": {"w": torch.full((3,), weight), "counters": {"frames": frames, "updates": updates}},
        "note": f"w={weight}",
    }


def empty_buffer() -> object:
    return make_replay_buffer(ReplayConfig(capacity=64), "prioritized", batch_size=4, device=torch.device("cpu"))


def filled_buffer(frames: int) -> object:
    buffer = empty_buffer()
    buffer.extend(TensorDict({"observation": torch.arange(frames, dtype=torch.float32).unsqueeze(-1)}, [frames]))
    sample = buffer.sample()
    sample.set("td_error", torch.arange(4, dtype=torch.float32) + frames)
    buffer.update_tensordict_priority(sample)
    return buffer


def rewrite_manifest(checkpoint_dir: Path, name: str = "latest") -> None:
    """What a hostile user who also edits the manifest does: digests that match the altered files."""
    path = manifest_path(checkpoint_dir, name)
    manifest = json.loads(path.read_text())
    folder = checkpoint_dir / manifest["folder"]
    manifest["files"] = {
        str(p.relative_to(folder)): checkpoint_module._sha256(p) for p in sorted(folder.rglob("*")) if p.is_file()
    }
    path.write_text(json.dumps(manifest))


# ---------------------------------------------------------------------------- 1. no code runs
def test_a_state_file_carrying_code_is_refused_even_with_a_matching_manifest(tmp_path):
    save_checkpoint(tmp_path, "latest", agent_state(8, 2, 1.0))
    folder = load_checkpoint(manifest_path(tmp_path, "latest"))["folder"]
    torch.save({"format_version": 2, "agent": Exploit()}, folder / "state.pt")
    rewrite_manifest(tmp_path)
    with pytest.raises(CheckpointError, match="refused: it references code") as error:
        load_checkpoint(manifest_path(tmp_path, "latest"))
    assert "posix.system" in str(error.value)


def test_replay_files_carrying_code_are_refused(tmp_path):
    save_checkpoint(tmp_path, "latest", agent_state(8, 2, 1.0), replay_buffer=filled_buffer(8))
    folder = load_checkpoint(manifest_path(tmp_path, "latest"))["folder"]
    (folder / "replay" / "storage.pickle").write_bytes(pickle.dumps(Exploit()))  # a file nobody listed
    with pytest.raises(CheckpointError, match=r"storage\.pickle is not listed"):
        load_checkpoint(manifest_path(tmp_path, "latest"))
    (folder / "replay" / "storage.pickle").unlink()
    torch.save({"filled": 8, "transitions": Exploit(), "writer": {}}, folder / "replay" / "transitions.pt")
    rewrite_manifest(tmp_path)
    state = load_checkpoint(manifest_path(tmp_path, "latest"))
    with pytest.raises(CheckpointError, match="refused: it references code"):
        load_replay(empty_buffer(), state["folder"] / "replay", stored=8)


@pytest.mark.slow
def test_resume_refuses_a_pickle_planted_in_the_replay_checkpoint(tiny_runs, tmp_path):
    run_dir = tiny_runs.copy("sac_pp", tmp_path / "run")
    replay = load_checkpoint(manifest_path(run_dir / "checkpoints", "latest"))["folder"] / "replay"
    # What TensorDict's memmap format would unpickle: a pickle file and a meta.json pointing at it.
    (replay / "storage").mkdir()
    (replay / "storage" / "other.pickle").write_bytes(pickle.dumps(Exploit()))
    (replay / "storage" / "meta.json").write_text(
        json.dumps({"_type": "<class 'tensordict._td.TensorDict'>", "other": {"type": "pickle"}})
    )
    result = run_cli(
        "uavbls.train", [f"resume={run_dir}", f"hydra.run.dir={run_dir}", "hydra.output_subdir=null"], cwd=REPO
    )
    assert result.returncode == 2, result.stderr[-2000:]
    assert "is not listed in" in result.stderr and "Traceback" not in result.stderr


# ---------------------------------------------------------------------------- 2. integrity
def test_flipped_bytes_are_refused_naming_the_file(tmp_path):
    save_checkpoint(tmp_path, "latest", agent_state(8, 2, 1.0), replay_buffer=filled_buffer(8))
    folder = load_checkpoint(manifest_path(tmp_path, "latest"))["folder"]
    for relative in ("state.pt", "replay/transitions.pt", "replay/sampler/sumtree.memmap"):
        path = folder / relative
        original = path.read_bytes()
        middle = len(original) // 2
        path.write_bytes(
            original[:middle] + bytes(b ^ 0xFF for b in original[middle : middle + 64]) + original[middle + 64 :]
        )
        with pytest.raises(CheckpointError, match=f"{relative} does not match the digest"):
            load_checkpoint(manifest_path(tmp_path, "latest"))
        path.write_bytes(original)
    assert load_checkpoint(manifest_path(tmp_path, "latest"))["note"] == "w=1.0"


def test_counters_of_the_state_and_the_buffer_must_agree(tmp_path):
    save_checkpoint(tmp_path, "latest", agent_state(8, 2, 1.0), replay_buffer=filled_buffer(16))
    state = load_checkpoint(manifest_path(tmp_path, "latest"))
    with pytest.raises(CheckpointError, match="has seen 16 transitions but the agent stored 8"):
        load_replay(empty_buffer(), state["folder"] / "replay", stored=8)


@pytest.mark.parametrize("content", [b"", b"{", b"[]", b'{"format_version": 2, "folder": "../../etc", "files": {}}'])
def test_a_broken_manifest_is_one_clear_error(tmp_path, content):
    manifest_path(tmp_path, "latest").write_bytes(content)
    with pytest.raises(CheckpointError, match=r"latest\.json is not a (readable|uavbls|valid) checkpoint"):
        load_checkpoint(manifest_path(tmp_path, "latest"))


def test_an_empty_state_file_is_one_clear_error(tmp_path):
    save_checkpoint(tmp_path, "latest", agent_state(8, 2, 1.0))
    folder = load_checkpoint(manifest_path(tmp_path, "latest"))["folder"]
    (folder / "state.pt").write_bytes(b"")
    rewrite_manifest(tmp_path)
    with pytest.raises(CheckpointError, match=r"state\.pt is not a readable checkpoint"):
        load_checkpoint(manifest_path(tmp_path, "latest"))


# ---------------------------------------------------------------------------- 4. atomic pairs
SAVE_STEPS = ("state", "replay", "manifest_written", "committed")


@pytest.mark.parametrize("crash_after", SAVE_STEPS)
def test_a_crash_at_any_step_of_a_save_leaves_a_consistent_pair(tmp_path, monkeypatch, crash_after):
    save_checkpoint(tmp_path, "latest", agent_state(8, 2, 1.0), replay_buffer=filled_buffer(8))

    def crash(step: str) -> None:
        if step == crash_after:
            raise SystemExit(f"killed after {step}")

    monkeypatch.setattr(checkpoint_module, "after_save_step", crash)
    with pytest.raises(SystemExit):
        save_checkpoint(tmp_path, "latest", agent_state(16, 4, 2.0), replay_buffer=filled_buffer(16))
    monkeypatch.undo()
    state = load_checkpoint(manifest_path(tmp_path, "latest"))
    committed = SAVE_STEPS.index(crash_after) >= SAVE_STEPS.index("committed")
    frames = 16 if committed else 8
    assert state["agent"]["counters"]["frames"] == frames and state["note"] == f"w={2.0 if committed else 1.0}"
    buffer = empty_buffer()
    load_replay(buffer, state["folder"] / "replay", stored=frames)  # the buffer of the same save
    assert len(buffer) == frames
    save_checkpoint(
        tmp_path, "latest", agent_state(24, 6, 3.0), replay_buffer=filled_buffer(24)
    )  # leftovers do not block
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest-000003", "latest.json"]


# ---------------------------------------------------------------------------- 3. and 8. run folders
@pytest.mark.slow
def test_a_folder_holding_a_run_is_refused_unless_overwritten(tiny_runs, tmp_path):
    run_dir = tiny_runs.copy("sac", tmp_path / "run")  # trained with seed 0
    args = [*tiny_overrides("sac"), "train.total_frames=128", f"hydra.run.dir={run_dir}"]
    assert OmegaConf.load(run_dir / "config.yaml").seed == 0
    again = run_cli("uavbls.train", [*args, "seed=1"], cwd=REPO)
    assert again.returncode == 2 and "already holds a run" in again.stderr and f"resume={run_dir}" in again.stderr
    assert OmegaConf.load(run_dir / "config.yaml").seed == 0, "the refused run touched the folder"
    replaced = run_cli("uavbls.train", [*args, "seed=1", "overwrite=true"], cwd=REPO)
    assert replaced.returncode == 0, replaced.stderr[-2000:]
    steps = [r["step"] for r in read_metrics(run_dir)]
    assert steps == sorted(set(steps)), "two runs are mixed in the metrics log"
    assert OmegaConf.load(run_dir / "config.yaml").seed == 1


@pytest.mark.parametrize(
    ("edit", "named"),
    [(("observation: rich", "observation: image"), "image"), (("n_sensors: 4", "n_sensors: four"), "four")],
)
def test_a_hand_edited_config_of_a_run_is_one_clear_error(compose_config, tmp_path, edit, named):
    """resume= and evaluate read a run's config.yaml back through the schemas: a value they
    refuse (a choice outside its enum, a wrong type) is one ConfigError naming the file."""
    from uavbls.training.builders import load_run_config

    cfg = compose_config([*tiny_overrides("sac"), "env.observation=rich"])
    text = OmegaConf.to_yaml(cfg)
    assert edit[0] in text
    (tmp_path / "config.yaml").write_text(text.replace(*edit))
    with pytest.raises(ConfigError, match=rf"config.yaml does not fit the config schemas: .*{named}"):
        load_run_config(tmp_path)


def without_write_permission() -> list[str]:
    """A command prefix under which root too obeys file permissions (setpriv drops its override)."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: permissions cannot be enforced")
    return ["setpriv", "--inh-caps=-dac_override,-dac_read_search", "--bounding-set=-dac_override,-dac_read_search"]


@pytest.mark.slow
@pytest.mark.parametrize("read_only", ["run folder", "checkpoints folder"])
def test_a_read_only_folder_fails_before_training(tmp_path, read_only):
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    locked = run_dir if read_only == "run folder" else run_dir / "checkpoints"
    locked.chmod(0o555)
    try:
        env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled", "PYTHONWARNINGS": "ignore"}
        command = [
            *without_write_permission(),
            sys.executable,
            "-m",
            "uavbls.train",
            *tiny_overrides("sac"),
            f"hydra.run.dir={run_dir}",
        ]
        result = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    finally:
        locked.chmod(0o755)
    assert result.returncode == 2, result.stderr[-2000:]
    assert f"{locked} cannot be written" in result.stderr and "Traceback" not in result.stderr
    assert not (run_dir / "metrics.jsonl").exists()


def test_dropping_the_replay_keeps_a_checkpoint_that_verifies_and_loads(tmp_path):
    save_checkpoint(tmp_path, "latest", agent_state(8, 2, 1.0), replay_buffer=filled_buffer(8))
    folder = load_checkpoint(manifest_path(tmp_path, "latest"))["folder"]
    replay_bytes = sum(p.stat().st_size for p in (folder / "replay").rglob("*") if p.is_file())
    assert drop_replay(tmp_path) == replay_bytes > 0
    state = load_checkpoint(manifest_path(tmp_path, "latest"))  # verifies every listed file
    assert not (folder / "replay").exists() and state["note"] == "w=1.0"
    assert state["manifest"]["replay_transitions"] is None and list(state["manifest"]["files"]) == ["state.pt"]
    assert drop_replay(tmp_path) == 0  # nothing left to drop


def test_a_replay_deleted_by_hand_is_repaired_but_a_damaged_state_is_not(tmp_path):
    save_checkpoint(tmp_path, "latest", agent_state(8, 2, 1.0), replay_buffer=filled_buffer(8))
    folder = json.loads(manifest_path(tmp_path, "latest").read_text())["folder"]
    shutil.rmtree(tmp_path / folder / "replay")
    with pytest.raises(CheckpointError, match="is missing; the checkpoint is incomplete"):
        load_checkpoint(manifest_path(tmp_path, "latest"))
    drop_replay(tmp_path)
    assert load_checkpoint(manifest_path(tmp_path, "latest"))["note"] == "w=1.0"
    (tmp_path / folder / "state.pt").write_bytes(b"not a state")
    with pytest.raises(CheckpointError, match=r"state\.pt is missing or does not match"):
        drop_replay(tmp_path)


def test_resume_of_a_run_whose_replay_was_dropped_is_one_clear_error(tiny_runs, tmp_path):
    run_dir = tiny_runs.copy("sac", tmp_path / "run")
    drop_replay(run_dir / "checkpoints")
    result = run_cli(
        "uavbls.train", [f"resume={run_dir}", f"hydra.run.dir={run_dir}", "hydra.output_subdir=null"], cwd=REPO
    )
    assert result.returncode == 2, result.stderr[-2000:]
    assert "holds no replay buffer" in result.stderr and "Traceback" not in result.stderr


def test_resume_drops_a_partial_last_metrics_line(tmp_path):
    lines = [json.dumps({"step": step, "train/x": 1.0}) for step in (32, 64, 96)]
    (tmp_path / "metrics.jsonl").write_text("\n".join(lines) + '\n{"step": 128, "train/x": 1.')
    assert [r["step"] for r in read_metrics(tmp_path)] == [32, 64, 96]
    truncation = truncate_metrics(tmp_path, after_step=64)
    assert (truncation.kept, truncation.dropped, truncation.partial_line) == (2, 1, True)
    assert [r["step"] for r in read_metrics(tmp_path)] == [32, 64]
    (tmp_path / "metrics.jsonl").write_text(lines[0] + "\nnot json\n" + lines[1] + "\n")
    with pytest.raises(ValueError, match="line 2 of the metrics log is not JSON"):
        truncate_metrics(tmp_path, after_step=64)


@pytest.mark.slow
def test_resume_with_another_algorithms_checkpoint_and_a_partial_log_line(tiny_runs, tmp_path):
    sac, td3 = tiny_runs.path("sac"), tmp_path / "td3"
    result = run_cli(
        "uavbls.train", [*tiny_overrides("td3"), "train.total_frames=100", f"hydra.run.dir={td3}"], cwd=REPO
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert (
        "train.total_frames=100 is not a multiple of algo.frames_per_batch=32: training collects 128 frames"
        in result.stderr
    )
    with open(td3 / "metrics.jsonl", "a") as log:
        log.write('{"step": 99999, "train/lo')  # the crash came mid-line
    (td3 / "eval_summary.json").unlink()
    resume = [f"resume={td3}", f"hydra.run.dir={td3}", "hydra.output_subdir=null"]
    result = run_cli("uavbls.train", [*resume, "train.total_frames=999"], cwd=REPO)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "dropped a partial last line" in result.stderr and "ignoring train.total_frames=999" in result.stderr
    shutil.rmtree(td3 / "checkpoints")
    shutil.copytree(sac / "checkpoints", td3 / "checkpoints")
    result = run_cli("uavbls.train", resume, cwd=REPO)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith("Cannot use the checkpoint: ")
    assert "was trained with algo=sac" in result.stderr and "Invalid configuration" not in result.stderr


# ---------------------------------------------------------------------------- 5. signals
@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_saves_a_checkpoint_and_says_how_to_resume(tmp_path, signum):
    run_dir = tmp_path / "run"
    args = [
        *tiny_overrides("sac"),
        "train.total_frames=100000",
        "train.checkpoint_every_frames=1000000",
        f"hydra.run.dir={run_dir}",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled", "PYTHONWARNINGS": "ignore"}
    process = subprocess.Popen(
        [sys.executable, "-m", "uavbls.train", *args],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not ((run_dir / "metrics.jsonl").exists() and len(read_metrics(run_dir)) >= 4):
        time.sleep(0.2)
    process.send_signal(signum)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 128 + signum, stderr[-2000:]
    assert "Traceback" not in stderr and f"resume={run_dir}" in stderr
    frames = load_checkpoint(manifest_path(run_dir / "checkpoints", "latest"))["agent"]["counters"]["frames"]
    assert 0 < frames < 100000 and read_metrics(run_dir)[-1]["step"] == frames


# ---------------------------------------------------------------------------- 6. non-finite guard
NONFINITE_MATRIX = [
    (algo, replay)
    for algo in sorted(ALGORITHMS)
    for replay in (ALGORITHMS[algo].replay_kinds if ALGORITHMS[algo].uses_replay else ("auto",))  # on-policy: no buffer
]


@pytest.mark.parametrize(("algo", "replay"), NONFINITE_MATRIX)
def test_a_non_finite_reward_stops_every_algorithm_and_replay_kind(compose_config, tmp_path, algo, replay):
    cfg = compose_config(
        [
            *tiny_overrides(algo),
            f"replay={replay}",
            "env.reward.beta=1e39",
            "train.total_frames=640",
            "train.plots=false",
        ]
    )
    with pytest.raises(NonFiniteError, match="at frame"):
        Training(cfg, tmp_path).run()
    assert (tmp_path / "checkpoints" / "diagnostic_nonfinite.json").exists()


# ---------------------------------------------------------------------------- 7. validation
def float_fields(config: object, prefix: str = "") -> list[str]:
    """Every float field of a config tree, found independently of the validation code."""
    names = []
    for item in dataclasses.fields(config):
        value = getattr(config, item.name)
        if dataclasses.is_dataclass(value):
            names += float_fields(value, f"{prefix}{item.name}.")
        elif isinstance(value, float):
            names.append(f"{prefix}{item.name}")
    return names


@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_every_float_field_refuses_nan_and_infinity(compose_config, algo):
    composed = compose_config([f"algo={algo}"])
    fields = float_fields(to_config(composed))
    assert len(fields) > 40 and "env.channel.noise_dBm" in fields and "algo.gamma" in fields
    for name in fields:
        for bad in ("nan", "inf", "-inf"):
            with pytest.raises(ConfigError, match="^" + re.escape(name) + "=.* is invalid"):
                changed = composed.copy()
                OmegaConf.update(changed, name, float(bad))  # what the override name=<bad> composes to
                to_config(changed)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("seed=-1", "seed=-1 is invalid"),
        ("env.channel.noise_dBm=1000", "within ±300 dB"),
        ("env.wpt.efficiency_poly_dBm=[0.4,nan]", "env.wpt.efficiency_poly_dBm"),
        ("env.traffic.volume_mean_bits=inf", "env.traffic.volume_mean_bits=inf"),
        ("env.reward.out_of_area_penalty=-inf", "env.reward.out_of_area_penalty=-inf"),
    ],
)
def test_absurd_values_fail_validation(compose_config, override, message):
    with pytest.raises(ConfigError, match=message):
        to_config(compose_config([override]))


def test_an_impossible_run_fails_before_allocating_with_the_estimate(compose_config, tmp_path):
    cfg = compose_config(["env.n_sensors=100000", "logger=none"])
    start = time.perf_counter()
    with pytest.raises(ConfigError, match=r"needs about [\d.]+ GiB \(.*replay buffer [\d.]+ GiB\) but cpu has"):
        Training(cfg, tmp_path)
    assert time.perf_counter() - start < 30


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run_dir={file}"], "it is a file"),
        (["run_dir={missing}"], "it does not exist"),
        (["run_dir={tmp}", "episodes=0"], "episodes=0 is invalid"),
        (["run_dir={tmp}", "device=tpu"], "device='tpu' is invalid"),
        (["run_dir={tmp}", "seed=-3"], "seed=-3 is invalid"),
    ],
)
def test_evaluate_arguments_are_validated(tmp_path, args, message):
    from hydra import compose, initialize_config_dir

    from uavbls.config.schema import EvaluateConfig

    (tmp_path / "file").write_text("")
    paths = {"file": tmp_path / "file", "missing": tmp_path / "missing", "tmp": tmp_path}
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose("evaluate", overrides=[arg.format(**paths) for arg in args])
    with pytest.raises(ConfigError, match=re.escape(message)):
        to_config(cfg, EvaluateConfig)


@pytest.mark.slow
def test_evaluate_cli_answers_in_one_line_and_creates_nothing(tmp_path):
    missing = tmp_path / "missing"
    for args, message in (([], "missing mandatory value: run_dir"), ([f"run_dir={missing}"], "it does not exist")):
        result = run_cli("uavbls.evaluate", args, cwd=tmp_path)
        assert result.returncode == 2, (args, result.stderr[-1000:])
        assert result.stderr.strip().splitlines() == [result.stderr.strip()] and message in result.stderr, result.stderr
    assert list(tmp_path.iterdir()) == [], "evaluate created files"


@pytest.mark.parametrize("backend_folder", ["csv", "tensorboard", "wandb"])
def test_overwrite_clears_every_logger_folder_of_the_old_run(tmp_path, backend_folder):
    """A run replaced with overwrite=true leaves no file a logger would append to."""
    from uavbls.training.loop import prepare_run_dir

    (tmp_path / backend_folder / "scalars").mkdir(parents=True)
    (tmp_path / backend_folder / "scalars" / "reward.csv").write_text("64,1.0\n")
    with pytest.raises(ConfigError, match=rf"already holds a run \({backend_folder}\)"):
        prepare_run_dir(tmp_path, resume=False, overwrite=False)
    prepare_run_dir(tmp_path, resume=False, overwrite=True)
    assert not (tmp_path / backend_folder).exists()
