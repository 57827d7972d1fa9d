"""experiments.shortfall's measurements against independent computations on a tiny env: the reward
terms sum to the env's own reward, the per-sensor shares are the env's own collected/generated
totals, the distance quartiles hold every sensor once, the flight counts of a known path; and the
CLI end to end on a tiny trained run (no /work/studies needed)."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import torch
from conftest import REPO, run_cli
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import step_mdp
from uavbls.conf import CONF_DIR

from uavbls.config.compose import compose_config
from uavbls.envs import EnvConfig, UavBlsEnv, physics
from uavbls.policies.registry import make_baseline
from uavbls.policies.scoring import rollout

sys.path.insert(0, str(REPO))
from experiments import shortfall

TINY = EnvConfig(n_sensors=4, horizon_slots=20)
SEED = 11


class Constant(TensorDictModuleBase):
    in_keys = ["observation"]  # noqa: RUF012
    out_keys = ["action"]  # noqa: RUF012

    def __init__(self, action):
        super().__init__()
        self.action = torch.tensor(action, dtype=torch.float32)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td.set("action", self.action.expand(*td.batch_size, 3).clone())
        return td


def by_hand(env: UavBlsEnv, policy, seed: int) -> dict[str, torch.Tensor]:
    """One episode per row stepped by hand; the env's own totals read before anything resets it."""
    env.set_seed(seed)
    td = env.reset()
    rewards = []
    for _ in range(env.config.horizon_slots):
        td = env.step(policy(td))
        rewards.append(td["next", "reward"].squeeze(-1))
        td = step_mdp(td, keep_other=True)
    return {
        "reward": torch.stack(rewards, dim=1).double().sum(-1),
        "generated": env.generated_total_bits.double().clone(),
        "collected": env.collected_total_bits.double().clone(),
        "harvested": env.harvested_J.double().clone(),
        "sensor_xy": env.sensor_xy_m.double().clone(),
    }


