"""Pareto front of a reward-weight sweep: ``python -m experiments.sweep_pareto multirun/reward_weights/<time>``.

Reads the sweep folder that Hydra wrote (not wandb), top to bottom:

1. **jobs**: every job folder under the sweep directory (one with ``overrides.yaml``,
   ``config.yaml`` or ``eval_summary.json``), its config (the run's resolved ``config.yaml``) and,
   when the run finished, its ``eval_summary.json``;
2. **missing jobs**: a job folder without ``eval_summary.json`` failed or is still running; when the
   sweep's ``multirun.yaml`` describes a grid (Hydra's basic sweeper), its jobs are expanded with
   Hydra's own ``BasicSweeper.split_arguments`` and every expected job without a folder is listed
   as not started;
3. **points**: the finished jobs grouped by weight setting (``env.reward.alpha``, ``beta``,
   ``gamma``; ``--group-by`` for other keys), with the mean over seeds and its percentile bootstrap
   interval (``uavbls.report.stats.bootstrap_ci``) of ``eval/data_bits``, ``eval/energy_J`` and
   ``eval/fairness``;
4. **front**: a setting is dominated when another collects at least as much data with at most as
   much UAV energy, and strictly more data or strictly less energy (on the means);
5. **outputs** (in the sweep folder, or ``--out``): ``pareto.png`` (energy vs data, coloured by
   fairness, interval bars, the non-dominated settings marked and connected), ``pareto.csv`` (one
   row per setting) and ``pareto_jobs.csv`` (one row per job, finished or not, with its status).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; no display on servers
import matplotlib.pyplot as plt
import numpy as np
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig, OmegaConf

from uavbls.report.stats import Interval, bootstrap_ci

WEIGHT_KEYS = ("env.reward.alpha", "env.reward.beta", "env.reward.gamma")
# eval_summary.json metric -> (column prefix, axis label, scale to the axis unit)
METRICS = {
    "eval/data_bits": ("data_bits", "data collected per episode [Mbit]", 1e-6),
    "eval/energy_J": ("energy_J", "UAV energy per episode [kJ]", 1e-3),
    "eval/fairness": ("fairness", "Jain fairness at episode end", 1.0),
}
GREEK = {"env.reward.alpha": "α", "env.reward.beta": "β", "env.reward.gamma": "γ"}  # eq. 11's symbols, for the plot
BASIC_SWEEPER = f"{BasicSweeper.__module__}.{BasicSweeper.__name__}"  # hydra.sweeper._target_ of a grid
DONE, NO_SUMMARY, NOT_STARTED = (
    "done",
    "no eval_summary.json (failed or still running)",
    "not started (in multirun.yaml, no folder)",
)


@dataclass
class Job:
    """One job of the sweep: its folder (None when it never started) and what it wrote."""

    path: Path | None
    overrides: list[str]
    setting: tuple[float, ...] | None = None
    seed: int | None = None
    metrics: dict[str, float] | None = None
    status: str = DONE


@dataclass
class Point:
    """One weight setting: the mean over its finished seeds with bootstrap intervals."""

    setting: tuple[float, ...]
    seeds: list[int]
    intervals: dict[str, Interval]
    dominated: bool = False
    label: str = ""


# ---- 1. jobs


def _is_job_dir(path: Path) -> bool:
    return (
        (path / "overrides.yaml").is_file()
        or (path / "config.yaml").is_file()
        or (path / "eval_summary.json").is_file()
    )


def find_job_dirs(sweep_dir: Path) -> list[Path]:
    """Job folders under ``sweep_dir`` (any depth of ``hydra.sweep.subdir``), hidden folders skipped."""
    found: list[Path] = []
    stack = [sweep_dir]
    while stack:
        folder = stack.pop()
        for child in sorted(folder.iterdir()):
            if not child.is_dir() or child.name.startswith("."):
                continue
            if _is_job_dir(child):
                found.append(child)  # a job folder's own sub-folders (evaluation/, plots/) are not jobs
            else:
                stack.append(child)
    return sorted(found)


def _job_config(path: Path) -> DictConfig | None:
    for candidate in (path / "config.yaml",):
        if candidate.is_file():
            config = OmegaConf.load(candidate)
            assert isinstance(config, DictConfig)
            return config
    return None


def read_job(path: Path, keys: tuple[str, ...]) -> Job:
    overrides_file = path / "overrides.yaml"
    overrides = [str(o) for o in OmegaConf.load(overrides_file)] if overrides_file.is_file() else []
    job = Job(path=path, overrides=overrides)
    config = _job_config(path)
    if config is not None:
        values = [OmegaConf.select(config, key) for key in keys]
        job.setting = None if any(v is None for v in values) else tuple(float(v) for v in values)
        seed = OmegaConf.select(config, "seed")
        job.seed = None if seed is None else int(seed)
    try:
        summary = json.loads((path / "eval_summary.json").read_text())
        job.metrics = {key: float(summary["metrics"][key]) for key in METRICS}
    except (OSError, ValueError, KeyError):  # absent, being written, or not a uavbls.train summary
        job.status = NO_SUMMARY
    return job


# ---- 2. missing jobs


def expected_overrides(sweep_dir: Path) -> list[list[str]] | None:
    """Every job of a basic-sweeper grid, as Hydra expands it from ``multirun.yaml``; None otherwise."""
    multirun = sweep_dir / "multirun.yaml"
    if not multirun.is_file():
        return None
    hydra_cfg = OmegaConf.load(multirun).hydra
    if hydra_cfg.sweeper.get("_target_") != BASIC_SWEEPER:
        return None  # e.g. Optuna: the trials are not known in advance
    params = hydra_cfg.sweeper.get("params") or {}
    arguments = [f"{key}={value}" for key, value in params.items()] + [str(o) for o in hydra_cfg.overrides.task]
    overrides = OverridesParser.create().parse_overrides(arguments)
    return BasicSweeper.split_arguments(overrides, max_batch_size=None)[0]


def collect_jobs(sweep_dir: Path, keys: tuple[str, ...] = WEIGHT_KEYS) -> list[Job]:
    """The jobs found on disk, plus the expected ones that have no folder (status NOT_STARTED)."""
    jobs = [read_job(path, keys) for path in find_job_dirs(sweep_dir)]
    expected = expected_overrides(sweep_dir)
    if expected is not None:
        started = {tuple(sorted(job.overrides)) for job in jobs}
        for overrides in expected:
            if tuple(sorted(overrides)) not in started:
                jobs.append(Job(path=None, overrides=list(overrides), status=NOT_STARTED))
    return jobs


# ---- 3. points and 4. the front


def non_dominated(data_bits, energy_J) -> np.ndarray:
    """Mask of the points no other point dominates (maximise data, minimise energy)."""
    data, energy = np.asarray(data_bits, dtype=float), np.asarray(energy_J, dtype=float)
    # [i, j]: point j is at least as good as point i in both objectives, and better in one.
    as_good = (data[None, :] >= data[:, None]) & (energy[None, :] <= energy[:, None])
    better = (data[None, :] > data[:, None]) | (energy[None, :] < energy[:, None])
    return np.asarray(~(as_good & better).any(axis=1), dtype=bool)


def setting_label(keys: tuple[str, ...], setting: tuple[float, ...], names: dict[str, str] | None = None) -> str:
    """``alpha=0.5 beta=2 gamma=1``: the last part of each key (or ``names[key]``) with its value."""
    names = names or {}
    return " ".join(f"{names.get(key, key.rsplit('.', 1)[-1])}={value:g}" for key, value in zip(keys, setting))


def aggregate(
    jobs: list[Job], keys: tuple[str, ...] = WEIGHT_KEYS, *, confidence: float = 0.95, n_boot: int = 2000, rng: int = 0
) -> list[Point]:
    groups: dict[tuple[float, ...], list[Job]] = {}
    for job in jobs:
        if job.status == DONE and job.setting is not None:
            groups.setdefault(job.setting, []).append(job)
    points = []
    for setting, members in sorted(groups.items()):
        intervals = {
            key: bootstrap_ci(
                [job.metrics[key] for job in members if job.metrics], confidence=confidence, n_boot=n_boot, rng=rng
            )
            for key in METRICS
        }
        seeds = sorted(job.seed for job in members if job.seed is not None)
        points.append(Point(setting, seeds, intervals, label=setting_label(keys, setting)))
    if points:
        front = non_dominated(
            [p.intervals["eval/data_bits"].estimate for p in points],
            [p.intervals["eval/energy_J"].estimate for p in points],
        )
        for point, on_front in zip(points, front):
            point.dominated = not bool(on_front)
    return points


# ---- 5. outputs


def write_points_csv(points: list[Point], keys: tuple[str, ...], path: Path) -> Path:
    header = ["setting", *keys, "n_seeds", "seeds"]
    for prefix, _, _ in METRICS.values():
        header += [f"{prefix}_mean", f"{prefix}_ci_low", f"{prefix}_ci_high"]
    header.append("dominated")
    with path.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(header)
        for point in points:
            row: list[Any] = [point.label, *point.setting, len(point.seeds), " ".join(map(str, point.seeds))]
            for key in METRICS:
                interval = point.intervals[key]
                row += [interval.estimate, interval.low, interval.high]
            writer.writerow([*row, point.dominated])
    return path


def write_jobs_csv(jobs: list[Job], keys: tuple[str, ...], sweep_dir: Path, path: Path) -> Path:
    with path.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["job", "status", *keys, "seed", *METRICS, "overrides"])
        for job in jobs:
            name = str(job.path.relative_to(sweep_dir)) if job.path is not None else ""
            setting = list(job.setting) if job.setting is not None else [""] * len(keys)
            values = [job.metrics[key] for key in METRICS] if job.metrics else [""] * len(METRICS)
            writer.writerow(
                [name, job.status, *setting, "" if job.seed is None else job.seed, *values, " ".join(job.overrides)]
            )
    return path


def _column(points: list[Point], key: str, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Means of one metric and their (below, above) interval bar lengths, in axis units."""
    mean, low, high = (
        np.array([getattr(p.intervals[key], part) for p in points]) for part in ("estimate", "low", "high")
    )
    return mean * scale, np.vstack([mean - low, high - mean]) * scale


