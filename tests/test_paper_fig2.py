"""The Fig. 2 reproduction pipeline: its profiles compose, and the tiny one runs end to end through
the real CLIs, writes every output, and reuses its runs when started again."""

from __future__ import annotations

import csv
import json
import sys

import numpy as np
import pytest
import torch
from conftest import REPO, run_cli
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

sys.path.insert(0, str(REPO))
from uavbls.study.config import Fig2Config
from uavbls.study.plan import plan_runs

FIG2_CONF = REPO / "conf" / "fig2"
OUTPUTS = (
    "fig2.png",
    "fig2a.png",
    "fig2b.png",
    "fig2c.png",
    "fig2d.png",
    "aggregates.png",
    "fig2_axes.png",
    "results.csv",
    "results.json",
    "results.md",
    "plan.json",
)


def compose_fig2(overrides: list[str]) -> Fig2Config:
    with initialize_config_dir(config_dir=str(FIG2_CONF), version_base="1.3"):
        config = OmegaConf.to_object(compose("paper_fig2", overrides=overrides))
    assert isinstance(config, Fig2Config)
    return config


@pytest.mark.parametrize("profile", ["tiny", "quick", "full", "converged"])
def test_every_profile_composes_and_plans_identical_budgets(profile):
    config = compose_fig2([f"profile={profile}"])
    assert config.name == f"paper_fig2-{profile}" + ("-paper" if profile == "converged" else "")
    runs = plan_runs(config)
    assert len(runs) == len(config.algorithms) * len(config.seeds)
    for run in runs:
        assert f"train.total_frames={config.frame_caps.get(run.variant, config.total_frames)}" in run.overrides
        assert f"logger.group={config.name}" in run.overrides and "threads=1" in run.overrides
    if profile != "tiny":
        assert len(config.seeds) >= (3 if profile == "quick" else 5)
        assert {"sac_pp", "sac", "tqc", "td3", "ppo", "sac_per", "sac_performer"} <= set(config.algorithms)
        by_name = {run.name: run.overrides for run in runs}
        assert {"algo=sac", "replay=prioritized"} <= set(by_name["sac_per_s0"])
        assert {"algo=sac", "model.actor=performer"} <= set(by_name["sac_performer_s0"])


def test_the_converged_profile_stops_runs_at_a_plateau_or_frame_cap_in_either_observation_mode():
    for observation in ("paper", "rich"):
        config = compose_fig2(["profile=converged", f"observation={observation}"])
        assert config.name == f"paper_fig2-converged-{observation}" and config.eval_episodes >= 32
        assert config.store_dir == f"experiments/results/store/paper_fig2-converged-{observation}"
        for run in plan_runs(config):
            assert {f"env.observation={observation}", "regime=parallel"} <= set(run.overrides)
            assert {"train.plateau_window=5", "train.plateau_tolerance=10.0"} <= set(run.overrides)
            # nothing in a study's budget counts seconds
            assert not any("wall" in o or o.endswith("_s") for o in run.overrides), run.overrides
            assert any(o.startswith("train.eval_every_frames=") for o in run.overrides)
    with pytest.raises(ValueError, match="observation='markov'"):
        compose_fig2(["profile=converged", "observation=markov"])


def test_run_order_changes_the_dispatch_order_only():
    by_learner = plan_runs(compose_fig2(["profile=converged", "seeds=[0,1]"]))
    by_seed = plan_runs(compose_fig2(["profile=converged", "seeds=[0,1]", "run_order=seed"]))
    learners = list(dict.fromkeys(run.variant for run in by_learner))
    assert [run.name for run in by_learner] == [f"{v}_s{s}" for v in learners for s in (0, 1)]
    assert [run.name for run in by_seed] == [f"{v}_s{s}" for s in (0, 1) for v in learners]
    assert {r.name: r.overrides for r in by_seed} == {r.name: r.overrides for r in by_learner}
    with pytest.raises(ValueError, match="run_order='random'"):
        compose_fig2(["profile=converged", "run_order=random"])


