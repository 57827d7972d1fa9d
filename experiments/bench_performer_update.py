"""Where SAC-PP's update spends its time against SAC's, at the default (parallel-regime) batch.

``python -m experiments.bench_performer_update [--rounds 6] [--per-round 3] [--out experiments/results/bench_performer_update.json]``

Builds SAC and SAC-PP as ``regime=parallel`` trains them (batch 1024, 8 updates per 1024 frames,
LayerNorm critics; SAC-PP: the temporal Performer actor over K = 4 observations and prioritized
replay) with the real factories and one torch thread, fills each buffer with a random rollout, and
times in interleaved rounds (median over rounds, the minimum beside it; the variants take turns so
that load from other processes hits all of them alike):

1. the whole update, ``agent.gradient_step()`` (sample, loss, backward, Adam, target update,
   priorities, counters), for SAC and SAC-PP with this code and with the reference code paths it
   replaced, restored on an agent of their own: FAVOR+ attention through autograd
   (``performer._favor_attention_reference`` behind the head transposes), and TorchRL's MLP,
   which concatenates its inputs, for the Performer's head (SAC's update has neither, so its two
   agents run the same code: the pair shows the noise of the machine);
2. the parts of SAC-PP's update, with both codes and, where SAC has the part, SAC's: the replay
   sample and priority update, the loss forward + backward, the actor on the batch (forward +
   backward, as the actor loss runs it) and on the next observations (no grad, the critic's
   target), its attention layer alone, one Q-network, the Adam steps, the soft target update and
   one FAVOR+ redraw (run every ``model.redraw_every`` updates).

Prints the tables and the SAC-PP / SAC ratios, and writes JSON.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import statistics
import types
from collections.abc import Callable
from pathlib import Path

import torch
from torch import Tensor, nn
from torchrl.modules import MLP

from uavbls.models.networks import PerformerTrunk, SplitInputMLP
from uavbls.models.performer import MultiHeadAttention, _favor_attention_reference, redraw_favor_features
from uavbls.training.benchmarking import agent_with_filled_buffer, interleaved_ms, machine_info, write_json

OVERRIDES = ["regime=parallel", "threads=1"]


def reference_attention_forward(self: MultiHeadAttention, x: Tensor) -> Tensor:
    """``MultiHeadAttention.forward`` before the fused FAVOR+ kernels: heads split by autograd
    views, attention through autograd."""
    *lead, seq, d_model = x.shape
    batch = math.prod(lead)
    qkv = self.qkv(x.reshape(batch, seq, d_model))
    q, k, v = qkv.view(batch, seq, 3, self.n_heads, self.head_dim).permute(2, 0, 3, 1, 4).unbind(0)
    attn = _favor_attention_reference(q, k, v, self.projection)
    return self.out(attn.transpose(1, 2).reshape(batch, seq, d_model)).reshape(*lead, seq, d_model)


def use_reference_code(agent) -> None:
    """Put the code paths this benchmark compares against back into ``agent``, in place."""
    for module in agent.actor.modules():
        if isinstance(module, MultiHeadAttention) and module.projection is not None:
            module.forward = types.MethodType(reference_attention_forward, module)
        elif isinstance(module, PerformerTrunk):
            module.__class__ = nn.Sequential  # head(torch.cat(backbone.parts(obs)))
        if isinstance(module, SplitInputMLP):
            module.__class__ = MLP


def parts(agent) -> dict[str, Callable[[], object]]:
    """The timed pieces of one update of ``agent``."""
    loss = agent.loss_module
    optimizers = list(agent.optimizers.values())
    sample = agent.buffer.sample()
    observation, action = sample["observation"], sample["action"]
    action_leaf = action.detach().clone().requires_grad_()
    trunk = agent.actor.module[0].module[0]  # ProbabilisticActor → TensorDictModule → (trunk, param extractor)
    q_network = loss.qvalue_network.module

    def loss_forward_backward() -> None:
        for optimizer in optimizers:
            optimizer.zero_grad(set_to_none=True)
        losses = loss(sample.clone())
        (losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]).backward()

    def no_grad(fn: Callable[[], object]) -> Callable[[], None]:
        def run() -> None:
            with torch.no_grad():
                fn()

        return run

    def adam_steps() -> None:
        for optimizer in optimizers:
            optimizer.step()

    out: dict[str, Callable[[], object]] = {
        "buffer.sample()": agent.buffer.sample,
        "loss forward + backward": loss_forward_backward,
        "  actor on the batch, forward + backward": lambda: trunk(observation).sum().backward(),
        "  actor on next obs, no grad": no_grad(lambda: trunk(observation)),
        # the Q-network as the actor loss calls it: gradient to the action only
        "  one Q-network, forward + backward to the action": lambda: torch.autograd.grad(
            q_network(observation, action_leaf).sum(), action_leaf
        ),
        "  one Q-network, forward + backward (critic loss)": lambda: q_network(observation, action).sum().backward(),
        "3 Adam steps": adam_steps,
        "soft target update": agent.target_updater.step,
    }
    attention = [m for m in agent.actor.modules() if isinstance(m, MultiHeadAttention)]
    if attention:
        backbone = trunk[0]
        tokens = backbone.encoder.embed(backbone.tokenizer(observation)).detach().requires_grad_()
        block = backbone.encoder.blocks[0]
        out["    attention layer, forward + backward"] = lambda: block.attn(block.norm1(tokens)).sum().backward()
        out["    attention layer, no grad"] = no_grad(lambda: block.attn(tokens))
        out["FAVOR+ redraw (one)"] = lambda: redraw_favor_features(agent.actor)
    if agent.replay_kind == "prioritized":
        scored = agent.buffer.sample()
        scored.set("td_error", torch.rand(scored.batch_size))
        out["priority update"] = lambda: agent.buffer.update_tensordict_priority(scored)
    return out


def page_faults_per_update(agent, updates: int = 5) -> float:
    """Minor page faults per ``gradient_step`` (fresh large allocations the allocator maps in)."""
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(updates):
        agent.gradient_step()
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / updates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--per-round", type=int, default=3, help="timed calls per round and variant")
    parser.add_argument("--out", type=Path, default=Path("experiments/results/bench_performer_update.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    agents = {}
    for name, algo, reference in (
        ("sac", "sac", False),
        ("sac_pp", "sac_pp", False),
        ("sac (reference code)", "sac", True),
        ("sac_pp (reference code)", "sac_pp", True),
    ):
        config, _, agent = agent_with_filled_buffer([*OVERRIDES, f"algo={algo}"])
        if reference:
            use_reference_code(agent)
        agents[name] = (config, agent)
    config = agents["sac_pp"][0]
    model = config.model
    dims = {
        "batch_size": config.algo.batch_size,
        "tokens": model.history if model.tokens == "temporal" else "N + 1",
        "token_dim": agents["sac_pp"][1].actor.module[0].module[0][0].tokenizer.token_dim,
        "d_model": model.d_model,
        "n_heads": model.n_heads,
        "head_dim": model.d_model // model.n_heads,
        "n_features": model.n_features,
        "n_layers": model.n_layers,
        "redraw_every": model.redraw_every,
        "critic_input": agents["sac_pp"][1].buffer.sample()["observation"].shape[-1],
        "sac_critic_input": agents["sac"][1].buffer.sample()["observation"].shape[-1],
    }
    print("SAC-PP:", ", ".join(f"{k} {v}" for k, v in dims.items()))

    whole = interleaved_ms(
        {name: agent.gradient_step for name, (_, agent) in agents.items()}, args.rounds, args.per_round
    )
    update_ms = {name: statistics.median(times) for name, times in whole.items()}
    update_min_ms = {name: min(times) for name, times in whole.items()}
    faults = {name: page_faults_per_update(agent) for name, (_, agent) in agents.items()}
    ratios = {
        "sac_pp / sac": update_ms["sac_pp"] / update_ms["sac"],
        "reference: sac_pp / sac": update_ms["sac_pp (reference code)"] / update_ms["sac (reference code)"],
        "sac_pp / sac, minima": update_min_ms["sac_pp"] / update_min_ms["sac"],
        "reference: sac_pp / sac, minima": update_min_ms["sac_pp (reference code)"]
        / update_min_ms["sac (reference code)"],
    }
    print(f"\nwhole update, batch {dims['batch_size']}, one thread (median ms over {args.rounds} rounds, min)")
    print("| agent | ms | min ms | page faults |\n|---|---:|---:|---:|")
    for name in agents:
        print(f"| {name} | {update_ms[name]:.1f} | {update_min_ms[name]:.1f} | {faults[name]:.0f} |")
    for name, ratio in ratios.items():
        print(f"{name}: {ratio:.2f}×")

    columns = ("sac_pp (reference code)", "sac_pp", "sac")
    variants = {f"{column}|{part}": run for column in columns for part, run in parts(agents[column][1]).items()}
    part_times = interleaved_ms(variants, args.rounds, args.per_round)
    rows: dict[str, dict[str, float]] = {}
    for key, times in part_times.items():
        column, part = key.split("|")
        rows.setdefault(part, {})[column] = statistics.median(times)
    print("\nparts of one update (median ms per call; indented: inside the loss)")
    print("| part | " + " | ".join(columns) + " |\n|---|" + "---:|" * len(columns))
    for part, by_column in rows.items():
        cells = " | ".join(f"{by_column[c]:.2f}" if c in by_column else "–" for c in columns)
        print(f"| {part} | {cells} |")
    redraw = rows.get("FAVOR+ redraw (one)", {}).get("sac_pp")
    if redraw is not None and model.redraw_every:
        print(f"FAVOR+ redraw amortised over {model.redraw_every} updates: {1e3 * redraw / model.redraw_every:.2f} µs")

    write_json(
        args.out,
        {
            "benchmark": "bench_performer_update",
            "machine": machine_info("cpu"),
            "loadavg": list(os.getloadavg()),
            "command": f"python -m experiments.bench_performer_update --rounds {args.rounds} --per-round {args.per_round}",
            "overrides": OVERRIDES,
            "dims": dims,
            "update_ms": update_ms,
            "update_min_ms": update_min_ms,
            "ratios": ratios,
            "page_faults_per_update": faults,
            "parts_ms": rows,
            "timings_ms": {"update": whole, "parts": part_times},
        },
    )


if __name__ == "__main__":
    main()
