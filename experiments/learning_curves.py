"""Learning curves against the clock, next to the Tour and Greedy at full power on the same episodes.

``python -m experiments.learning_curves --budget-s 300 --seeds 0 1 --trial NAME OVERRIDE ... [--trial ...]``

Each trial is a name and the ``uavbls.train`` overrides that define it. Every run
(``uavbls.training.benchmarking.run_trial``) trains in this process through ``uavbls.training.loop.Training``
(the CLI's own pipeline) with ``train.max_wall_s`` set to the budget, evaluates
deterministically every ``train.eval_every_frames`` frames on the run's held-out episodes
(``eval.episodes`` of them), and records, at each evaluation, the training wall seconds
(evaluation time excluded), frames, updates and the evaluation metrics. The references (Tour,
Greedy at full power, seeded random) come from each run's own final report, on the same
episodes, so each run also gets the first time its evaluation reached Greedy and the Tour. Runs
are interleaved by seed, and the JSON is rewritten after every run, so an interrupted study
keeps what it measured.

Example (the ablations of docs/algorithms.md)::

    python -m experiments.learning_curves --budget-s 300 --seeds 0 --out experiments/results/curves.json \\
        --trial ppo_parallel algo=ppo regime=parallel --trial sac_pp_parallel algo=sac_pp regime=parallel
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from uavbls.training.benchmarking import OBJECTIVE, machine_info, run_trial, write_json


def summarise(records: list[dict[str, Any]]) -> None:
    print(
        f"\n{'trial':<28}{'seed':>5}{'frames':>11}{'updates':>9}{'final':>9}{'best':>9}{'greedy':>9}{'tour':>9}{'t→greedy':>10}{'t→tour':>9}"
    )
    for r in records:
        best = max((p[OBJECTIVE] for p in r["curve"]), default=float("nan"))
        t_g, t_t = r.get("time_to_greedy_full_s"), r.get("time_to_tour_s")
        print(
            f"{r['trial']:<28}{r['seed']:>5}{r['frames']:>11}{r['updates']:>9}{r['final'][OBJECTIVE]:>9.1f}{best:>9.1f}"
            f"{r['references'].get('greedy_full', float('nan')):>9.1f}{r['references'].get('tour', float('nan')):>9.1f}"
            f"{(f'{t_g:.0f} s' if t_g is not None else '—'):>10}{(f'{t_t:.0f} s' if t_t is not None else '—'):>9}"
        )


def parse_trials(values: list[list[str]]) -> dict[str, list[str]]:
    trials = {}
    for name, *overrides in values:
        trials[name] = overrides
    return trials


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--trial",
        nargs="+",
        action="append",
        required=True,
        metavar=("NAME", "OVERRIDE"),
        help="a name and its uavbls.train overrides",
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument(
        "--budget-s", type=float, default=300.0, help="training wall seconds per run (train.max_wall_s)"
    )
    parser.add_argument("--out", type=Path, default=Path("experiments/results/learning_curves.json"))
    args = parser.parse_args()
    trials = parse_trials(args.trial)
    records: list[dict[str, Any]] = []
    for seed in args.seeds:
        for name, overrides in trials.items():
            print(f"training {name} seed {seed}: {' '.join(overrides)}", flush=True)
            records.append(run_trial(name, overrides, seed, args.budget_s))
            write_json(
                args.out, {"machine": machine_info("cpu"), "budget_s": args.budget_s, "trials": trials, "runs": records}
            )
            summarise(records)


if __name__ == "__main__":
    main()
