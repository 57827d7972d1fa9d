"""Policies independent of the sensor layout and of the number of sensors (docs/generalisation.md)."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import REPO, run_cli, tiny_overrides
from omegaconf import OmegaConf
from tensordict import TensorDict

from uavbls.algos import ALGORITHMS, FLEET_ALGORITHMS
from uavbls.config.schema import to_config
from uavbls.training.builders import make_agent, make_collector, make_env, resolve_choices

TOKENS = ["model.actor=performer", "model.tokens=sensors", "model.critic=set"]


def build(compose_config, algo: str, n_sensors: int, *extra: str):
    config = to_config(compose_config([*tiny_overrides(algo), *TOKENS, f"env.n_sensors={n_sensors}", *extra]))
    choices = resolve_choices(config)
    env = make_env(config, choices, batch_size=config.train.n_envs, device=torch.device("cpu"), seed=config.seed)
    return config, env, make_agent(config, choices, env, torch.device("cpu"))


# Token mode (a Performer over sensor tokens, a set critic) is the single-UAV learners': the fleet
# learners' shared MLP reads a UAV's flat observation.
TOKEN_LEARNERS = sorted(set(ALGORITHMS) - set(FLEET_ALGORITHMS))


def critics(agent) -> list[torch.nn.Module]:
    loss = agent.loss_module
    network = getattr(loss, "qvalue_network", None) or getattr(loss, "critic_network", None)
    return [network]


@pytest.mark.parametrize("algo", TOKEN_LEARNERS)
@pytest.mark.parametrize("n_sensors", [3, 7])
def test_every_algorithm_trains_in_token_mode_with_gradients_reaching_every_network(compose_config, algo, n_sensors):
    config, env, agent = build(compose_config, algo, n_sensors, "env.layout=resample")
    before = {name: p.detach().clone() for name, p in agent.loss_module.named_parameters()}
    collector = make_collector(config, env, agent, torch.device("cpu"))
    losses = {}
    for i, batch in enumerate(collector):
        losses.update(agent.learn(batch))
        if i >= 3:
            break
    collector.shutdown()
    assert losses and all(torch.isfinite(v).all() for k, v in losses.items() if k.startswith("loss_"))
    moved = {name.split(".")[0] for name, p in agent.loss_module.named_parameters() if not torch.equal(p, before[name])}
    critic_params = [n for n in before if "phi" in n or "rho" in n]
    assert critic_params, "the set critic is not in the loss module"
    assert any(not torch.equal(dict(agent.loss_module.named_parameters())[n], before[n]) for n in critic_params)
    assert moved, "no parameter moved"


@pytest.mark.parametrize("layer_norm", [False, True])
def test_the_set_critics_split_first_layer_is_one_linear_layer_over_token_and_action(layer_norm):
    from uavbls.models.networks import TokenEmbedding

    torch.manual_seed(0)
    phi = TokenEmbedding(token_dim=5, action_dim=3, width=16, activation="relu", layer_norm=layer_norm).double()
    tokens, action = torch.randn(4, 9, 5, dtype=torch.float64), torch.randn(4, 3, dtype=torch.float64)
    # The textbook form: one Linear over the concatenation [token, action] of every token.
    joint = torch.nn.Linear(8, 16).double()
    with torch.no_grad():
        joint.weight.copy_(torch.cat([phi.token_in.weight, phi.action_in.weight], dim=1))
        joint.bias.copy_(phi.token_in.bias)
    hidden = joint(torch.cat([tokens, action.unsqueeze(1).expand(4, 9, 3)], dim=-1))
    if layer_norm:
        hidden = torch.nn.functional.layer_norm(hidden, (16,), phi.norm.weight, phi.norm.bias)
    expected = phi.out(torch.relu(hidden))
    torch.testing.assert_close(phi(tokens, action), expected, rtol=1e-12, atol=1e-12)


def test_the_set_critic_has_its_own_per_token_width(compose_config):
    _, env, agent = build(compose_config, "sac", 5, "model.set_width=12", "model.critic_hidden=[24,24]")
    critic = agent.loss_module.qvalue_network.module
    action_dim = env.action_spec.shape[-1]
    assert critic.phi.out.weight.shape == (12, 12) and critic.phi.action_in.weight.shape == (12, action_dim)
    rho_first = critic.rho[0]
    assert rho_first.weight.shape == (24, 2 * 12 + 3 + action_dim)  # mean, max, rich globals, action


def test_every_parameter_shape_is_the_same_at_any_number_of_sensors(compose_config):
    for algo in TOKEN_LEARNERS:
        _, _, small = build(compose_config, algo, 3)
        _, _, large = build(compose_config, algo, 11)
        shapes = {n: p.shape for n, p in small.loss_module.named_parameters()}
        assert shapes == {n: p.shape for n, p in large.loss_module.named_parameters()}, algo
        large.load_state_dict(small.state_dict())  # a checkpoint of one N loads at another


def permuted(observation: torch.Tensor, layout, order: torch.Tensor) -> torch.Tensor:
    """The same observation with the sensors listed in ``order`` (every per-sensor field moved)."""
    out = observation.clone()
    sensors = observation[..., layout.sensors].unflatten(-1, (layout.n_sensors, 2))
    out[..., layout.sensors] = sensors[..., order, :].flatten(-2)
    for field in ("flags", "queues", "energy_shares") if layout.rich else ("flags",):
        out[..., getattr(layout, field)] = observation[..., getattr(layout, field)][..., order]
    return out


@pytest.mark.parametrize("observation", ["paper", "rich"])
def test_permuting_the_sensors_changes_neither_the_action_nor_the_value(compose_config, observation):
    _, env, agent = build(compose_config, "sac", 6, f"env.observation={observation}")
    layout = env.layout
    torch.manual_seed(0)
    obs = torch.rand(5, layout.size)
    order = torch.randperm(6)
    assert not torch.equal(order, torch.arange(6))
    action = torch.rand(5, 3) * 2 - 1
    with torch.no_grad():
        trunk = agent.actor.module[0].module  # observation → (loc, scale)
        loc, perm_loc = trunk(obs)[0], trunk(permuted(obs, layout, order))[0]
        (critic,) = critics(agent)
        q = critic(TensorDict({"observation": obs, "action": action}, [5]))["state_action_value"]
        q_perm = critic(TensorDict({"observation": permuted(obs, layout, order), "action": action}, [5]))
    torch.testing.assert_close(perm_loc, loc, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(q_perm["state_action_value"], q, rtol=1e-5, atol=1e-5)
    # and the networks do read the sensors: moving one changes the value
    moved = obs.clone()
    moved[..., layout.sensors.start] = 1 - moved[..., layout.sensors.start]
    with torch.no_grad():
        q_moved = critic(TensorDict({"observation": moved, "action": action}, [5]))["state_action_value"]
    assert not torch.allclose(q_moved, q)


def train_tiny(tmp_path, name: str, *extra: str):
    run_dir = tmp_path / name
    result = run_cli("uavbls.train", [*tiny_overrides("sac"), *extra, f"hydra.run.dir={run_dir}"], cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    return run_dir


@pytest.mark.slow
def test_a_token_policy_evaluates_at_another_number_of_sensors_and_a_flat_one_is_refused(tiny_runs, tmp_path):
    tokens = train_tiny(tmp_path, "tokens", *TOKENS)
    result = run_cli(
        "uavbls.evaluate",
        [f"run_dir={tokens}", "episodes=2", "env.n_sensors=7", "env.layout=resample", "env.area.size_x_m=500"],
        cwd=REPO,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    out = tokens / "evaluation_area.size_x_m=500,layout=resample,n_sensors=7"
    summary = json.loads((out / "eval_summary.json").read_text())
    assert summary["env_overrides"] == {"env.n_sensors": 7, "env.layout": "resample", "env.area.size_x_m": 500.0}
    assert len(summary["trajectory"]["sensor_position_m"]) == 7  # it ran on 7 sensors
    assert set(summary["reference_policies"]) == {"random", "greedy_full", "tour"}

    flat = tiny_runs.copy("sac", tmp_path / "flat")  # its actor resolves to mlp
    assert OmegaConf.load(flat / "config.yaml").model.actor == "mlp"
    refused = run_cli("uavbls.evaluate", [f"run_dir={flat}", "episodes=2", "env.n_sensors=7"], cwd=REPO)
    assert refused.returncode == 2
    message = refused.stderr.strip().splitlines()[-1]
    assert message.startswith("Cannot evaluate:") and "env.n_sensors=7" in message and "model.actor=mlp" in message
    assert "Traceback" not in refused.stderr
    assert not list(flat.glob("evaluation_*"))


def test_evaluation_layouts_are_never_training_layouts_and_repeat_for_one_seed(compose_config):
    """On env.layout=resample every episode draws its map from the env's seeded stream; training
    seeds the stream with seed, evaluation with seed + eval.seed_offset (uavbls.train)."""
    from uavbls.envs import unwrap

    config, env, _ = build(compose_config, "sac", 5, "env.layout=resample")
    base = unwrap(env)

    def layouts(seed: int, episodes: int = 6) -> list[torch.Tensor]:
        env.set_seed(seed)
        maps = []
        for _ in range(episodes):
            env.reset()
            maps += list(base.sensor_xy_m.clone())  # one map per batch row
        return maps

    training = layouts(config.seed)
    evaluation = layouts(config.seed + config.eval.seed_offset)
    assert len({tuple(m.flatten().tolist()) for m in training}) == len(training)  # a fresh map each time
    assert not any(torch.equal(a, b) for a in training for b in evaluation)
    assert all(torch.equal(a, b) for a, b in zip(evaluation, layouts(config.seed + config.eval.seed_offset)))


@pytest.mark.slow
def test_the_transfer_study_stops_at_the_plateau_or_trains_every_run_to_its_frames(tmp_path):
    from types import SimpleNamespace

    from experiments.transfer_study import plan_study

    def plan(plateau: bool) -> dict:
        args = SimpleNamespace(
            algo="sac_pp", train_n=[20], seeds=[0], frames=9_000, eval_every=300, episodes=2, plateau=plateau,
            store=tmp_path / "store", work_dir=tmp_path / "work", allow_dirty=True, store_only=False, quick=False,
        )  # fmt: skip
        return plan_study(args, ["algo=sac_pp"], [], [])["runs"]

    for runs, stops in ((plan(True), True), (plan(False), False)):
        for run in runs.values():
            assert ("train.plateau_window=5" in run["overrides"]) is stops
            assert "train.total_frames=9000" in run["overrides"]
    from pathlib import Path

    from experiments.transfer_study import budget_rule_paths

    def paths(plateau: bool):
        args = SimpleNamespace(algo="sac_pp", plateau=plateau, store=None, out=Path("r/t.json"), work_dir=Path("w/t"))
        return budget_rule_paths(args)

    (store, out, work), (equal_store, equal_out, equal_work) = paths(True), paths(False)
    assert (store.name, out, work) == ("transfer_study-sac_pp", Path("r/t.json"), Path("w/t"))
    assert (equal_store.name, equal_out, equal_work) == (
        "transfer_study-sac_pp-equal",
        Path("r/t-equal.json"),
        Path("w/t-equal"),
    )


def test_the_transfer_study_trains_through_the_store_evaluates_and_reports(tmp_path):
    out, store = tmp_path / "transfer.json", tmp_path / "store"
    # one lane: joblib runs the jobs in the dispatching process (test_launch covers its lanes)
    args = ["quick=true", "jobs=1", f"work_dir={tmp_path / 'work'}", f"store={store}", f"out={out}"]
    result = run_cli("experiments.transfer_study", args, cwd=REPO, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    results = json.loads(out.read_text())
    rows, runs = results["rows"], results["runs"]
    assert set(runs) == {"tokens_n4_s0", "tokens_n6_s0", "flat_fixed_s0"}
    assert all(run["updates"] > 0 and run["stopped"] in ("plateau", "total_frames") for run in runs.values())
    assert "| tokens_n6_s0 |" in result.stdout  # the training-run table
    # The token runs train on the study's token batches, the flat run on its regime's.
    token = json.loads((store / "tokens_n4_s0.json").read_text())
    flat = json.loads((store / "flat_fixed_s0.json").read_text())
    assert (token["config"]["algo"]["batch_size"], flat["config"]["algo"]["batch_size"]) == (16, 32)
    assert token["variant"] == "sac_pp_tokens" and flat["variant"] == "sac_pp"
    assert "model.critic=set" in token["overrides"] and not any("wall" in o for o in token["overrides"])
    token_rows = [r for r in rows if r["trained"] == "tokens_n4"]
    assert {(r["eval_n"], r["area_m"]) for r in token_rows} == {(4, 400.0), (4, 500.0), (6, 400.0), (6, 500.0)}
    assert all(len(r["per_episode"]) == 2 and {"tour", "greedy_full", "random"} <= set(r) for r in rows)
    assert all(0 <= r["collected_share"] <= 1 for r in rows)
    assert [r["trained_at_this_n"] is not None for r in token_rows if r["area_m"] == 400.0] == [True, True]
    flat_rows = [r for r in rows if r["trained"] == "flat_fixed"]
    assert len(flat_rows) == 1 and "on_its_training_layout" in flat_rows[0]
    assert out.with_suffix(".png").exists() and "| tokens_n4 | 6 | 500 |" in result.stdout
    evaluations = sorted(p.name for p in (store / "evaluations").glob("*.json"))
    # the source at 2 N × 2 areas (its own N at 400 m is also its "trained at this N"), N=6 at its own N, the flat policy twice
    assert len(evaluations) == 7 and "flat_fixed_s0__own.json" in evaluations
    # Scored at the checkpoint the plan names, as the run's own held-out score is (not the best one).
    plan = json.loads((tmp_path / "work" / "plan.json").read_text())
    assert plan["eval"]["checkpoint"] == "latest"
    for name in evaluations:
        assert json.loads((store / "evaluations" / name).read_text())["checkpoint"] == "latest", name

    # Started again, every run and every evaluation comes from the store: the work folder can go.
    import shutil

    shutil.rmtree(tmp_path / "work" / "runs")
    again = run_cli("experiments.transfer_study", args, cwd=REPO, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert json.loads(out.read_text())["rows"] == rows

    # Part-way, from the store alone: a run it lacks is named and its cells left out, nothing trains.
    (store / "tokens_n6_s0.json").unlink()
    part = run_cli("experiments.transfer_study", [*args, "store_only=true"], cwd=REPO, timeout=300)
    assert part.returncode == 0, part.stderr[-3000:]
    partial = json.loads(out.read_text())
    assert partial["pending"] == ["tokens_n6_s0"] and "not in the store yet: tokens_n6_s0" in part.stdout
    assert set(partial["runs"]) == {"tokens_n4_s0", "flat_fixed_s0"}
    without_n6 = [{k: v for k, v in r.items() if not (k == "trained_at_this_n" and r["eval_n"] == 6)} for r in rows]
    assert partial["rows"] == without_n6 and partial["rows"] != rows
    assert not (tmp_path / "work" / "runs").exists() and not (store / "tokens_n6_s0.json").exists()


@pytest.mark.slow
def test_the_committed_transfer_results_are_rendered_from_the_store(tmp_path):
    """experiments/results/transfer_study.json and the plateau tables of docs/generalisation.md are
    what ``--store-only`` renders from the committed records; nothing trains or evaluates here."""
    import re

    out, work = tmp_path / "transfer.json", tmp_path / "work"
    result = run_cli("experiments.transfer_study", ["store_only=true", f"work_dir={work}", f"out={out}"], cwd=REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    rendered, committed = (
        json.loads(out.read_text()),
        json.loads((REPO / "experiments/results/transfer_study.json").read_text()),
    )
    assert {k: v for k, v in rendered.items() if k != "command"} == {
        k: v for k, v in committed.items() if k != "command"
    }
    assert not (work / "runs").exists()
    # Two code paths, one policy: a token run scored at its own N and area by the transfer
    # evaluation is the held-out score its study job recorded (same checkpoint, episodes and seed).
    at_own_n = [(r["eval_n"], r["seed"], r["trained_at_this_n"]) for r in committed["rows"] if "trained_at_this_n" in r]
    assert at_own_n
    for n, seed, score in at_own_n:
        assert score == pytest.approx(committed["runs"][f"tokens_n{n}_s{seed}"]["eval_reward"], abs=1e-9)
    # Every signed number of the page's plateau section is one a report prints: this study's, or
    # the earlier 600-s study's that it is compared with (its JSON redrawn in a scratch folder).
    earlier = tmp_path / "600s.json"
    earlier.write_text((REPO / "experiments/results/transfer_study_600s.json").read_text())
    earlier_report = run_cli("experiments.transfer_study", ["report=true", f"out={earlier}"], cwd=REPO)
    assert earlier_report.returncode == 0, earlier_report.stderr[-3000:]
    page = (REPO / "docs/generalisation.md").read_text()
    section = page[page.index("### At the plateau") : page.index("### The earlier 600-s study")]
    signed = re.compile(r"[+−-]\d+\.\d")
    printed = {s.replace("-", "−") for s in signed.findall(result.stdout + earlier_report.stdout)}
    quoted = {s.replace("-", "−") for s in signed.findall(section)}
    assert len(quoted) > 40 and quoted <= printed, sorted(quoted - printed)
