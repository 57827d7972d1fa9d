"""SB3's PPO as an outside reference of a Fig. 2 study: trained under the study's own rules into
its store, and shown (kind "external") beside the learners, with the aim above it computed."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
from conftest import REPO, run_cli

from experiments.paper_fig2 import OBJECTIVE, compose_fig2, external_aim, external_records


def test_sb3_ppo_is_held_to_the_study_ppo_runs_rules_and_its_record_is_reused(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "fig2"
    args = ["profile=tiny", f"out_dir={out}", "--seeds", "0", "--work-dir", str(tmp_path / "work")]
    first = run_cli("experiments.sb3_reference", args, cwd=REPO, timeout=600)
    assert first.returncode == 0, first.stderr[-3000:]
    path = out / "store" / "sb3_ppo_s0.json"
    record = json.loads(path.read_text())
    rules = record["config"]["rules"]
    # conf/fig2/profile/tiny.yaml: eval.episodes=2, train.eval_every_frames=128, total_frames 256,
    # a 4-sensor env, 4 held-out episodes of the study's seed; the curve's seed is 0 + seed_offset
    assert (rules["curve_episodes"], rules["eval_every_frames"], rules["frame_cap"]) == (2, 128, 256)
    assert rules["env"]["n_sensors"] == 4 and rules["env"]["observation"] == "paper"
    assert record["held_out"]["eval_seed"] == 20_250_702 and record["held_out"]["episodes"] == 4
    assert len(record["held_out"]["per_episode"]["episode_reward"]) == 4
    # SB3's first rollout is 8 envs × 2048 steps: the first evaluation after it is over the cap
    assert record["curve"]["frames"] == [8 * 2048] and record["frames"] == 8 * 2048
    assert record["stopped"] == "total_frames" and (tmp_path / "work" / "sb3_ppo_s0.zip").exists()
    stamp = path.stat().st_mtime_ns
    again = run_cli("experiments.sb3_reference", args, cwd=REPO, timeout=300)
    assert again.returncode == 0 and "reusing its record" in again.stderr
    assert path.stat().st_mtime_ns == stamp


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


def test_only_records_made_for_the_studys_env_and_episodes_are_shown(tmp_path):
    cfg = compose_fig2(["profile=tiny", f"out_dir={tmp_path}"])
    env = {"n_sensors": 4, "observation": "paper"}

    def write(seed: int, eval_seed: int, episodes: int, record_env: dict) -> None:
        record = {
            "schema": 1,
            "key": f"k{seed}",
            "held_out": {"eval_seed": eval_seed, "episodes": episodes},
            "config": {"rules": {"env": record_env}},
        }
        (tmp_path / f"sb3_ppo_s{seed}.json").write_text(json.dumps(record))

    write(0, cfg.eval_seed, cfg.eval_episodes, env)  # the study's
    write(1, cfg.eval_seed + 1, cfg.eval_episodes, env)  # other episodes
    assert [r["key"] for r in external_records(cfg, tmp_path, env)["sb3_ppo"]] == ["k0"]
    assert external_records(cfg, tmp_path, {**env, "n_sensors": 5}) == {}  # another env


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
    assert line.endswith(": no learner.")
    assert external_aim(result({"a": 380.0})) == []
