"""A study's figures: Fig. 2 and its panels, the aggregates (rliable's IQM and probability of
improvement), the plateaus and each policy's trajectory."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from uavbls.report.analysis import PANELS, Policy
from uavbls.study.config import CURVE_AXES, Fig2Config, budget
from uavbls.training.plots import plot_trajectory


def plot_figures(
    policies: list[Policy],
    curves: dict[str, Any],
    stats: dict[str, Any],
    cfg: Fig2Config,
    out_dir: Path,
    pending: int = 0,
    curves_by_axis: dict[str, Any] | None = None,
) -> list[Path]:
    """Fig. 2 and its panels, the aggregates, the plateaus and (``curves_by_axis``,
    :func:`~uavbls.report.analysis.curves_by_axis`) the curves against frames, updates and seconds;
    ``pending``: the study's runs not in the store yet, which a figure drawn part-way says in its title."""
    import matplotlib  # on first use, as uavbls.training.plots: a report without figures never pays its import

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    learned = [p for p in policies if p.kind != "baseline"]  # the learners, the outside ones too
    fixed = [p for p in policies if p.kind == "baseline"]
    palette = [plt.cm.tab10(i) for i in range(10) if i != 7]  # tab10's 8th is grey: the baselines' colour
    colors = {p.id: palette[i % len(palette)] for i, p in enumerate(learned)}
    colors.update({p.id: plt.cm.Greys(0.3 + 0.55 * j / max(1, len(fixed) - 1)) for j, p in enumerate(fixed)})
    labels = {p.id: p.label for p in policies}

    def curve_panel(ax, curves=curves, axis=cfg.curve_axis):
        steps = np.asarray(curves["steps"])
        for policy_id, c in curves["policies"].items():
            ax.plot(
                steps,
                c["mean"],
                color=colors[policy_id],
                label=labels[policy_id],
                marker="." if len(steps) < 3 else None,
            )
            ax.fill_between(steps, c["low"], c["high"], color=colors[policy_id], alpha=0.2)
        ax.set_xlabel(CURVE_AXES[axis])
        held_out = cfg.curve_key.startswith("eval/")
        ax.set_ylabel("held-out episode reward" if held_out else "training episode reward")
        ax.set_title(f"(a) held-out evaluation reward (mean, {cfg.confidence:.0%} bootstrap CI over seeds)", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)

    def bar_panel(ax, key):
        est = [stats["means"][p.id][key]["estimate"] for p in policies]
        err = np.array(
            [
                [e - stats["means"][p.id][key]["low"], stats["means"][p.id][key]["high"] - e]
                for p, e in zip(policies, est)
            ]
        ).T
        edges = ["k" if p.kind == "baseline" else "none" for p in policies]
        ax.bar(range(len(policies)), est, yerr=err, color=[colors[p.id] for p in policies], edgecolor=edges, capsize=3)
        ax.set_xticks(range(len(policies)), [p.label for p in policies], rotation=60, ha="right", fontsize=7)
        ax.set_title(PANELS[key][0], fontsize=9)
        ax.grid(alpha=0.3, axis="y")

    written = []
    fig = plt.figure(figsize=(18, 4.8))
    grid = fig.add_gridspec(1, 4, width_ratios=[1.9, 1, 1, 1])
    curve_panel(fig.add_subplot(grid[0]))
    for i, key in enumerate(PANELS):
        bar_panel(fig.add_subplot(grid[i + 1]), key)
    learning_runs = sum(len(p.runs) for p in policies if p.kind == "learning")
    part_way = f" ({learning_runs} of {learning_runs + pending} runs in the store)" if pending else ""
    fig.suptitle(
        f"{cfg.name}: {budget(cfg)} × {len(cfg.seeds)} seeds{part_way}; bars: {cfg.eval_episodes} held-out episodes (seed {cfg.eval_seed}), "
        f"mean with {cfg.confidence:.0%} bootstrap CI over runs and episodes; grey = non-learning",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(out_dir / "fig2.png", dpi=130)
    plt.close(fig)
    written.append(out_dir / "fig2.png")
    for panel, panel_key in zip("abcd", [None, *PANELS]):
        fig, ax = plt.subplots(figsize=(7, 4.5) if panel_key is None else (5, 4.5))
        if panel_key is None:
            curve_panel(ax)
        else:
            bar_panel(ax, panel_key)
        fig.tight_layout()
        fig.savefig(out_dir / f"fig2{panel}.png", dpi=130)
        plt.close(fig)
        written.append(out_dir / f"fig2{panel}.png")

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 0.45 * len(policies) + 1.6))
    for ax, values, title in (
        (left, stats["iqm"], f"IQM of the eval episode reward ({cfg.confidence:.0%} stratified bootstrap CI)"),
        (right, stats["probability_of_improvement"], f"P({labels.get(cfg.reference, cfg.reference)} > policy)"),
    ):
        ids = [p.id for p in policies if p.id in values]
        est = np.array([values[i]["estimate"] for i in ids])
        err = np.array(
            [[values[i]["estimate"] - values[i]["low"], values[i]["high"] - values[i]["estimate"]] for i in ids]
        ).T
        for row, policy_id in enumerate(ids):  # rliable style: the estimate and its interval
            ax.errorbar(
                est[row],
                row,
                xerr=err[:, row : row + 1],
                fmt="o",
                color=colors[policy_id],
                ecolor=colors[policy_id],
                elinewidth=6,
                capsize=0,
                markeredgecolor="k",
            )
        ax.set_yticks(range(len(ids)), [labels[i] for i in ids], fontsize=8)
        ax.invert_yaxis()
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3, axis="x")
    right.axvline(0.5, color="k", ls="--", lw=0.8)
    right.set_xlim(-0.02, 1.02)
    fig.tight_layout()
    fig.savefig(out_dir / "aggregates.png", dpi=130)
    plt.close(fig)
    written.append(out_dir / "aggregates.png")

    if curves_by_axis:
        fig, axes = plt.subplots(1, len(curves_by_axis), figsize=(6.5 * len(curves_by_axis), 4.5), squeeze=False)
        for ax, (axis, on_axis) in zip(axes[0], curves_by_axis.items(), strict=True):
            curve_panel(ax, on_axis, axis)
            ax.set_title(f"against {CURVE_AXES[axis]}", fontsize=9)
        fig.suptitle(
            f"{cfg.name}: held-out evaluation reward (mean, {cfg.confidence:.0%} bootstrap CI over seeds)", fontsize=9
        )
        fig.tight_layout()
        fig.savefig(out_dir / "fig2_axes.png", dpi=120)
        plt.close(fig)
        written.append(out_dir / "fig2_axes.png")

    if cfg.plateau_window is not None:
        written.append(
            plot_plateaus([p for p in learned if p.kind == "learning"], colors, cfg, out_dir / "plateaus.png")
        )
    trajectories = out_dir / "trajectories"
    trajectories.mkdir(exist_ok=True)
    for p in policies:
        seed = f", seed {p.seeds[0]}" if p.kind != "baseline" else ""
        written.append(
            plot_trajectory(
                p.trajectory,
                trajectories / f"{p.id}.png",
                title=f"{p.label}{seed}: held-out episode 0 (seed {cfg.eval_seed})",
            )
        )
    return written