@pytest.mark.parametrize("policy_name", ["tour", "constant"])
def test_the_terms_sum_to_the_env_reward_and_the_shares_are_the_env_totals(policy_name):
    env = UavBlsEnv(TINY, batch_size=3, seed=0)
    policy = make_baseline("tour", env) if policy_name == "tour" else Constant([0.6, 0.4, 0.5])
    truth = by_hand(env, policy, SEED)
    trajectory = rollout(env, make_baseline("tour", env) if policy_name == "tour" else policy, seed=SEED)
    m = shortfall.measure(env, trajectory)
    torch.testing.assert_close(m["reward"], truth["reward"], atol=1e-4, rtol=0)
    terms = sum(m[f"terms/{t}"] for t in shortfall.TERMS)
    torch.testing.assert_close(terms, truth["reward"], atol=1e-3, rtol=0)
    rw = TINY.reward
    torch.testing.assert_close(m["terms/data"], rw.beta * truth["collected"].sum(-1) / rw.data_ref_bits)
    torch.testing.assert_close(
        m["fairness_final"], physics.jain_fairness(truth["harvested"]).double(), atol=1e-5, rtol=1e-5
    )
    sensors = shortfall.per_sensor(env, trajectory)
    torch.testing.assert_close(sensors["generated_bits"], truth["generated"], rtol=1e-5, atol=1.0)
    expected = truth["collected"] / truth["generated"]
    torch.testing.assert_close(sensors["share"], expected, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(sensors["harvested_J"], truth["harvested"], rtol=1e-5, atol=1e-12)
    torch.testing.assert_close(shortfall.sensor_positions_m(env, trajectory), truth["sensor_xy"], rtol=0, atol=1e-3)
    # the share by quartile of distance from the start, computed here with numpy
    xy, start = truth["sensor_xy"].numpy(), np.array([TINY.area.start_x_m, TINY.area.start_y_m])
    for row in range(3):
        order = np.argsort(np.linalg.norm(xy[row] - start, axis=-1))  # 4 sensors: one per quartile
        for q in range(4):
            assert m[f"by_start/q{q + 1}/share"][row].item() == pytest.approx(expected[row, order[q]].item(), abs=1e-6)
    starved = (expected < shortfall.STARVED_SHARE).double().mean(-1)
    torch.testing.assert_close(m["starved"], starved)
    # the horizon splits add up to the episode
    torch.testing.assert_close(m["horizon/data_first_half_Mbit"] + m["horizon/data_second_half_Mbit"], m["data_Mbit"])
    quarters = sum(m[f"horizon/data_q{q}_Mbit"] for q in range(1, 5))
    torch.testing.assert_close(quarters, m["data_Mbit"])
    fairness = sum(m[f"horizon/fairness_term_q{q}"] for q in range(1, 5))
    torch.testing.assert_close(fairness, m["terms/fairness"])


@pytest.mark.parametrize("n_sensors", [4, 6, 8, 9])
def test_the_distance_quartiles_hold_every_sensor_once_nearest_first(n_sensors):
    env = UavBlsEnv(EnvConfig(n_sensors=n_sensors, horizon_slots=3, layout="resample"), batch_size=5, seed=0)
    trajectory = rollout(env, Constant([0.0, 0.0, 1.0]), seed=3)
    sensors = shortfall.per_sensor(env, trajectory)
    for reference in ("start", "centre"):
        distance = sensors[f"distance_{reference}_m"]
        quartile = shortfall.distance_quartiles(distance)
        assert quartile.shape == (5, n_sensors) and set(quartile.unique().tolist()) == {0, 1, 2, 3}
        for row in range(5):
            sizes = torch.bincount(quartile[row], minlength=4)
            assert int(sizes.sum()) == n_sensors and int(sizes.max() - sizes.min()) <= 1  # every sensor once
            for q in range(3):
                assert distance[row][quartile[row] == q].max() <= distance[row][quartile[row] == q + 1].min()
    # resampled maps differ per episode, and the measured positions are each episode's own
    xy = shortfall.sensor_positions_m(env, trajectory)
    assert not torch.allclose(xy[0], xy[1])


def test_the_flight_counts_of_a_known_path():
    # From the start (100, 100) at full speed toward x = 0: 10 slots of 10 m, then 10 slots clipped
    # at the boundary (hovering there), radiating P_min = 0 W.
    env = UavBlsEnv(TINY, batch_size=2, seed=0)
    m = shortfall.measure(env, rollout(env, Constant([-1.0, 0.0, -1.0]), seed=1))
    assert m["flight/distance_km"].tolist() == pytest.approx([0.1, 0.1])
    assert m["flight/mean_speed_m_s"].tolist() == pytest.approx([5.0, 5.0])
    assert m["flight/out_of_area_slots"].tolist() == [10.0, 10.0]
    assert m["flight/hover_slots"].tolist() == [10.0, 10.0]
    assert m["flight/mean_tx_power_W"].tolist() == [0.0, 0.0]
    assert m["flight/farthest_from_start_m"].tolist() == pytest.approx([100.0, 100.0])
    assert m["terms/boundary"].tolist() == pytest.approx([10 * TINY.reward.out_of_area_penalty] * 2)
    assert m["flight/slots_charging"].tolist() == [0.0, 0.0] and m["never_charged"].tolist() == [1.0, 1.0]
    hover = shortfall.measure(env, rollout(env, make_baseline("hover", env), seed=1))
    assert hover["flight/distance_km"].tolist() == [0.0, 0.0] and hover["flight/hover_slots"].tolist() == [20.0, 20.0]


def test_gap_shares_add_up_and_seeds_aggregate():
    ref = {"reward": 10.0, "terms/energy": -5.0, "terms/data": 10.0, "terms/fairness": 5.0, "terms/boundary": 0.0}
    pol = {"reward": 4.0, "terms/energy": -6.0, "terms/data": 7.0, "terms/fairness": 4.0, "terms/boundary": -1.0}
    g = shortfall.gap(ref, pol)
    assert g["reward"] == 6.0 and (g["energy"], g["data"], g["fairness"], g["boundary"]) == (1.0, 3.0, 1.0, 1.0)
    assert sum(g[f"{t}_share"] for t in shortfall.TERMS) == pytest.approx(1.0)
    agg = shortfall.over_seeds([{"x": 1.0}, {"x": 3.0}])
    assert agg["x"] == {"mean": 2.0, "std": pytest.approx(2**0.5), "min": 1.0, "max": 3.0, "runs": 2}
    assert shortfall.over_seeds([{"x": None}, {"x": 3.0}])["x"] == {
        "mean": 3.0,
        "std": 0.0,
        "min": 3.0,
        "max": 3.0,
        "runs": 1,
    }


def composed(overrides: list[str]):
    """The config ``python -m experiments.shortfall <overrides>`` runs (conf/shortfall), for ``main``."""
    return compose_config(CONF_DIR / "shortfall", "shortfall", overrides)


def test_a_runs_folder_without_a_finished_run_is_refused_clearly(tmp_path):
    (tmp_path / "sac_s0-0123abcd").mkdir()  # a run still training: no eval_summary.json
    out = f"out={tmp_path / 'out.json'}"
    with pytest.raises(SystemExit, match="holds no finished run"):
        shortfall.main(composed([f"runs={tmp_path}", out]))
    with pytest.raises(SystemExit, match=r"^shortfall: runs='.*missing' is invalid: .*\(it does not exist\)$"):
        shortfall.main(composed([f"runs={tmp_path / 'missing'}", out]))
    assert not (tmp_path / "out.json").exists()
    assert torch.is_grad_enabled(), "main() switched gradients off for the rest of the process"


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["runs={missing}"], r"runs='.*missing' is invalid: must be a folder of training runs \(it does not exist\)"),
        (["runs={file}"], r"runs='.*file' is invalid: must be a folder of training runs \(it is a file\)"),
        ([], r"runs=None is invalid: must name a folder of training runs \(or set report\)"),
        (["runs={tmp}", "episodes=-2"], r"episodes=-2 is invalid: must be an integer >= 1"),
        (["runs={tmp}", "threads=0"], r"threads=0 is invalid: must be an integer >= 1"),
        (["runs={tmp}", "device=tpu"], r"device='tpu' is invalid"),
        (["report={missing}"], r"report='.*missing' is invalid: must be a result JSON"),
    ],
)
def test_bad_arguments_are_refused_in_one_line_naming_the_field(tmp_path, overrides, message):
    (tmp_path / "file").write_text("")
    paths = {"missing": tmp_path / "missing", "file": tmp_path / "file", "tmp": tmp_path}
    with pytest.raises(SystemExit, match=f"^shortfall: {message}"):
        shortfall.main(composed([o.format(**paths) for o in overrides]))


