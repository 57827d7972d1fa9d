"""Zero-shot transfer: token policies trained at one number of sensors on random layouts,
evaluated at other numbers of sensors and area sizes, next to the Tour, Greedy at full power and
a policy trained at that number; and a fixed-layout policy on new layouts (how much a one-map
policy overfits).

``python -m experiments.transfer_study [algo=sac_pp] [train_n=[20,10]] [seeds=[0,1]] [jobs=2]`` (config:
``conf/transfer/transfer_study.yaml``, every field documented in ``uavbls.study.config.TransferConfig``)

Training goes through the results store, like Fig. 2 (``uavbls.study.jobs``): every run is one job
of ``python -m uavbls.study.jobs -m ... hydra/launcher=<launcher>``, trained until its held-out
evaluation reward flattens (evaluations every 51 200 frames, the plateau criterion of
``profile=converged``) or its frame cap (``frames``), and reused on any machine while its
config and its learner's golden fingerprint match. The runs:

- ``tokens_n<N>``: ``model.actor=performer model.tokens=sensors model.critic=set env.layout=resample``
  at ``env.n_sensors=N`` for N in ``train_n`` (the first is the transfer source, by default 20),
  with batches of 256 (``TOKEN_UPDATES``);
- ``flat_fixed``: the default flat policy on the default fixed layout, at the source N.

Evaluation (``uavbls.evaluate.evaluate_run``, the CLI's code, on held-out episode seeds, so on
layouts never seen in training): the source's token policies at each ``eval_n`` and
``areas`` (square side, m) on resampled layouts; each ``tokens_n<N>`` at its own N; the flat
policy on resampled layouts of its N and area, and on its own layout. Each evaluation is a record
of the store too (it needs the run's checkpoint once), with the reference policies on the same
episodes. ``out`` (JSON), the table and the figure are built from the store alone;
``store_only=true`` builds them without training anything, from what the store holds so far (a run,
or an evaluation whose run folder is not on this machine, that the store lacks is listed as
pending, and the cells that need it are left out).
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf
from uavbls.conf import CONF_DIR

from uavbls.config.compose import compose_train_config
from uavbls.config.schemas import register_configs
from uavbls.policies.registry import PLANNER
from uavbls.study.config import HELD_OUT_SEED, TransferConfig
from uavbls.study.jobs import dispatch, write_plan
from uavbls.study.plan import Run, build_plan
from uavbls.study.store import (
    current_or_make,
    digest,
    read_record,
    run_folder_name,
    run_key,
    stale_reason,
)

REPO = Path(__file__).resolve().parents[1]
register_configs()
OBJECTIVE = "eval/episode_reward"
TOKENS = ["model.actor=performer", "model.tokens=sensors", "model.critic=set", "env.layout=resample"]
# A token update costs about the same per sample at any batch (docs/generalisation.md), so the
# off-policy learners train token runs on batches of 256, 4× the updates of the regime's 1024;
# 32 updates per 1024 frames keep its replay ratio (each transition sampled ≈ 8 times).
TOKEN_UPDATES = ["algo.batch_size=256", "algo.utd_ratio=0.03125"]
# The flat runs at the recipe the committed study was measured with (the parallel regime's batches
# of 1024 × 8 before experiments/results/recipe_screen.json), so that their records keep their keys.
MEASURED_FLAT_RECIPE = ["algo.batch_size=1024", "algo.utd_ratio=0.0078125"]
# The converged profile's stop: a plateau of the held-out evaluations, judged every 51 200 frames.
PLATEAU = ["train.plateau_window=5", "train.plateau_tolerance=10.0"]
EVAL_EVERY_FRAMES = 51_200


def budget_rule_paths(args: SimpleNamespace) -> tuple[Path, Path, Path]:
    """(store folder, results file, work folder) of the study's budget rule: with ``plateau=false``
    each beside the plateau study's (``-equal``), never over them."""
    folder = f"transfer_study-{args.algo}" + ("" if args.plateau else "-equal")
    store = (args.store or REPO / "experiments" / "results" / "store" / folder).resolve()
    if args.plateau:
        return store, args.out, args.work_dir
    return (
        store,
        args.out.with_name(f"{args.out.stem}-equal{args.out.suffix}"),
        args.work_dir.with_name(f"{args.work_dir.name}-equal"),
    )


def area_overrides(side_m: float) -> dict[str, Any]:
    return {"env.area.size_x_m": side_m, "env.area.size_y_m": side_m}


