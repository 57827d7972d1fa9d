"""SB3's PPO as an outside reference of a Fig. 2 study: trained under the study's own rules into
its store, and shown (kind "external") beside the learners, with the aim above it computed."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest
from conftest import REPO, run_cli
from omegaconf import OmegaConf
from uavbls.conf import CONF_DIR

from experiments import sb3_reference
from uavbls.config.compose import compose_config
from uavbls.report.analysis import OBJECTIVE
from uavbls.report.tables import external_aim
from uavbls.study import external
from uavbls.study.plan import compose_fig2
from uavbls.study.records import external_records

# The tiny profile with a PPO cadence and cap that SB3's rollouts (8 envs × 2048 steps) can keep
TINY_SB3 = [
    "profile=tiny",
    'train_overrides=["regime=per_frame","env.n_sensors=4","env.horizon_slots=20","train.n_envs=4",'
    '"train.eval_every_frames=16384","eval.episodes=2"]',
    "+frame_caps.ppo=16384",
]


def study(overrides: list[str]) -> str:
    """The ``study`` argument of ``python -m experiments.sb3_reference`` naming the Fig. 2 study of
    ``overrides``: a Hydra list of them, each a quoted string (an ``=`` is not a bare list element)."""
    assert not any("'" in o or "\\" in o for o in overrides)
    return "study=[" + ",".join(f"'{o}'" for o in overrides) + "]"


@pytest.mark.slow
def test_sb3_ppo_is_held_to_the_study_ppo_runs_rules_and_its_record_is_reused(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "fig2"
    args = [
        study([*TINY_SB3, f"out_dir={out}"]),
        "seeds=[0]",
        f"work_dir={tmp_path / 'work'}",
        f"hydra.run.dir={tmp_path}",
    ]
    first = run_cli("experiments.sb3_reference", args, cwd=REPO, timeout=600)
    assert first.returncode == 0, first.stderr[-3000:]
    path = out / "store" / "sb3_ppo_s0.json"
    record = json.loads(path.read_text())
    rules = record["config"]["rules"]
    # TINY_SB3: eval.episodes=2, train.eval_every_frames=16384, frame cap 16384, a 4-sensor env,
    # 4 held-out episodes of the study's seed
    assert (rules["curve_episodes"], rules["eval_every_frames"], rules["frame_cap"]) == (2, 16384, 16384)
    assert rules["env"]["n_sensors"] == 4 and rules["env"]["observation"] == "paper"
    assert record["held_out"]["eval_seed"] == 20_250_702 and record["held_out"]["episodes"] == 4
    assert len(record["held_out"]["per_episode"]["episode_reward"]) == 4
    # one rollout of 8 × 2048 frames reaches the cadence and the cap: evaluated once, then stopped
    assert record["curve"]["frames"] == [8 * 2048] and record["frames"] == 8 * 2048
    assert record["stopped"] == "total_frames" and (tmp_path / "work" / "sb3_ppo_s0.zip").exists()
    cfg = compose_fig2([*TINY_SB3, f"out_dir={out}"])
    assert external.current(cfg, 0, record) is None  # what the docs check, without SB3
    stamp = path.stat().st_mtime_ns
    again = run_cli("experiments.sb3_reference", args, cwd=REPO, timeout=300)
    assert again.returncode == 0 and "reusing its record" in again.stderr
    assert path.stat().st_mtime_ns == stamp
    # A record that a code change retired is scored again from its model: the same numbers keep it
    path.write_text(json.dumps({**record, "golden": "an-older-fingerprint"}))
    rescored = run_cli("experiments.sb3_reference", args, cwd=REPO, timeout=300)
    assert rescored.returncode == 0 and "the same numbers: kept" in rescored.stderr, rescored.stderr[-2000:]
    assert json.loads(path.read_text()) == {**record, "schema": record["schema"]}


@pytest.mark.slow
def test_a_twice_killed_sb3_run_resumes_each_time_to_the_unbroken_runs_record(tmp_path):
    pytest.importorskip("stable_baselines3")
    import torch

    # No plateau stop: four rollouts to the frame cap, an evaluation after each.
    tiny = [*TINY_SB3[:-1], "+frame_caps.ppo=65536", "plateau_window=null"]

    def args(name):
        return [
            study([*tiny, f"out_dir={tmp_path / name}"]),
            "seeds=[0]",
            f"work_dir={tmp_path / f'work_{name}'}",
            f"hydra.run.dir={tmp_path}",
        ]

    unbroken = run_cli("experiments.sb3_reference", args("unbroken"), cwd=REPO, timeout=600)
    assert unbroken.returncode == 0, unbroken.stderr[-3000:]
    resume_file = tmp_path / "work_broken" / "sb3_ppo_s0.resume.pt"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}

    def evaluations_saved() -> int:
        try:
            return len(torch.load(resume_file, weights_only=True)["progress"]["curve"]["frames"])
        except (OSError, RuntimeError, EOFError):
            return 0

    # Killed (SIGKILL: no handler runs) once its first evaluation is saved, then, resumed, once
    # its second is: the resumed run saves as the first did.
    for saved in (1, 2):
        killed = subprocess.Popen(
            [sys.executable, "-m", "experiments.sb3_reference", *args("broken")],
            cwd=REPO,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 600
        while evaluations_saved() < saved and killed.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        killed.kill()
        killed.wait()
        assert evaluations_saved() >= saved  # a save may land in the 0.2 s before the kill
    assert not (tmp_path / "broken" / "store" / "sb3_ppo_s0.json").exists()
    resumed = run_cli("experiments.sb3_reference", args("broken"), cwd=REPO, timeout=600)
    assert resumed.returncode == 0 and "resuming from" in resumed.stderr, resumed.stderr[-3000:]
    assert not resume_file.exists()  # the record stands for the run now

    def numbers(name):
        record = json.loads((tmp_path / name / "store" / "sb3_ppo_s0.json").read_text())
        record["curve"].pop("train_s")
        return {k: v for k, v in record.items() if k not in ("finished_utc", "train_s", "wall_s")}

    whole, pieced = numbers("unbroken"), numbers("broken")
    assert whole["curve"]["frames"] == [16384, 32768, 49152, 65536] and whole["stopped"] == "total_frames"
    assert pieced == whole


def test_a_resume_file_of_another_run_or_older_code_is_refused_by_name(tmp_path):
    import torch

    from uavbls.training.checkpoint import CheckpointError

    path = tmp_path / "sb3_ppo_s0.resume.pt"
    torch.save({"format": sb3_reference.RESUME_FORMAT, "key": "k-old", "golden": "g"}, path)
    with pytest.raises(CheckpointError, match=r"belongs to another run \(key k-old, this one k-new\)"):
        sb3_reference.load_progress(path, model=None, key="k-new", golden="g")
    with pytest.raises(CheckpointError, match=r"moved the env or the baselines \(fingerprint g, now g2\)"):
        sb3_reference.load_progress(path, model=None, key="k-old", golden="g2")
    # the right run, but a file that lacks what a resume needs: one line, no traceback
    with pytest.raises(CheckpointError, match=r"is not a usable SB3 reference resume file: 'policy'"):
        model = SimpleNamespace(policy=SimpleNamespace(load_state_dict=lambda state: None))
        sb3_reference.load_progress(path, model=model, key="k-old", golden="g")
    path.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        sb3_reference.load_progress(path, model=None, key="k-new", golden="g")


def test_the_study_argument_names_the_study_its_overrides_compose(tmp_path):
    """What the slow tests above pass, checked without SB3: each quoted override arrives whole."""
    overrides = [*TINY_SB3, f"out_dir={tmp_path}"]
    cfg = compose_config(CONF_DIR / "sb3_reference", "sb3_reference", [study(overrides), "seeds=[0]"])
    assert list(cfg.study) == overrides and list(cfg.seeds) == [0] and cfg.work_dir is None
    assert sb3_reference.study_config(list(cfg.study)) == compose_fig2(overrides)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["seeds=[-1]"], r"seeds=\[-1\] is invalid: must be integers >= 0"),
        (["seeds=[]"], r"seeds=\[\] is invalid: must name at least one seed"),
        ([study(["observation=fancy"])], r"study=\['observation=fancy'\] is invalid: observation='fancy' is invalid"),
        ([study(["profile=nonexistent"])], r"study=\['profile=nonexistent'\] is invalid: .*profile"),
    ],
)
def test_bad_arguments_are_refused_in_one_line_naming_the_field(args, message):
    """Checked before SB3 is looked for, so without it too; the CLI prints the line, no traceback."""
    cfg = compose_config(CONF_DIR / "sb3_reference", "sb3_reference", args)
    with pytest.raises(SystemExit, match=f"^sb3_reference: {message}"):
        sb3_reference.main(cfg)


def test_the_cli_refuses_a_study_that_does_not_compose_without_a_traceback(tmp_path):
    done = run_cli("experiments.sb3_reference", [study(["observation=fancy"]), f"hydra.run.dir={tmp_path}"], cwd=REPO)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr[-2000:]
    assert done.stderr.strip().splitlines()[-1] == (
        "sb3_reference: study=['observation=fancy'] is invalid: observation='fancy' is invalid: must be 'paper' or 'rich'"
    )


def test_a_cadence_sb3_cannot_keep_is_refused_by_name():
    with pytest.raises(ValueError, match=r"eval_every_frames=128 is not a multiple of SB3's rollout of 16384"):
        external.study_rules(compose_fig2(["profile=tiny"]), 0)


def test_without_sb3_the_reference_says_how_to_install_it(monkeypatch):
    import builtins

    from experiments import sb3_reference

    real_import = builtins.__import__

    def no_sb3(name, *args, **kwargs):
        if name.startswith("stable_baselines3"):
            raise ImportError("No module named 'stable_baselines3'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_sb3)
    assert "pip install -e '.[bench]'" in sb3_reference.missing_sb3_message()


def test_only_current_records_are_shown(tmp_path, monkeypatch):
    cfg = compose_fig2([*TINY_SB3, f"out_dir={tmp_path}"])
    rules = dataclasses.asdict(external.study_rules(cfg, 0))
    monkeypatch.setattr("uavbls.study.external.checkable_baseline_fingerprint", lambda: "today")

    def write(seed: int, record_rules: dict, golden: str) -> None:
        record = {"schema": 1, "key": f"k{seed}", "golden": golden, "config": {"rules": record_rules}}
        (tmp_path / f"sb3_ppo_s{seed}.json").write_text(json.dumps(record))

    write(0, rules, "today")  # current
    assert [r["key"] for r in external_records(cfg, tmp_path)["sb3_ppo"]] == ["k0"]
    write(0, {**rules, "held_out_seed": 5}, "today")  # other held-out episodes
    assert external_records(cfg, tmp_path) == {}
    write(0, {**rules, "env": {**rules["env"], "n_sensors": 5}}, "today")  # another env
    assert external_records(cfg, tmp_path) == {}
    write(0, rules, "yesterday")  # before a change to the env or the baselines' code
    assert external_records(cfg, tmp_path) == {}


def test_the_learners_above_an_outside_learners_plateau_are_named():
    def result(rewards: dict[str, float]) -> dict:
        kinds = {"sb3": "external", "tour": "baseline"}
        policies = [
            SimpleNamespace(id=i, label=i.upper(), kind=kinds.get(i, "learning"), runs=[{"stopped": "plateau"}])
            for i in rewards
        ]
        return {"policies": policies, "stats": {"means": {i: {OBJECTIVE: {"estimate": r}} for i, r in rewards.items()}}}

    # a baseline above it is not a learner; a learner at exactly its level is not above it
    (line, _) = external_aim(result({"a": 380.0, "b": 350.0, "c": 300.0, "sb3": 350.0, "tour": 400.0}))
    assert line == "Above SB3's plateau (+350.0, 1 run, stopped by plateau): A (+380.0)."
    (line, _) = external_aim(result({"c": 300.0, "sb3": 350.0}))
    assert line.endswith(": none of the learners above.")
    assert external_aim(result({"a": 380.0})) == []


def test_an_outside_learner_moves_no_other_number_of_the_study(monkeypatch):
    import numpy as np

    from uavbls.envs.config import EnvConfig
    from uavbls.report import study_report
    from uavbls.report.analysis import METRICS, Policy
    from uavbls.report.study_report import analyse

    rng = np.random.default_rng(0)

    def policy(pid: str, kind: str, runs: int, shift: float) -> Policy:
        scores = {k: rng.normal(shift, 10.0, (runs, 6)) for k in METRICS}
        curves = (
            [(np.array([1e5, 2e5, 3e5 + 1e5 * i]), rng.normal(shift, 5.0, 3)) for i in range(runs)] if runs > 1 else []
        )
        return Policy(pid, pid.upper(), kind, scores, {}, list(range(runs)), curves)

    ours = [
        policy("sac_pp", "learning", 3, 300.0),
        policy("sac", "learning", 3, 250.0),
        policy("tour", "baseline", 1, 260.0),
    ]
    outside = policy("sb3_ppo", "external", 3, 320.0)
    outside.curves = [(np.array([1e5, 9e5]), np.array([100.0, 350.0]))] * 3  # a longer run than any of ours
    baselines = {"tour": [{"held_out": {"per_episode": {"generated_bits": [1e8] * 6}}}]}
    monkeypatch.setattr(study_report, "convergence", lambda policies, cfg: {})
    monkeypatch.setattr(study_report, "paper_claims", lambda policies, stats, speed: [])
    cfg = compose_fig2(["profile=tiny", "n_boot=200"])
    env = OmegaConf.to_container(OmegaConf.structured(EnvConfig(n_sensors=4, horizon_slots=20)))
    results = []
    for extra in ([], [outside]):
        monkeypatch.setattr(study_report, "collect", lambda *args, extra=extra: [*ours[:2], *extra, ours[2]])
        results.append(analyse(cfg, {}, baselines, {}, "x", env))
    without, with_outside = results
    for name in ("means", "iqm", "probability_of_improvement"):
        assert {p: v for p, v in with_outside["stats"][name].items() if p != "sb3_ppo"} == without["stats"][name]
    assert "sb3_ppo" in with_outside["stats"]["probability_of_improvement"]
    assert with_outside["curves"]["steps"] == without["curves"]["steps"]  # the learners' grid
    assert {p: c for p, c in with_outside["curves"]["policies"].items() if p != "sb3_ppo"} == without["curves"][
        "policies"
    ]