def test_learning_curves_hold_a_stopped_runs_last_evaluation():
    from uavbls.report.analysis import Policy, learning_curves

    short = (np.array([0.0, 10.0]), np.array([0.0, 10.0]))  # stopped at 10 s
    long = (np.array([0.0, 20.0]), np.array([0.0, 40.0]))
    policy = Policy("p", "P", "learning", {}, {}, [0, 1], [short, long])
    evaluations = learning_curves([policy], Fig2Config(curve_key="eval/episode_reward", curve_points=3))
    assert evaluations["steps"] == [0.0, 10.0, 20.0]  # to the longest run; the short one keeps its 10
    assert evaluations["policies"]["p"]["mean"] == pytest.approx([0.0, 15.0, 25.0])


def test_learning_curves_are_drawn_against_frames_updates_and_seconds():
    from uavbls.report.analysis import Policy, curves_by_axis

    runs = [
        {"curve_frames": [0, 100], "updates_curve": [0, 10], "train_s_curve": [0.0, 5.0], "eval_reward": [0.0, 10.0]},
        {
            "curve_frames": [0, 100, 200],
            "updates_curve": [0, 30, 40],
            "train_s_curve": [0.0, 4.0, 8.0],
            "eval_reward": [0.0, 20.0, 30.0],
        },
    ]
    policy = Policy("p", "P", "learning", {}, {}, [0, 1], runs=runs)
    by_axis = curves_by_axis([policy], Fig2Config(curve_points=3))
    assert set(by_axis) == {"frames", "updates", "train_s"}
    assert by_axis["frames"]["steps"] == [0.0, 100.0, 200.0]
    assert by_axis["frames"]["policies"]["p"]["mean"] == pytest.approx([0.0, (10 + 20) / 2, (10 + 30) / 2])
    # 20 updates: the first run has held its 10 since its 10th update, the second is 2/3 of the way to 20
    assert by_axis["updates"]["steps"] == [0.0, 20.0, 40.0]
    assert by_axis["updates"]["policies"]["p"]["mean"] == pytest.approx([0.0, (10 + 20 * 20 / 30) / 2, (10 + 30) / 2])
    assert by_axis["train_s"]["steps"] == [0.0, 4.0, 8.0]
    assert by_axis["train_s"]["policies"]["p"]["mean"] == pytest.approx([0.0, (8 + 20) / 2, (10 + 30) / 2])


def test_a_policys_intervals_do_not_move_when_another_policy_lands():
    """The prose quotes intervals from these tables: one policy's must stay put while the other
    learners' runs land (they once shared one random stream, so every landing moved them all)."""
    from uavbls.report.analysis import METRICS, OBJECTIVE, Policy, statistics

    rng = np.random.default_rng(7)

    def policy(name: str, runs: int) -> Policy:
        scores = {key: rng.normal(100, 20, (runs, 6)) for key in METRICS}
        curves = [(np.array([0.0, 10.0]), rng.normal(50, 10, 2)) for _ in range(runs)]
        return Policy(name, name.upper(), "learning", scores, {}, list(range(runs)), curves)

    cfg = Fig2Config(n_boot=200, reference="sac_pp")
    sac_pp, sac = policy("sac_pp", 3), policy("sac", 2)
    alone = statistics([sac_pp, sac], cfg)
    joined = statistics([policy("tqc", 4), sac_pp, policy("td3", 1), sac], cfg)
    assert joined["means"]["sac_pp"] == alone["means"]["sac_pp"]
    assert joined["iqm"]["sac"] == alone["iqm"]["sac"]
    assert joined["probability_of_improvement"]["sac"] == alone["probability_of_improvement"]["sac"]
    assert alone["means"]["sac_pp"][OBJECTIVE]["low"] < alone["means"]["sac_pp"][OBJECTIVE]["high"]


def test_a_typo_in_the_pipeline_config_fails_at_composition():
    with pytest.raises(Exception, match="seedz"):
        compose_fig2(["profile=tiny", "seedz=[1]"])


def test_zero_parallel_jobs_fail_at_composition():
    with pytest.raises(ValueError, match="jobs=0"):
        compose_fig2(["profile=tiny", "jobs=0"])