def plot_front(
    points: list[Point], path: Path, keys: tuple[str, ...] = WEIGHT_KEYS, title: str = "", confidence: float = 0.95
) -> Path:
    """Energy (x, minimise) vs data (y, maximise), one point per setting, coloured by fairness."""
    (_, y_label, y_scale), (_, x_label, x_scale), (_, c_label, _) = METRICS.values()
    x, x_err = _column(points, "eval/energy_J", x_scale)
    y, y_err = _column(points, "eval/data_bits", y_scale)
    fairness = np.array([p.intervals["eval/fairness"].estimate for p in points])
    front = np.array([not p.dominated for p in points])

    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    ax.errorbar(x, y, xerr=x_err, yerr=y_err, fmt="none", ecolor="0.6", elinewidth=1, capsize=3, zorder=1)
    order = np.argsort(x[front])
    ax.plot(x[front][order], y[front][order], "k--", linewidth=1, zorder=2, label="Pareto front")
    scatter = ax.scatter(
        x,
        y,
        c=fairness,
        cmap="viridis",
        s=np.where(front, 110, 55),
        edgecolors=["black" if on_front else "none" for on_front in front],
        linewidths=1.5,
        zorder=3,
    )
    ax.scatter([], [], s=110, facecolors="none", edgecolors="black", linewidths=1.5, label="non-dominated setting")
    for xi, yi, point in zip(x, y, points):
        label = setting_label(keys, point.setting, names=GREEK)
        ax.annotate(f"{label} (n={len(point.seeds)})", (xi, yi), textcoords="offset points", xytext=(6, 6), fontsize=7)
    ax.margins(x=0.25, y=0.1)  # room for the labels
    fig.colorbar(scatter, ax=ax, label=c_label)
    ax.set_xlabel(f"{x_label} (minimise)")
    ax.set_ylabel(f"{y_label} (maximise)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best", title=f"mean over seeds, {confidence:.0%} bootstrap CI", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def report(
    sweep_dir: Path,
    out_dir: Path | None = None,
    keys: tuple[str, ...] = WEIGHT_KEYS,
    *,
    confidence: float = 0.95,
    n_boot: int = 2000,
    rng: int = 0,
) -> dict[str, Any]:
    """Run the whole pipeline on one sweep folder; returns the jobs, points and output paths."""
    out_dir = out_dir or sweep_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = collect_jobs(sweep_dir, keys)
    points = aggregate(jobs, keys, confidence=confidence, n_boot=n_boot, rng=rng)
    missing = [job for job in jobs if job.status != DONE]
    outputs = {"jobs_csv": write_jobs_csv(jobs, keys, sweep_dir, out_dir / "pareto_jobs.csv")}
    if points:
        outputs["points_csv"] = write_points_csv(points, keys, out_dir / "pareto.csv")
        done = len(jobs) - len(missing)
        title = f"{sweep_dir.parent.name}/{sweep_dir.name}: {len(points)} settings, {done}/{len(jobs)} jobs finished"
        outputs["plot"] = plot_front(points, out_dir / "pareto.png", keys, title=title, confidence=confidence)
    return {"jobs": jobs, "points": points, "missing": missing, "outputs": outputs}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "sweep_dir", type=Path, help="a Hydra sweep folder (hydra.sweep.dir), e.g. multirun/reward_weights/<time>"
    )
    parser.add_argument("--out", type=Path, default=None, help="where the PNG and CSVs go (default: the sweep folder)")
    parser.add_argument(
        "--group-by",
        nargs="+",
        default=list(WEIGHT_KEYS),
        help="config keys of one setting (default: the reward weights)",
    )
    parser.add_argument("--confidence", type=float, default=0.95, help="bootstrap interval level")
    parser.add_argument("--n-boot", type=int, default=2000, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap generator seed")
    args = parser.parse_args(argv)
    if not args.sweep_dir.is_dir():
        print(f"{args.sweep_dir} is not a folder", file=sys.stderr)
        return 2
    keys = tuple(args.group_by)
    result = report(args.sweep_dir, args.out, keys, confidence=args.confidence, n_boot=args.n_boot, rng=args.seed)
    for job in result["missing"]:
        where = job.path.relative_to(args.sweep_dir) if job.path is not None else " ".join(job.overrides)
        print(f"missing: {where}: {job.status}")
    if not result["points"]:
        print(
            f"No finished job in {args.sweep_dir}: no job folder has both eval_summary.json and {', '.join(keys)} in its config",
            file=sys.stderr,
        )
        return 1
    print(f"{'setting':<28}{'seeds':>6}{'data [Mbit]':>26}{'energy [kJ]':>26}{'fairness':>22}  front")
    for point in result["points"]:
        cells = []
        for key, (_, _, scale) in METRICS.items():
            interval = point.intervals[key]
            cells.append(
                f"{interval.estimate * scale:8.3f} [{interval.low * scale:6.3f}, {interval.high * scale:6.3f}]"
            )
        print(
            f"{point.label:<28}{len(point.seeds):>6}{cells[0]:>26}{cells[1]:>26}{cells[2]:>22}  {'' if point.dominated else '*'}"
        )
    done = len(result["jobs"]) - len(result["missing"])
    print(f"{done}/{len(result['jobs'])} jobs finished; {len(result['missing'])} missing")
    for name, path in result["outputs"].items():
        print(f"  {name}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
