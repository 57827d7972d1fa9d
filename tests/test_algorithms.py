"""Every registered algorithm learns from a collected batch; SAC-PP's parts are wired as the paper says."""

from __future__ import annotations

import pytest
import torch
from conftest import tiny_overrides
from tensordict import TensorDict
from torchrl.data.replay_buffers.samplers import PrioritizedSampler, RandomSampler

from uavbls.algos import ALGORITHMS
from uavbls.algos.base import TRANSITION_KEYS
from uavbls.config.schema import to_config
from uavbls.config.validation import ConfigError
from uavbls.envs import unwrap
from uavbls.models.performer import MultiHeadAttention
from uavbls.training.builders import make_agent, make_collector, make_env, resolve_choices


def build(compose_config, algo: str, *extra: str):
    config = to_config(compose_config([*tiny_overrides(algo), *extra]))
    choices = resolve_choices(config)
    device = torch.device("cpu")
    env = make_env(config, choices, batch_size=config.train.n_envs, device=device, seed=config.seed)
    agent = make_agent(config, choices, env, device)
    return config, choices, env, agent


def collect(config, env, agent, batches: int):
    collector = make_collector(config, env, agent, torch.device("cpu"))
    out = []
    for i, batch in enumerate(collector):
        out.append((batch, agent.learn(batch)))
        if i + 1 >= batches:
            break
    collector.shutdown()
    return out


@pytest.mark.parametrize(
    ("algo", "actor"), [(algo, actor) for algo in sorted(ALGORITHMS) for actor in ("mlp", "performer")]
)
def test_algorithm_learns_with_finite_losses_and_changes_its_policy(compose_config, algo, actor):
    fleet = getattr(ALGORITHMS[algo], "multi_agent", False)
    # a fleet of two; its Performer reads the sensors and the other UAV as tokens
    extra = ["env.n_uavs=2", *(["model.tokens=sensors"] if actor == "performer" else [])] if fleet else []
    config, _, env, agent = build(compose_config, algo, f"model.actor={actor}", *extra)
    before = [p.detach().clone() for p in agent.actor.parameters()]
    results = collect(config, env, agent, batches=4)
    metrics = {k: v for _, m in results for k, v in m.items()}
    losses = {k: v for k, v in metrics.items() if k.startswith("loss_")}
    assert losses, f"{algo} reported no loss after {agent.frames} frames"
    assert all(torch.isfinite(v).all() for v in losses.values()), losses
    assert agent.updates > 0
    changed = any(not torch.equal(a, b.detach()) for a, b in zip(before, agent.actor.parameters()))
    assert changed, "the actor's parameters did not move"