def learner_of(algo: str, tokens: bool) -> str:
    """The golden learner a run belongs to (``uavbls.study.golden``)."""
    return f"{algo}_tokens" if tokens else algo


def plan_study(
    args: SimpleNamespace, common: list[str], token_updates: list[str], flat_recipe: list[str]
) -> dict[str, Any]:
    source = args.train_n[0]
    runs: list[Run] = []
    stop = PLATEAU if args.plateau else []  # without the plateau rule every run trains to its frames
    budget = [*stop, f"train.eval_every_frames={args.eval_every}", f"train.total_frames={args.frames}"]
    budget += ["threads=1", "logger=none", "train.progress=false"]
    for seed in args.seeds:
        for n in args.train_n:
            overrides = [*common, *TOKENS, *token_updates, f"env.n_sensors={n}", *budget, f"seed={seed}"]
            runs.append(Run(learner_of(args.algo, True), seed, overrides, label=f"tokens_n{n}"))
        overrides = [*common, *flat_recipe, f"env.n_sensors={source}", *budget, f"seed={seed}"]
        runs.append(Run(learner_of(args.algo, False), seed, overrides, label="flat_fixed"))
    return build_plan(
        args.store.name,
        runs,
        store=args.store,
        work_dir=args.work_dir,
        held_out={"episodes": args.episodes, "seed": HELD_OUT_SEED, "checkpoint": "latest"},
        allow_dirty=args.allow_dirty or args.store_only or args.quick,
    )


def evaluation_slug(env_overrides: dict[str, Any]) -> str:
    """How an evaluation's file names its env overrides (``own``: the run's training layout)."""
    return "_".join(f"{k.removeprefix('env.')}={v}" for k, v in sorted(env_overrides.items())) or "own"


def transfer_evaluation(
    plan: dict[str, Any], run: str, env_overrides: dict[str, Any], *, store_only: bool = False
) -> dict[str, Any] | None:
    """The store's record of ``run``'s policy evaluated on ``env_overrides``, made once from its
    checkpoint; with ``store_only``, None where the store lacks it and this machine has no run folder."""
    from uavbls.config.schema import EvaluateConfig
    from uavbls.evaluate import evaluate_run

    store = Path(plan["store"])
    trained = read_record(store / f"{run}.json")
    assert trained is not None
    episodes = plan["eval"]["episodes"]
    key = digest(
        {
            "run": trained["key"],
            "env": env_overrides,
            "episodes": episodes,
            "seed": HELD_OUT_SEED,
            "checkpoint": plan["eval"]["checkpoint"],
            "planner": plan.get("planner", False),
        }
    )
    path = store / "evaluations" / f"{run}__{evaluation_slug(env_overrides)}.json"
    run_dir = Path(plan["work_dir"]) / "runs" / run_folder_name(run, trained["key"])
    planner = bool(plan.get("planner", False))

    def evaluated() -> dict[str, Any]:
        result = evaluate_run(
            EvaluateConfig(
                run_dir=str(run_dir),
                checkpoint=plan["eval"]["checkpoint"],
                episodes=episodes,
                seed=HELD_OUT_SEED,
                planner=planner,
            ),
            env_overrides,
        )
        metrics = result["metrics"]
        return {
            "study": plan["study"],
            "run": run,
            "commit": plan["commit"],
            "env_overrides": env_overrides,
            "checkpoint": plan["eval"]["checkpoint"],
            "policy": metrics[OBJECTIVE],
            "fairness": metrics["eval/fairness"],
            "collected_share": metrics["eval/data_bits"] / max(metrics["eval/generated_bits"], 1.0),
            "per_episode": result["per_episode"]["episode_reward"],
            "references": {label: summary[OBJECTIVE] for label, summary in result["reference_policies"].items()},
        }

    record, _ = current_or_make(
        path, key=key, golden=trained["golden"], make=evaluated if run_dir.is_dir() else None, name=path.stem
    )
    if record is None and not store_only:
        raise SystemExit(f"{path} is missing and so is the run folder {run_dir} it would be evaluated from")
    return record


