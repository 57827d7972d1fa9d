"""The CLI that re-evaluates a trained run from its folder (the library is ``uavbls.scoring``): ``python -m uavbls.evaluate run_dir=outputs/... [episodes=16 seed=7]``.

Rebuilds the env and agent from the run's ``config.yaml``, loads a checkpoint (``best`` by
default) with ``weights_only=True``, and evaluates the deterministic policy on held-out episode
seeds. By default these differ from the seeds the ``best`` checkpoint was selected on, so the estimate is not
biased by that selection. Writes ``<run_dir>/evaluation/eval_summary.json`` (the same layout as
training's) and the trajectory plot.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from uavbls.builders import load_run_config, make_agent, make_env, resolve_choices, resolve_device
from uavbls.checkpoint import CheckpointError, load_checkpoint, manifest_path
from uavbls.config import Config, EvaluateConfig, to_config
from uavbls.plots import plot_trajectory
from uavbls.schemas import register_configs
from uavbls.scoring import evaluate, reference_summaries, run_summary
from uavbls.validation import ConfigError, first_line

register_configs()


def checkpoint_path(run_dir: Path, name: str) -> Path:
    """``best`` / ``latest`` name the run's own checkpoints; anything else is a manifest's path."""
    return manifest_path(run_dir / "checkpoints", name) if name in ("best", "latest") else Path(name)


def check_compatible(run_config: Config, checkpoint: dict[str, Any], path: Path) -> None:
    """Refuse a checkpoint trained on another environment than the run folder describes."""
    trained = OmegaConf.create(checkpoint["config_yaml"])
    if trained.algo.name != run_config.algo.name:
        raise CheckpointError(
            f"{path} was trained with algo={trained.algo.name}, but the run config has algo={run_config.algo.name}"
        )
    here = OmegaConf.structured(run_config.env)
    for key in ("n_sensors", "observation", "horizon_slots"):
        if trained.env[key] != here[key]:
            raise CheckpointError(
                f"{path} was trained with env.{key}={trained.env[key]!r} but the run config has env.{key}={here[key]!r}; "
                "evaluate it with the config it was trained with"
            )
    for key in ("actor", "tokens", "history"):
        if trained.model[key] != getattr(run_config.model, key):
            raise CheckpointError(
                f"{path} was trained with model.{key}={trained.model[key]!r}, not {getattr(run_config.model, key)!r}"
            )


def evaluate_run(args: EvaluateConfig) -> dict[str, Any]:
    run_dir = Path(args.run_dir)
    config = to_config(load_run_config(run_dir))
    choices = resolve_choices(config)
    device = resolve_device(args.device)
    path = checkpoint_path(run_dir, args.checkpoint)
    state = load_checkpoint(path, map_location=device)
    check_compatible(config, state, path)
    env = make_env(config, choices, batch_size=args.episodes, device=device, seed=config.seed)
    agent = make_agent(config, choices, env, device)
    try:
        agent.load_state_dict(state["agent"])
    except (RuntimeError, KeyError) as error:
        raise CheckpointError(
            f"{path} does not fit the networks of {run_dir / 'config.yaml'}: {first_line(error)}"
        ) from None
    seed = args.seed if args.seed is not None else config.seed + 2 * config.eval.seed_offset
    evaluation = evaluate(env, agent.eval_policy, seed=seed)
    summary, _, trajectory = evaluation
    result = run_summary(
        algo=config.algo.name,
        actor=choices.actor,
        replay=choices.replay,
        seed=config.seed,
        eval_seed=seed,
        frames=agent.frames,
        updates=agent.updates,
        device=str(device),
        evaluation=evaluation,
        references=reference_summaries(env, seed=seed),
        checkpoint=str(path),
    )
    out_dir = run_dir / "evaluation"
    out_dir.mkdir(exist_ok=True)
    (out_dir / "eval_summary.json").write_text(json.dumps(result, indent=1))
    plot_trajectory(trajectory, out_dir / "trajectory.png", title=f"{config.algo.name}: held-out episode (seed {seed})")
    print(
        json.dumps(
            {
                "checkpoint": str(path),
                "eval_seed": seed,
                **{k: v for k, v in summary.items() if not k.endswith("_std")},
            },
            indent=1,
        )
    )
    print(f"Wrote {out_dir / 'eval_summary.json'} and {out_dir / 'trajectory.png'}")
    return result


@hydra.main(config_path="../conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    torch.set_grad_enabled(False)
    try:
        evaluate_run(to_config(cfg, EvaluateConfig))
    except (ConfigError, CheckpointError) as error:
        print(f"Cannot evaluate: {error}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
