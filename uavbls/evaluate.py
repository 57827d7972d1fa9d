"""The CLI that re-evaluates a trained run from its folder (the library is ``uavbls.policies.scoring``): ``python -m uavbls.evaluate run_dir=outputs/... [episodes=16 seed=7]``.

Rebuilds the env and agent from the run's ``config.yaml``, loads a checkpoint (``best`` by
default) with ``weights_only=True``, and evaluates the deterministic policy on held-out episode
seeds. By default these differ from the seeds the ``best`` checkpoint was selected on, so the estimate is not
biased by that selection. Writes ``<run_dir>/evaluation/eval_summary.json`` (the same layout as
training's) and the trajectory plot.

Zero-shot transfer: ``env.*`` overrides evaluate the policy on another scenario, e.g.
``python -m uavbls.evaluate run_dir=... env.n_sensors=40 env.layout=resample``, writing to
``<run_dir>/evaluation_<what changed>/``. A different number of sensors needs networks that do not
depend on it (``model.actor=performer model.tokens=sensors model.critic=set``); any other policy is
refused with the reason (docs/generalisation.md).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from uavbls.algos import get_algorithm
from uavbls.config.schema import Config, EvaluateConfig, to_config
from uavbls.config.schemas import register_configs
from uavbls.config.validation import ConfigError, first_line
from uavbls.models.networks import sensor_count_dependence
from uavbls.policies.scoring import evaluate, format_summary, reference_summaries, reward_upper_bound, run_summary
from uavbls.training.builders import load_run_config, make_agent, make_env, resolve_choices, resolve_device
from uavbls.training.checkpoint import CheckpointError, load_checkpoint, manifest_path
from uavbls.training.plots import plot_trajectory

register_configs()


def checkpoint_path(run_dir: Path, name: str) -> Path:
    """``best`` / ``latest`` name the run's own checkpoints; anything else is a manifest's path."""
    return manifest_path(run_dir / "checkpoints", name) if name in ("best", "latest") else Path(name)


def check_compatible(run_config: Config, actor_kind: str, checkpoint: dict[str, Any], path: Path) -> None:
    """Refuse a checkpoint trained on another environment than the one evaluated, unless its
    networks do not depend on what differs (a sensor-token policy at another number of sensors)."""
    trained = OmegaConf.create(checkpoint["config_yaml"])
    if trained.algo.name != run_config.algo.name:
        raise CheckpointError(
            f"{path} was trained with algo={trained.algo.name}, but the run config has algo={run_config.algo.name}"
        )
    here = OmegaConf.structured(run_config.env)
    if trained.env.n_sensors != here.n_sensors:
        if getattr(get_algorithm(run_config.algo.name), "multi_agent", False):
            reason = "a fleet learner's critics are multi-agent MLPs over the observations, whose width grows with N"
        else:
            reason = sensor_count_dependence(run_config.model, actor_kind)
        if reason is not None:
            raise CheckpointError(
                f"env.n_sensors={here.n_sensors} differs from env.n_sensors={trained.env.n_sensors} that {path} was "
                f"trained with, and this policy cannot transfer: {reason}"
            )
    trained_uavs = trained.env.get("n_uavs", 1)  # a run from before the fleet flew one UAV
    if trained_uavs != here.n_uavs:
        raise CheckpointError(
            f"env.n_uavs={here.n_uavs} differs from env.n_uavs={trained_uavs} that {path} was trained with, and "
            f"this run cannot transfer: its critics (and an MLP actor) read every UAV's observation at a fixed "
            f"width that grows with K; evaluate it at env.n_uavs={trained_uavs}"
        )
    for key in ("observation", "horizon_slots"):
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


def with_env_overrides(run_cfg: DictConfig, env_overrides: dict[str, Any]) -> Config:
    """The run's config with ``env_overrides`` (``{"env.n_sensors": 40, ...}``) applied, validated again."""
    for key, value in env_overrides.items():
        OmegaConf.update(run_cfg, key, value, merge=True)
    return to_config(run_cfg)


def evaluate_run(args: EvaluateConfig, env_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Evaluate a run's checkpoint, on the run's own scenario or on ``env_overrides`` of it."""
    run_dir = Path(args.run_dir)
    env_overrides = dict(env_overrides or {})
    config = with_env_overrides(load_run_config(run_dir), env_overrides)
    choices = resolve_choices(config)
    device = resolve_device(args.device)
    path = checkpoint_path(run_dir, args.checkpoint)
    state = load_checkpoint(path, map_location=device)
    check_compatible(config, choices.actor, state, path)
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
    _, per_episode, trajectory = evaluation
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
        reward_bound=reward_upper_bound(config.env, torch.tensor(evaluation[1]["generated_bits"])),
        references=reference_summaries(env, seed=seed, planner=args.planner),
        checkpoint=str(path),
        env_overrides=env_overrides,
    )
    # A transfer evaluation gets its own folder, named by what changed.
    slug = ",".join(
        f"{key.removeprefix('env.')}={f'{value:g}' if isinstance(value, float) else value}"
        for key, value in sorted(env_overrides.items())
    )
    out_dir = run_dir / ("evaluation" if not slug else f"evaluation_{slug}")
    out_dir.mkdir(exist_ok=True)
    (out_dir / "eval_summary.json").write_text(json.dumps(result, indent=1))
    plot_trajectory(trajectory, out_dir / "trajectory.png", title=f"{config.algo.name}: held-out episode (seed {seed})")
    episodes = len(next(iter(per_episode.values())))
    print(f"{config.algo.name} checkpoint {path}, evaluated on {episodes} held-out episodes (seed {seed}):")
    print(format_summary(result))
    print(f"Wrote {out_dir / 'eval_summary.json'} and {out_dir / 'trajectory.png'}")
    return result


@hydra.main(config_path="pkg://uavbls.conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    torch.set_grad_enabled(False)
    # Only the env.* keys typed on the command line change the run's scenario (cfg.env holds the
    # schema's defaults for the rest, which must not replace what the run was trained with).
    typed = [override.split("=", 1)[0].lstrip("+~") for override in HydraConfig.get().overrides.task]
    env_overrides = {key: OmegaConf.select(cfg, key) for key in typed if key.startswith("env.")}
    try:
        evaluate_run(to_config(cfg, EvaluateConfig), env_overrides)
    except (ConfigError, CheckpointError) as error:
        print(f"Cannot evaluate: {error}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
