"""Would training several seeds in one process, with stacked parameters, use a CPU core better?

``python -m experiments.bench_seed_stacking [--seeds 5] [--rounds 5] [--out experiments/results/bench_seed_stacking.json]``

The question behind the converged Fig. 2 budget (docs/results.md): on GPUs, small networks
leave the device idle, and FastTD3-style codes train many seeds or critics at once by stacking
parameters (``torch.func.stack_module_state`` + ``vmap``). On one CPU thread a matmul of a
1024-sample batch through a 256-wide layer is already compute-bound, so stacking can only save
per-call overhead. This measures it on the networks the parallel regime trains: a SAC critic
(observation + action → 256 → 256 → 1, LayerNorm, as ``model.critic_norm=layer``) and the MLP
actor, batch 1024, forward + backward + one Adam step, for S seeds run one after another against
S seeds stacked in one ``vmap`` call, the two taking turns in ``--rounds`` rounds of 8 calls
(median over rounds, ``uavbls.training.benchmarking.interleaved_ms``). Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import copy
import statistics
from pathlib import Path

import torch
from torch import nn
from torch.func import functional_call, stack_module_state

from uavbls.training.benchmarking import interleaved_ms, machine_info, write_json

OBS_DIM, ACT_DIM, HIDDEN, BATCH = 412, 3, 256, 1024  # the rich observation of 20 sensors (4 frames)


def mlp(inputs: int, outputs: int, layer_norm: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width_in, width_out in ((inputs, HIDDEN), (HIDDEN, HIDDEN)):
        layers += [nn.Linear(width_in, width_out), *([nn.LayerNorm(width_out)] if layer_norm else []), nn.ReLU()]
    return nn.Sequential(*layers, nn.Linear(HIDDEN, outputs))


def measure(name: str, inputs: int, outputs: int, layer_norm: bool, seeds: int, rounds: int) -> dict:
    nets = [mlp(inputs, outputs, layer_norm) for _ in range(seeds)]
    batches = [torch.randn(BATCH, inputs) for _ in range(seeds)]
    optimizers = [torch.optim.Adam(net.parameters(), lr=3e-4, fused=True) for net in nets]

    def one_after_another() -> None:
        for net, batch, optimizer in zip(nets, batches, optimizers):
            optimizer.zero_grad(set_to_none=True)
            net(batch).square().mean().backward()
            optimizer.step()

    params, buffers = stack_module_state(nets)
    params = {k: v.detach().requires_grad_() for k, v in params.items()}
    stacked_optimizer = torch.optim.Adam(params.values(), lr=3e-4, fused=True)
    base = copy.deepcopy(nets[0]).to("meta")
    stacked_batch = torch.stack(batches)

    def forward(p, b, x):
        return functional_call(base, (p, b), (x,))

    def stacked() -> None:
        stacked_optimizer.zero_grad(set_to_none=True)
        out = torch.vmap(forward)(params, buffers, stacked_batch)
        out.square().mean(dim=(1, 2)).sum().backward()  # each seed's own loss; the sum keeps them apart
        stacked_optimizer.step()

    times = interleaved_ms({"sequential": one_after_another, "stacked": stacked}, rounds, per_round=8, warmup=1)
    sequential_ms, stacked_ms = statistics.median(times["sequential"]), statistics.median(times["stacked"])
    return {
        "network": name,
        "seeds": seeds,
        "sequential_ms": sequential_ms,
        "stacked_ms": stacked_ms,
        "speedup": sequential_ms / stacked_ms,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("experiments/results/bench_seed_stacking.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rows = [
        measure("critic (LayerNorm)", OBS_DIM + ACT_DIM, 1, True, args.seeds, args.rounds),
        measure("actor", OBS_DIM, 2 * ACT_DIM, False, args.seeds, args.rounds),
    ]
    print(f"{args.seeds} seeds, batch {BATCH}, forward + backward + Adam, one thread")
    print("| network | one after another ms | stacked (vmap) ms | speed-up |\n|---|---:|---:|---:|")
    for row in rows:
        print(f"| {row['network']} | {row['sequential_ms']:.1f} | {row['stacked_ms']:.1f} | {row['speedup']:.2f}× |")
    write_json(
        args.out,
        {
            "benchmark": "bench_seed_stacking",
            "machine": machine_info("cpu"),
            "command": f"python -m experiments.bench_seed_stacking --seeds {args.seeds} --rounds {args.rounds}",
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