@pytest.mark.slow
def test_tiny_profile_runs_end_to_end_through_the_store_and_reuses_its_runs(tmp_path, monkeypatch):
    out = tmp_path / "fig2"
    args = ["profile=tiny", f"out_dir={out}", "jobs=1"]  # joblib in the dispatcher's process (lanes: test_launch)
    first = run_cli("experiments.paper_fig2", args, cwd=REPO, timeout=300)
    assert first.returncode == 0, first.stderr[-3000:]
    for name in OUTPUTS:
        assert (out / name).exists(), name
    results = json.loads((out / "results.json").read_text())
    policies = results["policies"]
    assert {"sac_pp", "sac", "random", "hover", "sweep", "greedy", "tour"} <= set(policies)
    store = out / "store"
    for run in ("sac_pp_s0", "sac_pp_s1", "sac_s0", "sac_s1"):
        record = json.loads((store / f"{run}.json").read_text())
        assert record["held_out"]["eval_seed"] == 20_250_702 and record["held_out"]["episodes"] == 4
        assert record["stopped"] == "plateau" and record["frames"] == record["curve"]["frames"][-1]
        assert len(record["curve"]["frames"]) == len(record["curve"]["train_s"]) == 2
        assert record["commit"] and record["golden"] and record["config"]["seed"] == record["seed"]
        assert record["platform"]["aten_kernels"] == torch.backends.cpu.get_cpu_capability()
    for policy_id in policies:
        assert (out / "trajectories" / f"{policy_id}.png").exists()
    assert set(results["learning_curves_by_axis"]) == {"frames", "updates", "train_s"}
    assert results["learning_curves_by_axis"]["frames"] == results["learning_curves"]  # the tiny profile's axis
    assert len(results["learning_curves"]["steps"]) == 10 and set(results["learning_curves"]["policies"]) == {
        "sac_pp",
        "sac",
    }
    assert set(results["probability_of_improvement"]) == set(policies) - {"sac_pp"}
    # the plateau stop ended every run at its 2nd evaluation, and the pipeline says so
    assert (out / "plateaus.png").exists()
    for policy_id in ("sac_pp", "sac"):
        training = policies[policy_id]["training"]
        assert training["stopped"] == ["plateau", "plateau"] and training["runs_at_plateau"] == 2
        assert [len(c["eval_reward"]) for c in training["eval_curves"]] == [2, 2]
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["figure"] for r in rows} == {"fig2a", "fig2b", "fig2c", "fig2d", "table", "aggregates"}
    assert all(float(r["ci_low"]) <= float(r["estimate"]) + 1e-9 <= float(r["ci_high"]) + 2e-9 for r in rows)
    table = (out / "results.md").read_text()
    assert "| SAC-PP | learning | 2 |" in table and "| Tour | baseline | 1 |" in table

    # Started again, every run is reused from the store, and the outputs come out the same.
    stamps = {p: p.stat().st_mtime_ns for p in sorted(store.glob("*.json"))}
    again = run_cli("experiments.paper_fig2", args, cwd=REPO, timeout=200)
    assert again.returncode == 0, again.stderr[-3000:]
    assert (out / "logs" / "dispatch.log").read_text().count("reusing its record") == 4
    assert stamps == {p: p.stat().st_mtime_ns for p in stamps}, "a finished run was redone"
    assert (out / "results.md").read_text() == table

    # The report from the store alone, in another folder, needs no run folder; docs= re-renders a
    # page's block. An outside learner's record that the study's rules cannot stand for is left out.
    from uavbls.study.store import SCHEMA

    (store / "sb3_ppo_s0.json").write_text(json.dumps({"schema": SCHEMA}))
    study = f"profile=tiny store_dir={store}"
    page = tmp_path / "page.md"
    opening = f"<!-- generated: python -m experiments.paper_fig2 {study} -->\n"
    page.write_text(f"Intro.\n\n{opening}stale\n<!-- end generated -->\n")
    elsewhere = tmp_path / "report"
    arguments = [*study.split(), f"out_dir={elsewhere}", "report_only=true", f"docs={page}"]
    only = run_cli("experiments.paper_fig2", arguments, cwd=REPO, timeout=200)
    assert only.returncode == 0, only.stderr[-3000:]
    assert not (elsewhere / "runs").exists()
    assert (elsewhere / "results.md").read_text() == table.replace(
        " profile=tiny`", f" {study.replace(f' store_dir={store}', '')}`"
    )
    assert "sb3_ppo_s0 is left out: cannot be held to this study's rules" in only.stdout + only.stderr
    rendered = page.read_text()
    assert rendered.startswith(f"Intro.\n\n{opening}") and "stale" not in rendered
    assert "| SAC-PP | learning | 2 |" in rendered


