"""TQC's update with TorchRL's quantile Huber loss against ours (``uavbls.algos.tqc.FusedTQCLoss``).

``python -m experiments.bench_tqc_loss [--rounds 5] [--per-round 4] [--out experiments/results/bench_tqc_loss.json]``

Builds TQC in the parallel regime (``regime=parallel algo=tqc``: batch 1024, 5 critics × 25
quantiles, 256×256 LayerNorm networks) with the real factories and one torch thread, fills its
buffer with a random rollout, and times in interleaved rounds (median over rounds): the critic
loss alone (forward + backward of ``qvalue_v2_loss``) and the whole ``agent.update``, each with
TorchRL's ``TQCLoss.qvalue_v2_loss`` and with ours on the same module and parameters. Prints a
table and writes JSON.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import torch
from torchrl.objectives import TQCLoss

from uavbls.algos.tqc import FusedTQCLoss
from uavbls.training.benchmarking import agent_with_filled_buffer, interleaved_ms, machine_info, write_json

IMPLEMENTATIONS = {"torchrl": TQCLoss, "fused": FusedTQCLoss}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--per-round", type=int, default=4, help="timed calls per round and variant")
    parser.add_argument("--out", type=Path, default=Path("experiments/results/bench_tqc_loss.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    config, _, agent = agent_with_filled_buffer(["regime=parallel", "algo=tqc"], n_envs=256)
    loss = agent.loss_module
    sample = agent.buffer.sample()

    def critic_loss() -> None:
        loss.zero_grad(set_to_none=True)
        value, _ = loss.qvalue_v2_loss(sample.clone())
        value.backward()

    def update() -> None:
        agent.update(sample.clone())

    def with_loss(call, implementation):
        def run() -> None:
            loss.__class__ = implementation  # the same module and parameters, another critic loss
            call()

        return run

    timings: dict[str, dict[str, list[float]]] = {
        part: interleaved_ms(
            {name: with_loss(call, implementation) for name, implementation in IMPLEMENTATIONS.items()},
            args.rounds,
            args.per_round,
            warmup=1,  # first-call allocations
        )
        for part, call in (("critic_loss", critic_loss), ("update", update))
    }
    loss.__class__ = FusedTQCLoss
    rows = []
    print(
        f"TQC, batch {config.algo.batch_size}, {config.algo.num_qvalue_nets} critics × {config.algo.n_quantiles} quantiles, one thread"
    )
    print("| part | TorchRL ms | ours ms | speed-up |\n|---|---:|---:|---:|")
    for part, by_name in timings.items():
        torchrl_ms, fused_ms = (statistics.median(by_name[name]) for name in IMPLEMENTATIONS)
        rows.append({"part": part, "torchrl_ms": torchrl_ms, "fused_ms": fused_ms, "speedup": torchrl_ms / fused_ms})
        print(f"| {part} | {torchrl_ms:.1f} | {fused_ms:.1f} | {torchrl_ms / fused_ms:.1f}× |")
    write_json(
        args.out,
        {
            "benchmark": "bench_tqc_loss",
            "machine": machine_info("cpu"),
            "command": f"python -m experiments.bench_tqc_loss --rounds {args.rounds} --per-round {args.per_round}",
            "batch_size": config.algo.batch_size,
            "rows": rows,
            "timings_ms": timings,
        },
    )


if __name__ == "__main__":
    main()
