"""What does each extra UAV buy, and which learner gets it? The fleet baselines, the planner and
the fleet learners at K UAVs over N sensors on the paper's area.

``python -m experiments.fleet_study [n_uavs=[1,2,3,4]] [n_sensors=[20,40]] [learners=[masac,mappo]]
[learner_cells=[[2,20],[3,20]]] [seeds=[0,1,2]] [store_only=true]`` (config:
``conf/fleet/fleet_study.yaml``, every field documented in ``uavbls.study.config.FleetStudyConfig``)

Every cell (baseline, K, N) is flown on the same held-out episodes (seed ``eval_seed``) and kept
as a record of the results store (``uavbls.study.fleet``), reused while its key stands; every
learner run trains through the study jobs (``uavbls.study.jobs``, one process per run, resumable,
only from a clean commit) and is scored by its final policy on the same episodes. The summary
(``out``), its table and two figures (reward against K with the reward bound of each fleet, and
the split Tour's paths) are built from those records alone.
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf
from uavbls.conf import CONF_DIR

from uavbls.config.schemas import register_configs
from uavbls.config.validation import ConfigError
from uavbls.envs.config import EnvConfig
from uavbls.study.config import FleetStudyConfig
from uavbls.study.fleet import (
    cell_name,
    cell_record,
    fleet_baseline_fingerprint,
    fleet_table,
    learner_runs,
    learner_table,
    train_learners,
)
from uavbls.study.plan import current_records
from uavbls.study.store import DirtyTree, training_commit
from uavbls.training.plots import plot_trajectory

register_configs()
LABELS = {
    "tour": "Tour (split)",
    "greedy": "Greedy (claimed)",
    "random": "Random",
    "mpc": "MPC planner",
    "mpc_tour": "MPC planner (split-Tour seed)",
}


def figures(cells: dict, learners: dict, records: dict, figures_dir: Path) -> list[Path]:
    from uavbls.training.plots import _pyplot

    plt = _pyplot()
    fig, axes = plt.subplots(1, len(cells), figsize=(5 * len(cells), 4), squeeze=False)
    for ax, (n, by_k) in zip(axes[0], cells.items(), strict=True):
        ks = sorted(int(k) for k in by_k)
        for baseline in dict.fromkeys(b for row in by_k.values() for b in row):  # a cell still pending is left out
            flown = [k for k in ks if baseline in by_k[str(k)]]
            rewards = [by_k[str(k)][baseline]["reward"] for k in flown]
            ax.plot(flown, rewards, "o-", label=LABELS.get(baseline, baseline))
        for algo in sorted({algo for by_algo in learners.get(n, {}).values() for algo in by_algo}):
            trained = sorted((int(k), row[algo]) for k, row in learners[n].items() if algo in row)
            mean = [row["reward"] for _, row in trained]
            spread = [
                [m - row["reward_min"] for m, (_, row) in zip(mean, trained, strict=True)],
                [row["reward_max"] - m for m, (_, row) in zip(mean, trained, strict=True)],
            ]
            ax.errorbar([k for k, _ in trained], mean, yerr=spread, fmt="s", capsize=3, label=f"{algo} (seeds' range)")
        bound = [next(iter(by_k[str(k)].values()))["reward_bound"] for k in ks]
        ax.plot(ks, bound, "k--", label="reward bound")
        ax.set_xticks(ks)
        ax.set_xlabel("UAVs K")
        ax.set_ylabel("episode reward (held-out mean)")
        ax.set_title(f"N = {n} sensors")
        ax.legend(fontsize=7)
    fig.tight_layout()
    figures_dir.mkdir(parents=True, exist_ok=True)
    reward_path = figures_dir / "fleet_reward.png"
    fig.savefig(reward_path, dpi=110)
    plt.close(fig)
    largest = max(records, key=lambda c: (c[0] == "tour", c[1], c[2]))  # the split Tour of the largest fleet
    paths = plot_trajectory(
        records[largest]["held_out"]["trajectory"],
        figures_dir / "fleet_paths.png",
        title=f"split Tour, K = {largest[1]}, N = {largest[2]}: held-out episode 0",
    )
    return [reward_path, paths]


@hydra.main(config_path=str(CONF_DIR / "fleet"), config_name="fleet_study", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        config = OmegaConf.to_object(cfg)
    except ConfigError as error:  # one line naming the field, not a traceback
        raise SystemExit(f"fleet_study: {error}") from None
    assert isinstance(config, FleetStudyConfig)
    store = Path(config.store_dir)
    runs = learner_runs(config)
    if runs and not config.store_only:
        try:  # before any work: learner runs train only from a clean commit
            training_commit(config.allow_dirty)
        except DirtyTree as error:
            raise SystemExit(f"fleet_study: {error}") from None
    fingerprint = None if config.store_only else fleet_baseline_fingerprint()
    records, pending = {}, []
    for n in config.n_sensors:
        for k in config.n_uavs:
            env_config = EnvConfig(n_sensors=n, n_uavs=k)
            for baseline in config.baselines:
                record = cell_record(
                    store,
                    env_config,
                    baseline,
                    episodes=config.episodes,
                    eval_seed=config.eval_seed,
                    fingerprint=fingerprint,
                    study="fleet_study",
                    planner=config.planners.get(baseline),
                )
                if record is None:
                    pending.append(cell_name(baseline, k, n))
                else:
                    records[(baseline, k, n)] = record
    cells = fleet_table(records)
    if runs and not config.store_only:  # after the cells: a study stopped while training keeps them
        train_learners(config, runs, store)
    trained, untrained = current_records(runs, store)
    pending += sorted(untrained)
    try:
        learners = learner_table(runs, trained, cells)
    except RuntimeError as error:  # a learner record of another env than its cell's: one line, nothing written
        raise SystemExit(f"fleet_study: {error}") from None
    summary = {
        "about": __doc__.splitlines()[0],
        "command": "python -m experiments.fleet_study",
        "episodes": config.episodes,
        "eval_seed": config.eval_seed,
        "fingerprint": fingerprint,
        "cells": cells,
        "learners": learners,
        "pending": pending,
    }
    out = Path(config.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=1) + "\n")
    print(f"wrote {out}")
    if records:
        for path in figures(cells, learners, records, Path(config.figures_dir)):
            print(f"wrote {path}")
    print(
        f"{'N':>3s} {'K':>2s} {'baseline':10s} {'reward':>8s} {'share':>6s} {'fairness':>8s} {'kJ/UAV':>7s} {'bound':>8s}"
    )
    for n, by_k in cells.items():
        for k, by_baseline in by_k.items():
            for baseline, row in by_baseline.items():
                print(
                    f"{n:>3s} {k:>2s} {baseline:10s} {row['reward']:+8.1f} {row['collected_share']:6.3f} "
                    f"{row['fairness']:8.3f} {row['energy_per_uav_kJ']:7.1f} {row['reward_bound']:+8.1f}"
                )
    for n, by_k in learners.items():
        for k, by_algo in by_k.items():
            for algo, row in by_algo.items():
                print(
                    f"{n:>3s} {k:>2s} {algo:10s} {row['reward']:+8.1f} {row['collected_share']:6.3f} "
                    f"(seeds {row['seeds']}: {', '.join(f'{r:+.1f}' for r in row['reward_per_seed'])}; "
                    f"{row['seeds_above_tour']} above the split Tour)"
                )
    if pending:
        print(f"pending (no current record): {', '.join(pending)}")


if __name__ == "__main__":
    main()