def test_the_paper_claims_are_checked_on_the_metric_each_is_stated_for():
    from uavbls.report.analysis import Policy
    from uavbls.report.claims import paper_claims

    # reward, data [bit], energy [J], fairness per policy, chosen so that the answers are known
    table = {
        "sac_pp": (300, 4e8, 30_000, 0.8),
        "sac_per": (250, 3e8, 30_500, 0.7),
        "sac_performer": (150, 3e8, 30_000, 0.9),  # the fairest: SAC-PP is not
        "sac": (200, 2e8, 31_000, 0.6),
        "tqc": (100, 2e8, 34_000, 0.6),  # 13 % above SAC-PP's energy: not comparable
        "td3": (50, 1e8, 25_000, 0.5),  # less energy than PPO
        "ppo": (-10, 1e8, 26_000, 0.5),
        "tour": (260, 3e8, 28_000, 0.9),
    }
    keys = ("episode_reward", "data_bits", "energy_J", "fairness")
    policies = [Policy(pid, pid.upper(), "baseline" if pid == "tour" else "learning", {}, {}, [0]) for pid in table]
    stats = {
        "means": {
            pid: {**{k: {"estimate": v} for k, v in zip(keys, values)}, "collected_share": {"estimate": 0.5}}
            for pid, values in table.items()
        },
        "probability_of_improvement": {},
    }
    learners = [pid for pid in table if pid != "tour"]
    speed = {
        "policies": {
            pid: {
                "seed_std": 5.0 if pid == "sac_pp" else 10.0,
                "frames_to_greedy_full": [100_000] if pid == "sac_pp" else [300_000],
                "frames_to_tour": [200_000] if pid == "sac_pp" else [None],
                "auc": [100.0] if pid == "sac_pp" else [50.0],
            }
            for pid in learners
        }
    }
    claims = paper_claims(policies, stats, speed)
    verdicts = {c["claim"]: c["holds"] for c in claims}
    assert list(verdicts.values()) == [
        True,  # highest reward
        True,  # highest data
        False,  # highest fairness: SAC+Performer's
        True,  # above the non-learning schemes
        True,  # most stable
        True,  # TD3 and PPO collect the least data
        False,  # energy comparable: TQC is 13 % above
        False,  # PPO least energy: TD3's is lower
        True,  # SAC and TQC fairer than TD3 and PPO
        True,  # TD3 and PPO the least fair
        True,  # faster convergence: fewer frames to both levels, larger AUC
        True,  # PER helps SAC
        False,  # the Performer alone does not
    ], verdicts
    assert {c["metric"] for c in claims} >= {
        "eval/data_bits",
        "eval/fairness",
        "frames to the Greedy and Tour levels, AUC",
    }
    only_sac_pp = [p for p in policies if p.id in ("sac_pp", "tour")]
    partial = paper_claims(only_sac_pp, stats, {"policies": {"sac_pp": speed["policies"]["sac_pp"]}})
    assert [c["holds"] for c in partial].count(None) == len(partial) - 1  # all but "above the non-learning schemes"


def test_the_planner_aim_is_met_only_at_or_above_the_planner_and_a_thousand_times_faster():
    from types import SimpleNamespace

    from uavbls.report.analysis import OBJECTIVE
    from uavbls.report.tables import planner_aim

    def result(rewards: dict[str, float]) -> dict:
        policies = [SimpleNamespace(id=i, label=i.upper(), kind="learning") for i in rewards]
        stats = {"means": {i: {OBJECTIVE: {"estimate": r}} for i, r in rewards.items()}}
        return {"policies": policies, "stats": stats}

    timed = {"learners": {"a": {"planner_over_network": 1200.0}, "b": {"planner_over_network": 300.0}}}
    # a: 110 % and 1200× faster meets it; b: above the planner but only 300× faster does not
    assert "**met** by A (110 %" in planner_aim(result({"a": 110.0, "b": 120.0}), 100.0, timed)
    assert "**not met**: at or above the planner, B (120 %) decides only 300× faster" in planner_aim(
        result({"a": 90.0, "b": 120.0}), 100.0, timed
    )
    assert "the best learner, A, reaches 90 %" in planner_aim(result({"a": 90.0, "b": 80.0}), 100.0, timed)
    assert "at an unmeasured speed" in planner_aim(result({"a": 101.0}), 100.0, None)


