"""Train an agent on the UAV–BLS simulator: ``python -m uavbls.train algo=sac_pp env.n_sensors=20``.

The pipeline, top to bottom: config → env → agent → collector (→ replay buffer → loss →
optimizers → target update, inside ``agent.learn``) → logger and checkpoints → evaluation and
plots. ``main`` returns the final evaluation objective, so Hydra sweepers can optimise it.
``resume=<run_dir>`` continues a killed run from its last checkpoint.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from uavbls.algos import OffPolicyAlgorithm
from uavbls.builders import (
    Choices,
    load_run_config,
    make_agent,
    make_collector,
    make_env,
    resolve_choices,
    resolve_device,
    seed_everything,
)
from uavbls.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_replay,
    restore_rng_state,
    rng_state,
    save_checkpoint,
    save_replay,
)
from uavbls.config import register_configs, to_config
from uavbls.envs import ConfigError
from uavbls.evaluation import evaluate
from uavbls.loggers import RunLogger, read_metrics, truncate_metrics
from uavbls.plots import plot_training_curve, plot_trajectory

register_configs()


class NonFiniteError(RuntimeError):
    """A loss or parameter became NaN or infinite; the message names the step and the term."""


def resolved_config(cfg: DictConfig, choices: Choices) -> DictConfig:
    """The composed config with every ``auto`` replaced by what was used (saved and logged)."""
    resolved = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    assert isinstance(resolved, DictConfig)
    resolved.model.actor = choices.actor
    if choices.replay != "none":  # on-policy algorithms keep "auto": they have no buffer to name
        resolved.replay.kind = choices.replay
    resolved.resume = None
    return resolved


def check_finite(metrics: dict[str, float], agent, frames: int) -> None:
    for key, value in metrics.items():
        if not math.isfinite(value):
            raise NonFiniteError(f"{key} = {value} at frame {frames} (update {agent.updates})")
    named = list(agent.loss_module.named_parameters())
    finite = torch.stack([torch.isfinite(p).all() for _, p in named])
    if not bool(finite.all()):  # one host sync per batch; the name is looked up only on failure
        name = named[int((~finite).nonzero()[0])][0]
        raise NonFiniteError(f"parameter {name} is not finite at frame {frames} (update {agent.updates})")


def run(cfg: DictConfig, run_dir: Path, *, resume: bool = False) -> dict[str, Any]:
    # ---- config: typed and validated before anything is built
    config = to_config(cfg)
    choices = resolve_choices(config)
    device = resolve_device(config.device)
    if config.threads is not None:
        torch.set_num_threads(config.threads)
    seed_everything(config.seed)
    saved_cfg = resolved_config(cfg, choices)
    config_yaml = OmegaConf.to_yaml(saved_cfg)
    if not resume:
        (run_dir / "config.yaml").write_text(config_yaml)

    # ---- env, agent, and the state of an interrupted run
    env = make_env(config, choices, batch_size=config.train.n_envs, device=device, seed=config.seed)
    eval_env = make_env(config, choices, batch_size=config.eval.episodes, device=device, seed=config.seed)
    eval_seed = config.seed + config.eval.seed_offset
    agent = make_agent(config, choices, env, device)
    checkpoint_dir = run_dir / "checkpoints"
    checkpoint_dir.mkdir(exist_ok=True)
    replay_buffer = agent.buffer if isinstance(agent, OffPolicyAlgorithm) and config.train.checkpoint_replay else None
    best_objective, run_id = -float("inf"), None
    if resume:
        state = load_checkpoint(checkpoint_dir / "latest.pt", map_location=device)
        agent.load_state_dict(state["agent"])
        if replay_buffer is not None:
            load_replay(replay_buffer, checkpoint_dir / "replay")
        best_objective, run_id = state["best_objective"], state["logger_run_id"]
        truncate_metrics(run_dir, after_step=agent.frames)
        print(f"Resuming {run_dir} at frame {agent.frames} (update {agent.updates})")
    collector = make_collector(config, env, agent, device)
    if resume:  # after building the collector, which runs the policy once to learn its outputs
        restore_rng_state(state["rng"], env.base_env._generator)

    # ---- logger and checkpoints
    algo_name = config.algo.name
    logger = RunLogger(
        config.logger,
        run_dir,
        config=OmegaConf.to_container(saved_cfg),  # type: ignore[arg-type]
        group=config.logger.group or f"{algo_name}-n{config.env.n_sensors}",
        name=config.run_name or f"{algo_name}-s{config.seed}",
        run_id=run_id,
    )

    def checkpoint(name: str, objective: float | None, *, with_replay: bool = False) -> None:
        if with_replay and replay_buffer is not None:  # the buffer first: latest.pt must never point past it
            save_replay(replay_buffer, checkpoint_dir / "replay")
        save_checkpoint(
            checkpoint_dir / name,
            {
                "agent": agent.state_dict(),
                "config_yaml": config_yaml,
                "eval_objective": objective,
                "best_objective": best_objective,
                "rng": rng_state(env.base_env._generator),
                "logger_run_id": logger.run_id,
            },
        )

    # ---- training loop
    train_cfg = config.train
    last_eval: dict[str, float] = {}
    last_episode_reward = float("nan")
    next_eval = (agent.frames // train_cfg.eval_every_frames + 1) * train_cfg.eval_every_frames
    next_checkpoint = (agent.frames // train_cfg.checkpoint_every_frames + 1) * train_cfg.checkpoint_every_frames
    start, start_frames = time.perf_counter(), agent.frames
    bar = tqdm(
        total=train_cfg.total_frames,
        initial=agent.frames,
        disable=not train_cfg.progress,
        unit="frame",
        dynamic_ncols=True,
        file=sys.stdout,
    )
    try:
        # A resumed run whose training had already finished goes straight to its final evaluation.
        for batch in collector if agent.frames < train_cfg.total_frames else []:
            learn_metrics = agent.learn(batch)
            done = batch["next", "done"].squeeze(-1)
            metrics = {f"train/{key}": value.item() for key, value in learn_metrics.items()}
            check_finite(metrics, agent, agent.frames)
            if done.any():
                last_episode_reward = batch["next", "episode_reward"][done].mean().item()
                metrics["train/episode_reward"] = last_episode_reward
            elapsed = time.perf_counter() - start
            metrics["time/fps"] = (agent.frames - start_frames) / elapsed
            metrics["time/elapsed_s"] = elapsed
            metrics["train/updates"] = agent.updates
            finished = agent.frames >= train_cfg.total_frames
            if agent.frames >= next_eval or finished:
                next_eval += train_cfg.eval_every_frames
                last_eval, _, _ = evaluate(eval_env, agent.eval_policy, seed=eval_seed)
                metrics.update(last_eval)
                if last_eval["eval/episode_reward"] > best_objective:
                    best_objective = last_eval["eval/episode_reward"]
                    checkpoint("best.pt", best_objective)
            logger.log(metrics, step=agent.frames)
            # Resumable checkpoints are taken where every env just ended its episode (the envs run
            # in lockstep with a fixed horizon), so a resumed run restarts from fresh episodes
            # exactly as the uninterrupted run does.
            if agent.frames >= next_checkpoint and bool(done[..., -1].all()):
                next_checkpoint = (
                    agent.frames // train_cfg.checkpoint_every_frames + 1
                ) * train_cfg.checkpoint_every_frames
                checkpoint("latest.pt", last_eval.get("eval/episode_reward"), with_replay=True)
            bar.update(batch.numel())
            bar.set_postfix(
                fps=f"{metrics['time/fps']:.0f}",
                ep_reward=f"{last_episode_reward:.1f}",
                data_Mbit=f"{last_eval.get('eval/data_bits', float('nan')) / 1e6:.1f}",
                energy_kJ=f"{last_eval.get('eval/energy_J', float('nan')) / 1e3:.1f}",
                fairness=f"{last_eval.get('eval/fairness', float('nan')):.2f}",
            )
            if finished:
                break
    except NonFiniteError:
        checkpoint("diagnostic_nonfinite.pt", None)  # latest.pt keeps the last good state
        logger.close()
        raise
    finally:
        bar.close()
        collector.shutdown()
    checkpoint("latest.pt", last_eval.get("eval/episode_reward"), with_replay=True)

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
        plot_training_curve(
            read_metrics(run_dir), plots / "training_curve.png", title=f"{algo_name} (seed {config.seed})"
        )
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
    print(
        f"\n{result['algo']} (actor={result['actor']}, replay={result['replay']}), seed {result['seed']}: "
        f"{result['frames']} frames, {result['updates']} updates in {result['wall_time_s']:.0f} s on {result['device']}"
    )
    print(f"  {'metric (per episode)':<22}{'trained':>14}{'random policy':>16}")
    for label, key, scale, unit in rows:
        name = label + (f" [{unit}]" if unit else "")
        print(f"  {name:<22}{m[key] * scale:>10.2f} ±{m[key + '_std'] * scale:<5.1f}{r[key] * scale:>12.2f}")
    print(f"Run folder: {run_dir}")
    print(f"  metrics: {run_dir / 'metrics.jsonl'}   summary: {run_dir / 'eval_summary.json'}")
    print(f"  plots:   {run_dir / 'plots'}   checkpoints: {run_dir / 'checkpoints'}")


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    try:
        if cfg.resume:
            # The run continues in its own folder with its own config; other overrides are ignored.
            run_dir = Path(cfg.resume)
            result = run(load_run_config(run_dir), run_dir, resume=True)
        else:
            result = run(cfg, Path(HydraConfig.get().runtime.output_dir))
    except (ConfigError, CheckpointError, NonFiniteError) as error:
        if isinstance(error, NonFiniteError):
            message = (
                f"Training stopped: non-finite {error}. The last good checkpoint is checkpoints/latest.pt; "
                "the state at the failure is checkpoints/diagnostic_nonfinite.pt."
            )
        else:
            message = f"Invalid configuration: {error}"
        print(message, file=sys.stderr)
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            raise  # the launcher marks this job failed and the sweep's other jobs carry on
        sys.exit(3 if isinstance(error, NonFiniteError) else 2)
    return float(result["metrics"]["eval/episode_reward"])


if __name__ == "__main__":
    main()