def plot_plateaus(learned: list[Policy], colors: dict[str, Any], cfg: Fig2Config, path: Path) -> Path:
    """Every run's evaluation curve, one panel per learning policy, its last two plateau windows
    marked: the evidence that a run flattened (or that its budget ran out first)."""
    import matplotlib.pyplot as plt

    columns = min(4, len(learned))
    rows = -(-len(learned) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.2 * rows), squeeze=False)
    window = cfg.plateau_window or 1
    for ax, policy in zip(axes.flat, learned):
        for i, run in enumerate(policy.runs):
            x, y = np.asarray(run["curve_frames"]), np.asarray(run["eval_reward"])
            marker = "o" if run["stopped"] == "plateau" else "x"
            shade = 0.35 + 0.65 * i / max(1, len(policy.runs) - 1)
            ax.plot(x, y, color=colors[policy.id], alpha=shade, lw=1, label=f"s{run['seed']}: {run['stopped']}")
            if len(y) >= 2 * window:
                ax.plot(x[-window:], y[-window:], marker, color=colors[policy.id], alpha=shade, ms=4)
                ax.plot(x[-2 * window : -window], y[-2 * window : -window], ".", color="k", ms=3)
        reached = sum(run["stopped"] == "plateau" for run in policy.runs)
        ax.set_title(f"{policy.label}: plateau on {reached}/{len(policy.runs)} runs", fontsize=9)
        ax.set_xlabel("environment frames", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(learned) :]:
        ax.axis("off")
    fig.suptitle(
        f"{cfg.name}: held-out evaluation reward of every run; plateau = the mean of the last {window} evaluations "
        f"(coloured) exceeds the mean of the {window} before (black) by < {cfg.plateau_tolerance:g}, and their "
        f"standard deviation is < {cfg.plateau_tolerance:g}",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