def test_the_states_table_compares_each_learner_on_the_same_episodes():
    from types import SimpleNamespace

    from uavbls.policies.registry import PLANNER
    from uavbls.report.analysis import COLLECTED_SHARE, OBJECTIVE
    from uavbls.report.tables import states_table

    rng = np.random.default_rng(3)
    rich_scores, paper_scores = rng.normal(300, 20, (3, 4)), rng.normal(250, 20, (2, 4))

    def result(scores, planner=True):
        policy = SimpleNamespace(
            id="sac_pp", label="SAC-PP", kind="learning", scores={OBJECTIVE: scores}, runs=[0] * len(scores)
        )
        shares = {"fairness": {"estimate": scores.mean() / 1000}, COLLECTED_SHARE: {"estimate": scores.mean() / 500}}
        means = {"sac_pp": {OBJECTIVE: {"estimate": float(scores.mean())}, **shares}}
        if planner:
            means[PLANNER] = {OBJECTIVE: {"estimate": 400.0}}
        return {"policies": [policy], "stats": {"means": means}}

    cfg = compose_fig2(["profile=converged", "observation=rich"])
    row = next(
        line for line in states_table(result(rich_scores), result(paper_scores), cfg) if line.startswith("| SAC-PP")
    )
    # P(rich > paper), by hand: per episode, the share of (rich run, paper run) pairs the rich run wins
    wins = [np.mean([[r > p for p in paper_scores[:, e]] for r in rich_scores[:, e]]) for e in range(4)]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == f"2, {paper_scores.mean():+.1f} ({100 * paper_scores.mean() / 400:.0f} %)"
    assert cells[2] == f"3, {rich_scores.mean():+.1f} ({100 * rich_scores.mean() / 400:.0f} %)"
    assert cells[3] == f"{rich_scores.mean() - paper_scores.mean():+.1f}"
    assert cells[4].startswith(f"{np.mean(wins):.2f} [")
    assert cells[5] == f"{paper_scores.mean() / 1000:.2f} → {rich_scores.mean() / 1000:.2f}"
    assert cells[6] == f"{paper_scores.mean() / 5:.0f} % → {rich_scores.mean() / 5:.0f} %"
    assert states_table(result(rich_scores), None, cfg)[0].startswith("The paper-state study has no record")


def test_the_budget_test_calls_flat_only_what_stays_within_the_tolerance():
    import dataclasses

    from uavbls.report.analysis import Policy, budget_test
    from uavbls.study.plan import compose_fig2

    cfg = dataclasses.replace(compose_fig2(["profile=tiny"]), plateau_tolerance=10.0)
    frames = [0.0, 50.0, 100.0]

    def learner(pid: str, *curves: list[float]) -> Policy:
        runs = [{"curve_frames": frames, "eval_reward": curve} for curve in curves]
        return Policy(pid, pid, "learning", {}, {}, list(range(len(curves))), runs=runs)

    tol = cfg.plateau_tolerance
    # at 80 frames the curve [0, 40, 100] reads 40 + 60 · 30/50 = 76: the last fifth adds 24
    rising = learner("rising", [0.0, 40.0, 100.0], [0.0, 40.0, 100.0])
    flat = learner("flat", [0.0, 100.0, 100.0 + tol / 4], [0.0, 100.0, 100.0 - tol / 4])
    mixed = learner("mixed", [0.0, 100.0, 100.0 + 5 * tol], [0.0, 100.0, 100.0 - 5 * tol])
    baseline = Policy("tour", "Tour", "baseline", {}, {}, [None])
    result = budget_test([rising, flat, mixed, baseline], cfg)["policies"]
    assert set(result) == {"rising", "flat", "mixed"}
    assert result["rising"]["changes"] == pytest.approx([24.0, 24.0]) and result["rising"]["verdict"] == "rising"
    assert result["flat"]["verdict"] == "flat" and result["mixed"]["verdict"] == "unclear"
    falling = budget_test([learner("falling", [0.0, 100.0, 50.0])], cfg)["policies"]["falling"]
    # at 80 frames [0, 100, 50] reads 100 − 50 · 30/50 = 70: the last fifth loses 20
    assert falling["changes"] == pytest.approx([50.0 - 70.0]) and falling["verdict"] == "falling"
