"""The project's wandb workspace as code: the paper's Fig. 2 panels for every algorithm group.

    pip install -e ".[dashboard]"
    python -m uavbls.dashboard --entity ENTITY [--project uavbls] [--dry-run]

Runs are grouped by their wandb group (``logger.group``, by default ``<algo>-n<sensors>``), so
each line and bar is one algorithm's seeds: the mean with its standard error. ``--dry-run`` prints
the workspace's view as JSON and saves nothing (no account or network needed); without it the
workspace is saved to W&B and its URL printed.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

# The paper's Fig. 2: (panel title, metric the training loop logs at each evaluation).
FIG2_PANELS: tuple[tuple[str, str], ...] = (
    ("(a) episode reward (held-out evaluation)", "eval/episode_reward"),
    ("(b) data collected per episode (bit)", "eval/data_bits"),
    ("(c) UAV energy per episode (J)", "eval/energy_J"),
    ("(d) Jain fairness", "eval/fairness"),
)
# Training health: the losses of each family (off-policy: SAC/TQC/TD3 keys; PPO's own) and speed.
TRAINING_PANELS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("training episode reward", ("train/episode_reward",)),
    ("actor and critic losses (SAC, SAC-PP, TQC, TD3)", ("train/loss_actor", "train/loss_qvalue")),
    ("entropy temperature α (SAC family)", ("train/alpha",)),
    ("PPO losses", ("train/loss_objective", "train/loss_critic")),
    ("frames per second", ("time/fps",)),
)
TRAJECTORY_KEY = "eval/trajectory"  # the final evaluation's trajectory image


def build_workspace(entity: str, project: str, name: str = "uavbls: Fig. 2") -> Any:
    """The workspace object (``wandb_workspaces.workspaces.Workspace``); nothing is sent."""
    import wandb_workspaces.reports.v2 as wr
    import wandb_workspaces.workspaces as ws

    def curve(title: str, metrics: tuple[str, ...]) -> Any:
        return wr.LinePlot(
            title=title,
            x="Step",
            y=list(metrics),
            title_x="env frames",
            groupby_aggfunc="mean",
            groupby_rangefunc="stderr",
        )

    fig2 = [curve(title, (metric,)) for title, metric in FIG2_PANELS]
    finals: list[Any] = [
        wr.BarPlot(title=f"final {title}", metrics=[metric], groupby_aggfunc="mean", groupby_rangefunc="stderr")
        for title, metric in FIG2_PANELS
    ]
    return ws.Workspace(
        entity=entity,
        project=project,
        name=name,
        sections=[
            ws.Section(name="Fig. 2: learning curves per algorithm", panels=fig2, is_open=True),
            ws.Section(name="Fig. 2: final values per algorithm (mean ± s.e. over seeds)", panels=finals, is_open=True),
            ws.Section(
                name="Trajectories", panels=[wr.MediaBrowser(title="eval episode 0", media_keys=[TRAJECTORY_KEY])]
            ),
            ws.Section(name="Training", panels=[curve(title, metrics) for title, metrics in TRAINING_PANELS]),
        ],
        runset_settings=ws.RunsetSettings(groupby=[ws.Metric("Group")]),
    )


def panel_metrics(workspace: Any) -> set[str]:
    """Every metric a panel of ``workspace`` plots."""
    names: set[str] = set()
    for section in workspace.sections:
        for panel in section.panels:
            for attribute in ("y", "metrics", "media_keys"):
                names.update(str(m) for m in getattr(panel, attribute, None) or [])
    return names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m uavbls.dashboard", description=__doc__.splitlines()[0])
    parser.add_argument("--entity", required=True, help="the W&B entity (user or team) that owns the project")
    parser.add_argument("--project", default="uavbls", help="the W&B project the runs log to (logger.project)")
    parser.add_argument("--name", default="uavbls: Fig. 2", help="the workspace's name")
    parser.add_argument("--dry-run", action="store_true", help="print the view as JSON; save nothing")
    args = parser.parse_args(argv)
    try:
        workspace = build_workspace(args.entity, args.project, args.name)
    except ImportError:
        print('uavbls.dashboard needs wandb-workspaces: pip install -e ".[dashboard]"', file=sys.stderr)
        return 2
    if args.dry_run:
        print(workspace._to_model().model_dump_json(by_alias=True, exclude_none=True, indent=1))
        return 0
    saved = workspace.save()
    print(f"saved the workspace: {saved.url}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
