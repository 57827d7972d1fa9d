"""Train an agent on the UAV–BLS simulator: ``python -m uavbls.train algo=sac_pp env.n_sensors=20``.

The pipeline, top to bottom: config → env → agent → collector (→ replay buffer → loss →
optimizers → target update, inside ``agent.learn``) → logger and checkpoints → evaluation and
plots. It returns the final evaluation objective, so Hydra sweepers can optimise it.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from uavbls.builders import make_agent, make_collector, make_env, resolve_choices, resolve_device, seed_everything
from uavbls.checkpoint import save_checkpoint
from uavbls.config import register_configs, to_config
from uavbls.envs import ConfigError
from uavbls.evaluation import evaluate
from uavbls.loggers import RunLogger, read_metrics
from uavbls.plots import plot_training_curve, plot_trajectory

register_configs()


def resolved_config(cfg: DictConfig, choices) -> DictConfig:
    """The composed config with every ``auto`` replaced by what was used (saved and logged)."""
    resolved = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    resolved.model.actor = choices.actor
    resolved.replay.kind = choices.replay
    return resolved


def run(cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    # ---- config: typed and validated before anything is built
    config = to_config(cfg)
    choices = resolve_choices(config)
    device = resolve_device(config.device)
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    seed_everything(config.seed)
    saved_cfg = resolved_config(cfg, choices)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(saved_cfg))

    # ---- env, agent, collector
    env = make_env(config, choices, batch_size=config.train.n_envs, device=device, seed=config.seed)
    eval_env = make_env(config, choices, batch_size=config.eval.episodes, device=device, seed=config.seed)
    eval_seed = config.seed + config.eval.seed_offset
    agent = make_agent(config, choices, env, device)
    collector = make_collector(config, env, agent, device)

    # ---- logger and checkpoints
    algo_name = config.algo.name
    group = config.logger.group or f"{algo_name}-n{config.env.n_sensors}"
    logger = RunLogger(
        config.logger,
        run_dir,
        config=OmegaConf.to_container(saved_cfg),  # type: ignore[arg-type]
        group=group,
        name=config.run_name or f"{algo_name}-s{config.seed}",
    )
    checkpoint_dir = run_dir / "checkpoints"
    checkpoint_dir.mkdir(exist_ok=True)
    config_yaml = OmegaConf.to_yaml(saved_cfg)

    def checkpoint(name: str, objective: float | None) -> None:
        save_checkpoint(checkpoint_dir / name, {"agent": agent.state_dict(), "config_yaml": config_yaml, "eval_objective": objective})

    # ---- training loop
    train_cfg = config.train
    best_objective, last_eval, last_episode_reward = -float("inf"), {}, float("nan")
    next_eval, next_checkpoint = train_cfg.eval_every_frames, train_cfg.checkpoint_every_frames
    start = time.perf_counter()
    bar = tqdm(total=train_cfg.total_frames, disable=not train_cfg.progress, unit="frame", dynamic_ncols=True, file=sys.stdout)
    for batch in collector:
        learn_metrics = agent.learn(batch)
        done = batch["next", "done"].squeeze(-1)
        metrics = {f"train/{key}": value.item() for key, value in learn_metrics.items()}
        if done.any():
            last_episode_reward = batch["next", "episode_reward"][done].mean().item()
            metrics["train/episode_reward"] = last_episode_reward
        elapsed = time.perf_counter() - start
        metrics["time/fps"] = agent.frames / elapsed
        metrics["time/elapsed_s"] = elapsed
        metrics["train/updates"] = agent.updates
        if agent.frames >= next_eval or agent.frames >= train_cfg.total_frames:
            next_eval += train_cfg.eval_every_frames
            last_eval, _, _ = evaluate(eval_env, agent.eval_policy, seed=eval_seed)
            metrics.update(last_eval)
            if last_eval["eval/episode_reward"] > best_objective:
                best_objective = last_eval["eval/episode_reward"]
                checkpoint("best.pt", best_objective)
        logger.log(metrics, step=agent.frames)
        if agent.frames >= next_checkpoint:
            next_checkpoint += train_cfg.checkpoint_every_frames
            checkpoint("latest.pt", last_eval.get("eval/episode_reward"))
        bar.update(batch.numel())
        bar.set_postfix(
            fps=f"{metrics['time/fps']:.0f}",
            ep_reward=f"{last_episode_reward:.1f}",
            data_Mbit=f"{last_eval.get('eval/data_bits', float('nan')) / 1e6:.1f}",
            energy_kJ=f"{last_eval.get('eval/energy_J', float('nan')) / 1e3:.1f}",
            fairness=f"{last_eval.get('eval/fairness', float('nan')):.2f}",
        )
        if agent.frames >= train_cfg.total_frames:
            break
    bar.close()
    collector.shutdown()
    checkpoint("latest.pt", last_eval.get("eval/episode_reward"))

    # ---- final evaluation (against a random policy on the same episodes), summary and plots
    summary, per_episode, trajectory = evaluate(eval_env, agent.eval_policy, seed=eval_seed)
    random_summary, _, _ = evaluate(eval_env, None, seed=eval_seed)
    result = {
        "algo": algo_name,
        "actor": choices.actor,
        "replay": choices.replay,
        "seed": config.seed,
        "eval_seed": eval_seed,
        "frames": agent.frames,
        "updates": agent.updates,
        "wall_time_s": time.perf_counter() - start,
        "device": str(device),
        "metrics": summary,
        "random_policy_metrics": random_summary,
        "per_episode": per_episode,
        "trajectory": trajectory,
    }
    (run_dir / "eval_summary.json").write_text(json.dumps(result, indent=1))
    if train_cfg.plots:
        plots = run_dir / "plots"
        plots.mkdir(exist_ok=True)
        plot_training_curve(read_metrics(run_dir), plots / "training_curve.png", title=f"{algo_name} (seed {config.seed})")
        plot_trajectory(trajectory, plots / "trajectory.png", title=f"{algo_name}: eval episode 0")
        logger.log_image("eval/trajectory", plots / "trajectory.png", step=agent.frames)
    logger.close()
    print_summary(result, run_dir)
    return result


def print_summary(result: dict[str, Any], run_dir: Path) -> None:
    m, r = result["metrics"], result["random_policy_metrics"]
    rows = [
        ("episode reward", "eval/episode_reward", 1.0, ""),
        ("data collected", "eval/data_bits", 1e-6, "Mbit"),
        ("UAV energy", "eval/energy_J", 1e-3, "kJ"),
        ("fairness", "eval/fairness", 1.0, ""),
    ]
    print(f"\n{result['algo']} (actor={result['actor']}, replay={result['replay']}), seed {result['seed']}: "
          f"{result['frames']} frames, {result['updates']} updates in {result['wall_time_s']:.0f} s on {result['device']}")
    print(f"  {'metric (per episode)':<22}{'trained':>14}{'random policy':>16}")
    for label, key, scale, unit in rows:
        print(f"  {label + (' [' + unit + ']' if unit else ''):<22}{m[key] * scale:>10.2f} ±{m[key + '_std'] * scale:<5.1f}{r[key] * scale:>12.2f}")
    print(f"Run folder: {run_dir}")
    print(f"  metrics: {run_dir / 'metrics.jsonl'}   summary: {run_dir / 'eval_summary.json'}")
    print(f"  plots:   {run_dir / 'plots'}   checkpoints: {run_dir / 'checkpoints'}")


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        result = run(cfg, run_dir)
    except ConfigError as error:
        print(f"Invalid configuration: {error}", file=sys.stderr)
        sys.exit(2)
    return float(result["metrics"]["eval/episode_reward"])


if __name__ == "__main__":
    main()