@hydra.main(config_path=str(CONF_DIR / "transfer"), config_name="transfer_study", version_base="1.3")
def main(cfg: DictConfig) -> None:
    config = OmegaConf.to_object(cfg)
    assert isinstance(config, TransferConfig)
    args = SimpleNamespace(**dataclasses.asdict(config))  # the config, its paths as Paths
    args.out, args.work_dir = Path(args.out), Path(args.work_dir)
    args.store = Path(args.store) if args.store is not None else None
    if args.report:
        report(json.loads(args.out.read_text()), args.out.with_suffix(".png"))
        return
    args.store, args.out, args.work_dir = budget_rule_paths(args)
    args.work_dir = args.work_dir.resolve()
    common, token_updates = [f"algo={args.algo}"], TOKEN_UPDATES
    if args.quick:
        args.train_n, args.eval_n, args.areas, args.seeds = [4, 6], [4, 6], [400.0, 500.0], [0]
        args.frames, args.episodes, args.eval_every = 512, 2, 256
        common += ["regime=per_frame", "env.horizon_slots=20", "train.n_envs=8", "algo.frames_per_batch=32"]
        common += ["algo.batch_size=32", "algo.init_random_frames=64", "eval.episodes=2"]
        common += ["model.d_model=16", "model.n_features=8", "replay.capacity=10000"]
        token_updates = ["algo.batch_size=16", "algo.utd_ratio=0.0625"]
    from uavbls.algos import get_algorithm

    replayed = get_algorithm(args.algo).uses_replay  # PPO has minibatches, not replayed batches
    token_updates = token_updates if replayed else []
    flat_recipe = MEASURED_FLAT_RECIPE if replayed and not args.quick else []
    plan = plan_study(args, common, token_updates, flat_recipe)
    plan["planner"] = args.planner
    plan_path = write_plan(args.work_dir / "plan.json", plan)
    if not args.store_only:
        dispatch(plan_path, list(plan["runs"]), launcher=args.launcher, jobs=args.jobs)
    results = assemble(plan, args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {args.out}")
    report(results, args.out.with_suffix(".png"))


def assemble(plan: dict[str, Any], args: SimpleNamespace) -> dict[str, Any]:
    """The study's rows, every one from a store record (evaluations made once, then reused)."""
    store, source = Path(plan["store"]), args.train_n[0]
    runs, pending = {}, set()
    for name, spec in plan["runs"].items():
        record = read_record(store / f"{name}.json")
        key = run_key(compose_train_config(spec["overrides"]))
        reason = stale_reason(record, key=key, golden=plan["golden"][spec["variant"]])
        if reason is not None:
            if not args.store_only:
                raise SystemExit(f"{name} has no current record in {store}: {reason}")
            pending.add(name)
            continue
        assert record is not None
        runs[name] = {
            "frames": record["frames"],
            "updates": record["updates"],
            "train_s": record["train_s"],
            "stopped": record["stopped"],
            "eval_reward": record["held_out"]["metrics"][OBJECTIVE],
            "commit": record["commit"],
        }
    results: dict[str, Any] = {
        "command": " ".join(["python -m experiments.transfer_study", *sys.argv[1:]]),
        "store": str(store.relative_to(REPO)) if store.is_relative_to(REPO) else str(store),
        "frame_cap": args.frames,
        "plateau": args.plateau,  # the budget rule: stopped at the plateau, or every run to frame_cap
        "runs": runs,
        "rows": [],
    }

    def evaluated(run: str, overrides: dict[str, Any]) -> dict[str, Any] | None:
        """The cell's scores, or None (and ``run``'s evaluation pending) where the store cannot give them."""
        if run in pending:
            return None
        record = transfer_evaluation(plan, run, overrides, store_only=args.store_only)
        if record is None:
            pending.add(f"{run}__{evaluation_slug(overrides)}")
            return None
        return {
            "policy": record["policy"],
            "fairness": record["fairness"],
            "collected_share": record["collected_share"],
            "per_episode": record["per_episode"],
            **record["references"],
        }

    for seed in args.seeds:
        for n in args.eval_n:
            for side in args.areas:
                overrides = {"env.n_sensors": n, "env.layout": "resample", **area_overrides(side)}
                cell = evaluated(f"tokens_n{source}_s{seed}", overrides)
                if cell is None:
                    continue
                row = {"seed": seed, "eval_n": n, "area_m": side, "trained": f"tokens_n{source}", **cell}
                own = f"tokens_n{n}_s{seed}"
                if own in plan["runs"] and side == args.areas[0]:
                    trained_here = evaluated(own, overrides)
                    if trained_here is not None:
                        row["trained_at_this_n"] = trained_here["policy"]
                results["rows"].append(row)
        flat = {"env.layout": "resample", **area_overrides(args.areas[0])}
        new_layouts, own_layout = evaluated(f"flat_fixed_s{seed}", flat), evaluated(f"flat_fixed_s{seed}", {})
        if new_layouts is not None:
            row = {"seed": seed, "eval_n": source, "area_m": args.areas[0], "trained": "flat_fixed", **new_layouts}
            if own_layout is not None:
                row["on_its_training_layout"] = own_layout["policy"]
            results["rows"].append(row)
    results["pending"] = sorted(pending)
    return results


def interval(rows: list[dict[str, Any]], key: str = "per_episode") -> str:
    """Mean over seeds and episodes with its 95 % interval (runs, then episodes resampled)."""
    from uavbls.report.stats import hierarchical_bootstrap_ci

    scores = [r[key] for r in rows if key in r]
    if not scores:
        return "—"
    ci = hierarchical_bootstrap_ci(np.asarray(scores), rng=0)
    return f"{ci.estimate:+.1f} [{ci.low:+.1f}, {ci.high:+.1f}]"


def report(results: dict[str, Any], figure: Path) -> None:
    """The study's table (printed, markdown) and its figure, from the JSON record."""
    rows = results["rows"]
    if results.get("pending"):
        print(f"Part-way: not in the store yet: {', '.join(results['pending'])}.\n")
    print("| training run | frames | updates | training s | stopped by | its own held-out evaluation |")
    print("|---|---:|---:|---:|---|---:|")
    for name, run in sorted(results.get("runs", {}).items()):
        seconds = run.get("train_s", run.get("wall_time_s"))
        print(
            f"| {name} | {run['frames']} | {run['updates']} | {seconds:.0f} | {run['stopped']} "
            f"| {run['eval_reward']:+.1f} |"
        )
    print()
    print(
        "| trained | eval N | area (m) | policy (95 % CI over seeds and episodes) | trained at this N "
        "| on its training layout | Tour | Greedy P_max | random | MPC planner (planner=true) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    keys = sorted({(r["trained"], r["eval_n"], r["area_m"]) for r in rows})
    for trained, n, side in keys:
        mine = [r for r in rows if (r["trained"], r["eval_n"], r["area_m"]) == (trained, n, side)]

        def mean(key: str, mine: list[dict[str, Any]] = mine) -> str:
            values = [r[key] for r in mine if key in r]
            return f"{statistics.mean(values):+.1f}" if values else "—"

        print(
            f"| {trained} | {n} | {side:.0f} | {interval(mine)} | {mean('trained_at_this_n')} "
            f"| {mean('on_its_training_layout')} | {mean('tour')} | {mean('greedy_full')} | {mean('random')} "
            f"| {mean(PLANNER)} |"
        )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    token_rows = [r for r in rows if r["trained"].startswith("tokens")]
    if not token_rows:
        print(f"no token policy's evaluation is in the store yet: {figure} not drawn")
        return
    areas = sorted({r["area_m"] for r in token_rows})
    fig, axes = plt.subplots(1, len(areas), figsize=(5.2 * len(areas), 4), squeeze=False, sharey=True)
    for ax, side in zip(axes[0], areas):
        at = [r for r in token_rows if r["area_m"] == side]
        ns = sorted({r["eval_n"] for r in at})

        def series(key: str, at: list[dict[str, Any]] = at, ns: list[int] = ns) -> list[float]:
            return [
                statistics.mean(r[key] for r in at if r["eval_n"] == n and key in r)
                if any(key in r for r in at if r["eval_n"] == n)
                else np.nan
                for n in ns
            ]

        policy = series("policy")
        spread = [[r["policy"] for r in at if r["eval_n"] == n] for n in ns]
        ax.errorbar(
            ns,
            policy,
            yerr=[[p - min(v) for p, v in zip(policy, spread)], [max(v) - p for p, v in zip(policy, spread)]],
            marker="o",
            capsize=3,
            label=f"{at[0]['trained']} (mean, range over seeds)",
        )
        ax.plot(ns, series("trained_at_this_n"), "s--", label="trained at this N")
        for key, label, style in (
            ("tour", "Tour", "k-"),
            ("greedy_full", "Greedy (P_max)", "k:"),
            ("random", "random", "k-."),
        ):
            ax.plot(ns, series(key), style, lw=1, label=label)
        ax.set_title(f"area {side:.0f} m × {side:.0f} m, new layouts", fontsize=9)
        ax.set_xlabel("sensors N at evaluation")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("held-out episode reward")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(figure, dpi=120)
    plt.close(fig)
    print(f"wrote {figure}")


if __name__ == "__main__":
    main()
