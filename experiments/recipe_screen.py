"""Screen training recipes on tuning episodes that no reported number uses:
``python -m experiments.recipe_screen [candidates=[baseline,tau_alpha]] [seeds=[0,1]] [jobs=2]``
(config: ``conf/recipe_screen/recipe_screen.yaml``, every field documented in
``uavbls.study.config.RecipeScreenConfig``; ``candidates`` are names of ``CANDIDATES`` below, all of
them by default).

Each candidate is the README's main command (``python -m uavbls.train``: SAC-PP, the parallel
regime, the rich state, ``frames`` frames) with a few overrides, trained on every ``seeds``
seed in its own process (``uavbls.study.launch``: joblib lanes, one torch thread each) and scored
by the run's own final evaluation on ``episodes`` *tuning* episodes (seed + ``TUNING_OFFSET``),
next to the Tour and Greedy on the same episodes. The README's 8 held-out episodes (seed
1 000 003) and the studies' (seed 20 250 702) are never touched, so a recipe picked here is
reported on episodes it was not picked on. Budgets count frames, so no number depends on the
machine's load; the seconds are information. Finished runs are kept (``work_dir``, run folders
``runs/<candidate>_s<seed>``) and skipped on a second call. Writes ``out`` (JSON; candidates of
earlier calls at the same ``frames`` and ``episodes`` stay in it) and prints a table.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path
from typing import Any

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig
from uavbls.conf import CONF_DIR

from uavbls.config.schema import to_config
from uavbls.config.schemas import register_configs
from uavbls.config.validation import ConfigError, require
from uavbls.study.config import RecipeScreenConfig
from uavbls.study.launch import launch, write_call_plan
from uavbls.training.benchmarking import machine_info, write_json

register_configs()
TUNING_OFFSET = 500_000  # eval seeds = seed + this: disjoint from training, README and study seeds
CANDIDATES: dict[str, list[str]] = {
    "baseline": [],  # today's defaults
    # a target network that follows 10× faster and a temperature controller that can keep up
    "tau_alpha": ["algo.tau=0.05", "algo.lr_alpha=3e-3"],
    # longer credit assignment: a route to an edge sensor takes tens of slots
    "horizon": ["algo.gamma=0.995", "algo.n_step=5"],
    # twice the gradient steps on batches a quarter the size
    "small_batch": ["algo.batch_size=256", "algo.utd_ratio=0.015625"],
    # four times the gradient steps on batches an eighth the size (the same samples per transition)
    "batch128": ["algo.batch_size=128", "algo.utd_ratio=0.03125"],
    "tau_alpha_small_batch": ["algo.tau=0.05", "algo.lr_alpha=3e-3", "algo.batch_size=256", "algo.utd_ratio=0.015625"],
    # on today's defaults (batches of 256 x 16): the learning rates CrossQ and BRO use, 3x SAC's
    "lr_1e-3": ["algo.lr_actor=1e-3", "algo.lr_critic=1e-3"],
    # the Performer reads one token per sensor (plus the UAV's) instead of 4 stacked frames: an
    # observation that shows each sensor, edge ones included, as its own token
    "sensor_tokens": ["model.tokens=sensors"],
    # the coverage failure attacked through the warm-up: one Tour episode on each env (51 200 frames,
    # every sensor visited, edge ones included) in the replay where the defaults fly 10 240 random
    # frames (docs/algorithms.md, "Why the learners fall short"; the study variant sac_pp_tour)
    "tour_warmup": ["algo.warmup_policy=tour", "algo.init_random_frames=51_200"],
    "all": [
        "algo.tau=0.05",
        "algo.lr_alpha=3e-3",
        "algo.gamma=0.995",
        "algo.n_step=5",
        "algo.batch_size=256",
        "algo.utd_ratio=0.015625",
    ],
}


def run_args(overrides: list[str], seed: int, frames: int, episodes: int, run_dir: Path) -> list[str]:
    return [
        *overrides,
        f"seed={seed}",
        f"train.total_frames={frames}",
        f"eval.seed_offset={TUNING_OFFSET}",
        f"eval.episodes={episodes}",
        "logger=none",
        "train.plots=false",
        "train.progress=false",
        "threads=1",
        "device=cpu",
        f"hydra.run.dir={run_dir}",
    ]


def summarise(run_dir: Path) -> dict[str, Any]:
    summary = json.loads((run_dir / "eval_summary.json").read_text())
    references = summary["reference_policies"]
    return {
        "reward": summary["metrics"]["eval/episode_reward"],
        "tour": references["tour"]["eval/episode_reward"],
        "greedy_full": references["greedy_full"]["eval/episode_reward"],
        "frames": summary["frames"],
        "updates": summary["updates"],
        "wall_s": summary["wall_time_s"],  # information only
    }


def arguments(cfg: DictConfig) -> RecipeScreenConfig:
    """The typed arguments, every range and candidate name checked (:class:`ConfigError` names the field)."""
    config = to_config(cfg, RecipeScreenConfig)
    if config.candidates is None:
        config.candidates = list(CANDIDATES)
    unknown = [name for name in config.candidates if name not in CANDIDATES]
    allowed = f"must be names of CANDIDATES ({', '.join(CANDIDATES)}), which {', '.join(map(repr, unknown))} is not"
    require(not unknown, "candidates", config.candidates, allowed)
    return config


@hydra.main(config_path=str(CONF_DIR / "recipe_screen"), config_name="recipe_screen", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        args = arguments(cfg)
    except ConfigError as error:
        raise SystemExit(f"recipe_screen: {error}") from None
    assert args.candidates is not None
    work_dir, out = Path(args.work_dir).resolve(), Path(args.out)
    typed = HydraConfig.get().overrides.task if HydraConfig.initialized() else []  # the command as typed
    jobs = {}
    for name in args.candidates:
        for seed in args.seeds:
            run_dir = work_dir / "runs" / f"{name}_s{seed}"
            if not (run_dir / "eval_summary.json").exists():
                overrides = run_args(CANDIDATES[name], seed, args.frames, args.episodes, run_dir)
                jobs[f"{name}_s{seed}"] = {"module": "uavbls.train", "args": overrides}
    if jobs:
        plan = write_call_plan(work_dir / "plan.json", work_dir, jobs)
        launch(plan, list(jobs), jobs=args.jobs)
    results: dict[str, Any] = {}
    for name in args.candidates:
        # every seed of the candidate finished in the work folder, from this call or an earlier one
        finished = sorted(
            int(folder.name.rsplit("_s", 1)[1])
            for folder in (work_dir / "runs").glob(f"{name}_s*")
            if (folder / "eval_summary.json").exists() and folder.name.rsplit("_s", 1)[0] == name
        )
        runs = {seed: summarise(work_dir / "runs" / f"{name}_s{seed}") for seed in finished}
        rewards = [run["reward"] for run in runs.values()]
        results[name] = {
            "overrides": CANDIDATES[name],
            "seeds": sorted(runs),
            "runs": runs,
            "mean_reward": statistics.mean(rewards),
            "mean_over_tour": statistics.mean(run["reward"] - run["tour"] for run in runs.values()),
            "seeds_above_tour": sum(run["reward"] > run["tour"] for run in runs.values()),
        }
    record = {
        "about": __doc__.splitlines()[0],
        "command": " ".join(["python -m experiments.recipe_screen", *typed]),
        "frames": args.frames,
        "episodes": args.episodes,
        "tuning_offset": TUNING_OFFSET,
        "machine": machine_info("cpu"),
        "candidates": results,
    }
    if out.exists():  # candidates screened by earlier calls stay
        earlier = json.loads(out.read_text())
        if (earlier.get("frames"), earlier.get("episodes")) == (args.frames, args.episodes):
            record["candidates"] = {**earlier.get("candidates", {}), **results}
    write_json(out, record)
    print(f"{'candidate':24s} {'mean':>8s} {'− Tour':>8s} {'above Tour':>11s}  per seed")
    for name, entry in record["candidates"].items():
        seeds = ", ".join(f"s{s} {r['reward']:+.1f} (Tour {r['tour']:+.1f})" for s, r in entry["runs"].items())
        print(
            f"{name:24s} {entry['mean_reward']:+8.1f} {entry['mean_over_tour']:+8.1f} "
            f"{entry['seeds_above_tour']:>5d}/{len(entry['runs'])}  {seeds}"
        )


if __name__ == "__main__":
    main()