def test_ppo_learn_is_epochs_of_its_public_gradient_step(compose_config):
    """PPO's update seam: ``learn`` on a rollout makes epochs × minibatches ``gradient_step`` calls."""
    config, _, env, agent = build(compose_config, "ppo")
    calls = []
    step = agent.gradient_step
    agent.gradient_step = lambda minibatch: calls.append(minibatch.numel()) or step(minibatch)
    (batch, losses), *_ = collect(config, env, agent, batches=1)
    algo = config.algo
    per_epoch = -(-algo.frames_per_batch // algo.minibatch_size)
    assert len(calls) == algo.epochs * per_epoch == agent.updates
    assert sum(calls) == algo.epochs * batch.numel()
    assert {"loss_objective", "loss_critic"} <= set(losses)


def test_sac_pp_uses_prioritized_replay_with_importance_weights(compose_config):
    config, choices, env, agent = build(compose_config, "sac_pp")
    assert agent.uses_replay
    assert choices.replay == "prioritized" and isinstance(agent.buffer.sampler, PrioritizedSampler)
    collect(config, env, agent, batches=4)
    sample = agent.buffer.sample()
    assert "priority_weight" in sample.keys()
    weights = sample["priority_weight"]
    assert (weights > 0).all() and (weights <= 1 + 1e-6).all() and weights.std() > 0, (
        "priorities were never written back"
    )
    metrics = collect(config, env, agent, batches=1)[-1][1]
    assert metrics["per_mean_priority"] > 0 and torch.isfinite(metrics["per_mean_priority"])
    # β is annealed from beta_init towards beta_final as frames accumulate.
    assert config.replay.beta_init < agent.buffer.sampler.beta <= config.replay.beta_final


def test_sac_uses_uniform_replay(compose_config):
    _, _, _, agent = build(compose_config, "sac")
    assert isinstance(agent.buffer.sampler, RandomSampler)


def test_feature_redraw_keeps_collector_policy_and_loss_parameters_identical(compose_config):
    config, _, env, agent = build(compose_config, "sac_pp", "model.redraw_every=1")
    attention = next(m for m in agent.actor.modules() if isinstance(m, MultiHeadAttention))
    projection_before = attention.projection.clone()
    collect(config, env, agent, batches=4)
    assert not torch.equal(projection_before, attention.projection), "features were never redrawn"
    # The loss module's functional copy of the actor holds the very same buffer storage.
    loss_buffers = [
        b for k, b in agent.loss_module.actor_network_params.flatten_keys().items() if k.endswith("projection")
    ]
    assert loss_buffers and any(b.data_ptr() == attention.projection.data_ptr() for b in loss_buffers)
    assert agent.collector_policy is agent.actor
    # The policy the collector runs gives the same action as the actor the loss trains.
    td = env.reset()
    from tensordict.nn import set_interaction_type
    from torchrl.envs.utils import ExplorationType

    with torch.no_grad(), set_interaction_type(ExplorationType.DETERMINISTIC):
        a = agent.collector_policy(td.clone())["action"]
        with agent.loss_module.actor_network_params.to_module(agent.loss_module.actor_network):
            b = agent.loss_module.actor_network(td.clone())["action"]
    torch.testing.assert_close(a, b)


def test_temporal_performer_sees_the_last_k_observations(compose_config):
    _, _, env, _ = build(compose_config, "sac_pp", "model.history=3")
    td = env.reset()
    assert td["observation"].shape[-1] == 3 * unwrap(env).layout.size


def test_sensor_tokens_make_the_actor_independent_of_the_number_of_sensors(compose_config):
    _, _, _, small = build(compose_config, "sac_pp", "model.tokens=sensors", "model.actor_hidden=[32]")
    sizes = {name: p.shape for name, p in small.actor.named_parameters() if "encoder" in name}
    _, _, _, large = build(
        compose_config, "sac_pp", "model.tokens=sensors", "env.n_sensors=9", "model.actor_hidden=[32]"
    )
    assert sizes == {name: p.shape for name, p in large.actor.named_parameters() if "encoder" in name}


def test_state_dict_round_trip_restores_policy_and_counters(compose_config):
    config, _, env, agent = build(compose_config, "sac_pp")
    collect(config, env, agent, batches=3)
    state = agent.state_dict()
    _, _, _, fresh = build(compose_config, "sac_pp")
    fresh.load_state_dict(state)
    assert (fresh.frames, fresh.updates) == (agent.frames, agent.updates)
    for a, b in zip(agent.actor.parameters(), fresh.actor.parameters()):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize(
    ("extra", "frames"), [(("model.actor=mlp",), 1), (("model.tokens=sensors",), 1), (("model.history=4",), 4)]
)
def test_memory_per_stored_transition_fits_a_million_transitions_in_a_few_gb(compose_config, extra, frames):
    config, _, env, agent = build(compose_config, "sac_pp", "env.n_sensors=20", *extra)
    collect(config, env, agent, batches=1)
    storage = agent.buffer.storage
    stored = storage.get(torch.arange(len(agent.buffer)))
    bytes_per_transition = sum(t.element_size() * t[0].numel() for t in stored.values(True, True))
    obs = unwrap(env).layout.size
    # float32 obs, next obs, action, reward; two bool flags; the int64 index TorchRL stores; and
    # with n-step returns (the parallel regime's default) the int64 steps to the bootstrap
    n_step_bytes = 8 if config.algo.n_step > 1 else 0
    assert bytes_per_transition == 4 * (2 * frames * obs + 3 + 1) + 2 + 8 + n_step_bytes
    assert bytes_per_transition * 1e6 < 4e9  # rich observation, K = 4 frames: 3.3 GB


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["sac_pp", "td3", "ppo"])
def test_compiled_update_matches_eager(compose_config, algo):
    """compile.enabled=true changes speed, not the math: updates from identical states give the
    same parameters (compile.fallback_random, on by default, makes both draw the same noise)."""
    agents = []
    for extra in ([], ["compile.enabled=true"]):
        torch.manual_seed(0)
        config, _, env, agent = build(compose_config, algo, *extra)
        agents.append(agent)
    eager, compiled = agents
    initial = [p.detach().clone() for p in eager.actor.parameters()]
    collector = make_collector(config, env, eager, torch.device("cpu"))
    batch = next(iter(collector))
    collector.shutdown()
    if eager.uses_replay:
        eager.buffer.extend(batch.select(*TRANSITION_KEYS).reshape(-1))
        batch = eager.buffer.sample()  # SAC-PP's carries the importance weights
    for agent in agents:
        torch.manual_seed(1)
        if agent.uses_replay:
            # TD3 steps its actor every second update; a second update of the others recompiles
            # (tensordict's memo guard) for ≈ 25 s and tests nothing more
            for _ in range(2 if algo == "td3" else 1):
                agent.update(batch.clone())
                agent.after_update()
        else:
            agent.learn(batch.clone())
    for a, b in zip(eager.actor.parameters(), compiled.actor.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    assert any(not torch.equal(a, b) for a, b in zip(initial, eager.actor.parameters())), (
        "the update did not move the actor"
    )


def test_compile_settings_reach_torch(compose_config):
    """The compile group's settings are what inductor reads when the loss first compiles."""
    import torch._inductor.config as inductor_config

    # patch() restores both on exit (pytest's monkeypatch would delete them from torch's config).
    with inductor_config.patch(
        {"fallback_random": inductor_config.fallback_random, "cpp.simdlen": inductor_config.cpp.simdlen}
    ):
        build(compose_config, "sac", "compile.enabled=true", "compile.fallback_random=false", "compile.cpu_simdlen=256")
        assert inductor_config.fallback_random is False
        assert inductor_config.cpp.simdlen == 256
        build(compose_config, "sac", "compile.enabled=true")
        assert inductor_config.fallback_random is True
        assert inductor_config.cpp.simdlen == 1


def test_compile_without_a_cpp_compiler_fails_with_a_clear_error(compose_config, monkeypatch):
    monkeypatch.setenv("CXX", "/nonexistent/c++")
    with pytest.raises(ConfigError, match="needs a C\\+\\+ compiler"):
        build(compose_config, "sac", "compile.enabled=true")


def synthetic_batch(agent, steps: int, start: int, episode_end: int | None) -> TensorDict:
    """A (2, steps) batch whose reward at slot t is t, ending an episode after slot ``episode_end``."""
    t = torch.arange(start, start + steps, dtype=torch.float32).expand(2, steps).unsqueeze(-1)
    done = torch.zeros(2, steps, 1, dtype=torch.bool)
    if episode_end is not None:
        done[:, episode_end - start] = True
    width = agent.layout.size
    obs = t.expand(2, steps, width).clone() / 100
    return TensorDict(
        {
            "observation": obs,
            "action": torch.zeros(2, steps, 3),
            "next": {
                "observation": obs + 0.01,
                "reward": t.clone(),
                "done": done,
                "terminated": torch.zeros_like(done),
                "truncated": done.clone(),
            },
        },
        batch_size=[2, steps],
    )


@pytest.mark.parametrize("algo", ["sac", "td3", "tqc"])
def test_n_step_returns_sum_discounted_rewards_within_the_episode(compose_config, algo):
    gamma, n = 0.5, 3
    _, _, _, agent = build(
        compose_config, algo, f"algo.n_step={n}", f"algo.gamma={gamma}", "algo.init_random_frames=1000000"
    )
    agent.learn(synthetic_batch(agent, 6, 0, None))
    agent.learn(synthetic_batch(agent, 6, 6, episode_end=9))  # slots 10, 11 belong to the next episode
    assert agent.stored == agent.frames - 2 * n  # each env holds its last n steps back
    stored = agent.buffer.storage.get(torch.arange(agent.stored))
    env0 = torch.cat([torch.arange(0, 3), torch.arange(6, 12)])  # each extend writes env 0's steps, then env 1's
    rewards = stored["next", "reward"][env0].flatten().tolist()
    steps = stored["steps_to_next_obs"][env0].flatten().tolist()
    # by hand: R_t = Σ_k γ^k r_{t+k} over at most n slots, never past slot 9; slot 9 is still held
    expected = [t + gamma * (t + 1) + gamma**2 * (t + 2) for t in range(8)] + [8 + gamma * 9]
    assert rewards == pytest.approx(expected) and steps == [3] * 8 + [2]


def test_n_step_held_steps_survive_a_checkpoint(compose_config):
    _, _, _, agent = build(compose_config, "sac", "algo.n_step=3", "algo.init_random_frames=1000000")
    agent.learn(synthetic_batch(agent, 6, 0, None))
    _, _, _, resumed = build(compose_config, "sac", "algo.n_step=3", "algo.init_random_frames=1000000")
    resumed.load_state_dict(agent.state_dict())
    for copy in (agent, resumed):
        copy_batch = synthetic_batch(copy, 6, 6, episode_end=9)
        copy.learn(copy_batch)
    resumed_rewards = resumed.buffer.storage.get(torch.arange(resumed.buffer.__len__()))["next", "reward"]
    original_rewards = agent.buffer.storage.get(torch.arange(agent.stored))["next", "reward"][-len(resumed_rewards) :]
    torch.testing.assert_close(resumed_rewards, original_rewards)
    assert resumed.stored == agent.stored


@pytest.mark.parametrize("prioritized", [False, True])
def test_fused_tqc_critic_loss_equals_torchrl_tqc_loss(compose_config, monkeypatch, prioritized):
    """The chunked quantile Huber loss against TorchRL's own ``TQCLoss.qvalue_v2_loss`` on the same
    module, parameters, batch and random draws: the same loss, TD errors and critic gradients."""
    from torchrl.objectives import TQCLoss

    from uavbls.algos import tqc
    from uavbls.algos.tqc import FusedTQCLoss

    replay = "replay=prioritized" if prioritized else "replay=uniform"
    config, _, env, agent = build(compose_config, "tqc", replay, "algo.init_random_frames=1000000")
    collect(config, env, agent, batches=3)
    loss = agent.loss_module
    assert isinstance(loss, FusedTQCLoss)
    algo = config.algo
    per_sample = algo.num_qvalue_nets**2 * algo.n_quantiles * (algo.n_quantiles - algo.top_quantiles_to_drop_per_net)
    monkeypatch.setattr(tqc, "CHUNK_ELEMENTS", 3 * per_sample)  # 3 samples per chunk: batch 32 ends in a short one
    sample = agent.buffer.sample().apply(lambda x: x.double() if x.is_floating_point() else x)
    loss.double()
    results = []
    for implementation in (TQCLoss.qvalue_v2_loss, FusedTQCLoss.qvalue_v2_loss):
        loss.zero_grad()
        torch.manual_seed(0)  # the same next actions for the target
        value, info = implementation(loss, sample.clone())
        value.backward()
        grads = [p.grad.clone() for p in loss.qvalue_network_params.values(True, True) if p.grad is not None]
        results.append((value.detach(), info["td_error"].detach(), grads))
    (reference, td_reference, grads_reference), (fused, td_fused, grads_fused) = results
    assert grads_reference and len(grads_reference) == len(grads_fused)
    torch.testing.assert_close(fused, reference, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(td_fused, td_reference, rtol=1e-12, atol=1e-12)
    for a, b in zip(grads_fused, grads_reference):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


# The checkpoint format of each algorithm's state, as checkpoints written before the one
# algorithm contract hold it: a checkpoint of any earlier run still loads.
STATE_KEYS = {
    "sac": {"loss_module", "optimizer_actor", "optimizer_critic", "optimizer_alpha", "counters", "n_step_held"},
    "td3": {"loss_module", "optimizer_actor", "optimizer_critic", "counters", "n_step_held"},
    "ppo": {"loss_module", "optimizer", "counters"},
}
STATE_KEYS["sac_pp"] = STATE_KEYS["tqc"] = STATE_KEYS["sac"]
STATE_KEYS["mappo"] = STATE_KEYS["ippo"] = STATE_KEYS["ppo"]  # the fleet's PPOs hold PPO's state
STATE_KEYS["masac"] = STATE_KEYS["isac"] = STATE_KEYS["sac"]


@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_the_checkpointed_state_keeps_its_format(compose_config, algo):
    *_, agent = build(compose_config, algo)
    state = agent.state_dict()
    assert set(state) == STATE_KEYS[algo]
    agent.load_state_dict(state)
