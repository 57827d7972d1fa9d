"""Figures of a run: the training curve and one evaluation trajectory."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _pyplot():
    """matplotlib's pyplot on the file-only Agg backend, imported on first use: a run with
    ``train.plots=false`` never pays its second of import."""
    import matplotlib

    matplotlib.use("Agg")  # files only; no display on servers
    import matplotlib.pyplot as plt

    return plt


CURVE_PANELS = (
    ("train/episode_reward", "eval/episode_reward", "episode reward"),
    ("eval/data_bits", None, "data collected per episode [bit]"),
    ("eval/energy_J", None, "UAV energy per episode [J]"),
    ("eval/fairness", None, "Jain fairness at episode end"),
)


def _series(records: list[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    points = [(r["step"], r[key]) for r in records if isinstance(r.get(key), (int, float))]
    if not points:
        return np.empty(0), np.empty(0)
    steps, values = zip(*points)
    return np.asarray(steps), np.asarray(values)


# How the reference policies of ``uavbls.policies.scoring.reference_summaries`` are named on a plot.
LEVEL_LABELS = {"tour": "Tour", "greedy_full": "Greedy (P_max)", "random": "Random", "mpc": "MPC planner"}


def short_count(value: float, _position: object = None) -> str:
    """A step count as a tick label a reader can take in at a glance: 50k, 1.5M."""
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(value) >= scale:
            return f"{value / scale:.3g}{suffix}"
    return f"{value:.0f}"


def training_curve_figure(records: list[dict[str, Any]], title: str = "", levels: dict[str, float] | None = None):
    """The run's curves against environment steps, four panels; ``levels``: each reference
    policy's episode reward on the run's own evaluation episodes (``reference_summaries``), drawn
    across the reward panel so a reader sees at a glance which of them the run beat."""
    plt = _pyplot()
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    for ax, (key, second, label) in zip(axes.flat, CURVE_PANELS):
        for name, style in ((key, "-"), (second, "o-")):
            if name is None:
                continue
            steps, values = _series(records, name)
            if len(steps):
                ax.plot(
                    steps,
                    values,
                    "." if name.startswith("train/") else style,
                    label=name,
                    markersize=3,
                    alpha=0.5 if name.startswith("train/") else 1.0,
                )
        if key == "train/episode_reward":
            for i, (policy, reward) in enumerate(sorted((levels or {}).items(), key=lambda item: -item[1])):
                ax.axhline(
                    reward,
                    color="0.35",
                    linestyle=("--", ":", "-.", (0, (5, 1, 1, 1)))[i % 4],
                    linewidth=1,
                    label=f"{LEVEL_LABELS.get(policy, policy)} {reward:+.1f}",
                )
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if second is not None:
            ax.legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("environment steps")
        ax.xaxis.set_major_locator(MaxNLocator(nbins=5))
        ax.xaxis.set_major_formatter(FuncFormatter(short_count))
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_training_curve(
    records: list[dict[str, Any]], path: Path, title: str = "", levels: dict[str, float] | None = None
) -> Path:
    """:func:`training_curve_figure`, saved to ``path``."""
    plt = _pyplot()
    fig = training_curve_figure(records, title, levels)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_trajectory(trajectory: dict[str, Any], path: Path, title: str = "") -> Path:
    """UAV path over the sensor map, coloured by transmit power; sensors sized by collected data.
    A fleet's record (positions (T+1, K, 2), powers (T, K)) draws one path per UAV."""
    positions = np.asarray(trajectory["uav_position_m"])
    power = np.asarray(trajectory["tx_power_W"])
    positions = positions.reshape(positions.shape[0], -1, 2)  # (T+1, K, 2), K = 1 for one UAV
    power = power.reshape(power.shape[0], -1)
    sensors = np.asarray(trajectory["sensor_position_m"])
    collected = np.asarray(trajectory["collected_bits_per_sensor"])
    area_x, area_y = trajectory["area_m"]
    plt = _pyplot()
    from matplotlib.collections import LineCollection

    fig, ax = plt.subplots(figsize=(6.5, 6))
    styles = ("solid", "dashed", "dotted", "dashdot")
    for k in range(positions.shape[1]):
        segments = np.stack([positions[:-1, k], positions[1:, k]], axis=1)
        lines = LineCollection(list(segments), cmap="plasma", linewidths=2, linestyles=styles[k % len(styles)])
        lines.set_array(power[:, k])
        lines.set_clim(*trajectory.get("tx_power_range_W", (power.min(), power.max())))  # same scale for every policy
        ax.add_collection(lines)
    fig.colorbar(lines, ax=ax, label="UAV transmit power [W]")
    sizes = 20 + 380 * collected / max(collected.max(), 1.0)
    ax.scatter(
        sensors[:, 0],
        sensors[:, 1],
        s=sizes,
        c="tab:green",
        alpha=0.6,
        edgecolors="k",
        label="BLS (size ∝ data collected)",
    )
    horizontal = float(np.sqrt(max(trajectory["coverage_m"] ** 2 - trajectory["altitude_m"] ** 2, 0.0)))
    for k in range(positions.shape[1]):
        first = k == 0  # one legend entry per kind
        ax.plot(*positions[0, k], "k^", markersize=10, label="start" if first else None)
        ax.plot(*positions[-1, k], "ks", markersize=8, label="end" if first else None)
        ax.add_patch(
            plt.Circle(
                positions[-1, k],
                horizontal,
                fill=False,
                ls="--",
                color="gray",
                label="coverage at end" if first else None,
            )
        )
    ax.set_xlim(0, area_x)
    ax.set_ylim(0, area_y)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(title or f"data {collected.sum() / 1e6:.1f} Mbit")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