def test_the_cli_refuses_a_missing_runs_folder_without_a_traceback(tmp_path):
    done = run_cli("experiments.shortfall", [f"runs={tmp_path / 'missing'}", f"hydra.run.dir={tmp_path}"], cwd=REPO)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr[-2000:]
    assert done.stderr.strip().splitlines()[-1].startswith(f"shortfall: runs='{tmp_path / 'missing'}' is invalid")


@pytest.mark.slow
def test_the_cli_on_a_tiny_trained_run_matches_uavbls_evaluate(tiny_runs, tmp_path):
    runs = tmp_path / "runs"
    run_dir = tiny_runs.copy("sac", runs / "sac_s0-0123abcd")
    (runs / "ppo_s0-89abcdef").mkdir()  # unfinished: skipped
    out = tmp_path / "shortfall.json"
    small_planner = ["horizon=3", "samples=4", "iterations=1", "elites=2"]
    args = [f"runs={runs}", f"out={out}", "episodes=2", "seed=5", "store=null"]
    args += [f"+planner.{setting}" for setting in small_planner]
    done = run_cli("experiments.shortfall", [*args, f"hydra.run.dir={tmp_path}"], cwd=REPO)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    assert set(result["policies"]) == {"sac_s0", "mpc", "tour", "greedy_full"}
    assert result["variants"]["sac"]["runs"] == ["sac_s0"]
    assert result["planner_overrides"] == {"horizon": 3, "samples": 4, "iterations": 1, "elites": 2}
    assert result["command"] == " ".join(["python -m experiments.shortfall", *args])  # as typed, Hydra's own aside
    assert result["policies"]["mpc"]["gap_to_planner"]["reward"] == 0.0
    learner = result["policies"]["sac_s0"]
    assert abs(learner["metrics"]["terms/residual"]) < 1e-3
    # the same episodes through uavbls.evaluate give the same per-episode rewards
    evaluated = run_cli(
        "uavbls.evaluate", [f"run_dir={run_dir}", "episodes=2", "seed=5", "checkpoint=latest", "device=cpu"], cwd=REPO
    )
    assert evaluated.returncode == 0, evaluated.stderr[-2000:]
    summary = json.loads((run_dir / "evaluation" / "eval_summary.json").read_text())
    assert learner["episode_reward"] == pytest.approx(summary["per_episode"]["episode_reward"], abs=1e-3)
    assert shortfall.tables(result).count("\n| ") >= 12  # the doc's tables render from it


def test_the_data_gap_is_placed_on_the_sensors_a_policy_starves():
    env = UavBlsEnv(TINY, batch_size=3, seed=0)
    tour, _ = shortfall.score(env, make_baseline("tour", env), seed=SEED)
    _, tour_raw = shortfall.score(env, make_baseline("tour", env), seed=SEED)
    _, still = shortfall.score(env, Constant([0.0, 0.0, -1.0]), seed=SEED)  # hovers at the start, radiating nothing
    a = shortfall.against_planner(still, tour_raw)
    assert a["same_generated_bits"], "the arrivals do not depend on the actions: both meet the same episodes"
    assert a["share_at_served_sensors"] is None and a["share_at_starved_sensors"] == 0.0  # it starves every sensor
    assert a["data_gap_at_starved_sensors"] == pytest.approx(1.0)
    expected = tour_raw["collected_bits"].sum() / tour_raw["generated_bits"].sum()
    assert a["planner_share_at_starved_sensors"] == pytest.approx(float(expected))
    assert tour["metrics"]["collected_share"] > 0


@pytest.mark.parametrize("name", ["shortfall_paper.json", "shortfall_rich.json"])
def test_the_docs_tables_are_the_committed_result_rendered(name):
    """docs/algorithms.md's "Why the learners fall short of the planner" holds the committed JSONs' tables."""
    result = json.loads((REPO / "experiments" / "results" / name).read_text())
    text = (REPO / "docs" / "algorithms.md").read_text()
    section = text.split("### Why the learners fall short of the planner", 1)[1].split("\n### ", 1)[0]
    assert shortfall.tables(result) in section, (
        f"run python -m experiments.shortfall report=experiments/results/{name} and paste its tables"
    )
    assert "python -m experiments.shortfall runs=" in section and f"experiments/results/{name}" in section
    assert f"report=experiments/results/{name}" in section and not any(f"--{a}" in section for a in ("runs", "report"))
    assert result["episodes"] == shortfall.EPISODES and result["eval_seed"] == shortfall.EVAL_SEED
    assert all(abs(p["metrics"]["terms/residual"]) < 1e-3 for p in result["policies"].values())
