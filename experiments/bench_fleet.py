"""Speed of the fleet simulator: agent-slots per second of ``FleetEnv`` at batch ``B`` and K UAVs.

``python -m experiments.bench_fleet [--batch 4096] [--uavs 1 2 4] [--slots 50] [--rounds 5] [--device cpu]``

Each round steps a fresh ``FleetEnv(EnvConfig(n_uavs=K), batch_size=B)`` for ``--slots`` slots of
random actions (drawn before the clock starts), one torch thread, after one untimed slot; the
rounds of every K are interleaved so that the machine's load falls on each alike. An agent-slot
is one UAV's slot: B · K per env step. The single-UAV env (``UavBlsEnv``) is timed beside K = 1:
their ratio is what the fleet's bookkeeping costs. Writes ``--out`` (JSON) and prints a table
(median and range over rounds).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from uavbls.envs.config import EnvConfig
from uavbls.envs.fleet import FleetEnv
from uavbls.envs.uav_bls import UavBlsEnv
from uavbls.training.benchmarking import machine_info, write_json

REPO = Path(__file__).resolve().parents[1]


def time_slots(env, actions: list[torch.Tensor], key) -> float:
    td = env.reset()
    td = env.step(td.set(key, actions[0]))["next"]  # untimed: first-call allocations
    if env.device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for action in actions[1:]:
        td = env.step(td.set(key, action))["next"]
    if env.device.type == "cuda":
        torch.cuda.synchronize()
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--uavs", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--slots", type=int, default=50)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", type=Path, default=REPO / "experiments" / "results" / "bench_fleet.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    device = torch.device(args.device)
    generator = torch.Generator().manual_seed(0)
    cases = {f"fleet_k{k}": k for k in args.uavs} | {"single": 1}
    seconds: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.rounds):
        for name, k in cases.items():
            if name == "single":
                env, key, shape = (
                    UavBlsEnv(EnvConfig(), batch_size=args.batch, device=device),
                    "action",
                    (args.batch, 3),
                )
            else:
                env, key = FleetEnv(EnvConfig(n_uavs=k), batch_size=args.batch, device=device), ("agents", "action")
                shape = (args.batch, k, 3)
            actions = [(torch.rand(shape, generator=generator) * 2 - 1).to(device) for _ in range(args.slots + 1)]
            seconds[name].append(time_slots(env, actions, key))
    rows = {}
    for name, k in cases.items():
        agent_slots = args.batch * k * args.slots
        rates = [agent_slots / s for s in seconds[name]]
        rows[name] = {
            "uavs": k,
            "agent_slots_per_s_median": statistics.median(rates),
            "agent_slots_per_s_min": min(rates),
            "agent_slots_per_s_max": max(rates),
        }
    single = rows["single"]["agent_slots_per_s_median"]
    record = {
        "about": __doc__.splitlines()[0],
        "command": "python -m experiments.bench_fleet " + " ".join(argv or []),
        "batch": args.batch,
        "slots": args.slots,
        "rounds": args.rounds,
        "machine": machine_info(args.device),
        "cases": rows,
        "ratios": {
            "fleet_k1 / single": rows.get("fleet_k1", {}).get("agent_slots_per_s_median", float("nan")) / single
        },
    }
    write_json(args.out, record)
    print(f"B = {args.batch}, {args.slots} slots, {args.rounds} rounds, {args.device}")
    print(f"{'case':10s} {'K':>2s} {'agent-slots/s (median)':>23s} {'min':>10s} {'max':>10s}")
    for name, row in rows.items():
        print(
            f"{name:10s} {row['uavs']:2d} {row['agent_slots_per_s_median']:23,.0f} "
            f"{row['agent_slots_per_s_min']:10,.0f} {row['agent_slots_per_s_max']:10,.0f}"
        )


if __name__ == "__main__":
    main()
