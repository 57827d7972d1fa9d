"""The training loop (``Training``) that ``python -m uavbls.train`` runs.

The pipeline, top to bottom: config → env → agent → collector (→ replay buffer → loss →
optimizers → target update, inside ``agent.learn``) → logger and checkpoints → evaluation and
plots. ``resume=True`` continues a killed or interrupted run from its last checkpoint.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tqdm import tqdm

from uavbls.config.schema import to_config
from uavbls.config.schemas import register_configs
from uavbls.config.validation import ConfigError, first_line
from uavbls.envs import unwrap
from uavbls.policies.scoring import (
    evaluate,
    format_summary,
    reference_summaries,
    reward_upper_bound,
    run_summary,
    team_value,
)
from uavbls.training.builders import (
    Choices,
    check_memory,
    make_agent,
    make_collector,
    make_env,
    resolve_choices,
    resolve_device,
    seed_everything,
)
from uavbls.training.checkpoint import (
    CheckpointError,
    has_checkpoint,
    load_checkpoint,
    load_replay,
    manifest_path,
    restore_rng_state,
    rng_state,
    save_checkpoint,
)
from uavbls.training.hooks import TrainingHook
from uavbls.training.loggers import RunLogger, read_metrics, truncate_metrics
from uavbls.training.plateau import plateau_reached
from uavbls.training.plots import plot_training_curve, plot_trajectory
from uavbls.training.warmup import demonstrate

register_configs()
# conf/config.yaml's hydra.run.dir: the folder of the run being resumed, else a new one.
OmegaConf.register_new_resolver("uavbls_run_dir", lambda resume, new: resume or new, replace=True)

# What a finished or started run leaves in its folder; a new run refuses a folder holding any.
RUN_ARTIFACTS = (
    "config.yaml",
    "overrides.yaml",
    "metrics.jsonl",
    "csv",
    "tensorboard",
    "checkpoints",
    "eval_summary.json",
    "plots",
    "evaluation",
    "wandb",
)


class NonFiniteError(RuntimeError):
    """A loss or parameter became NaN or infinite; the message names the step and the term."""


class Interrupted(Exception):
    """SIGINT or SIGTERM stopped training after a checkpoint was saved."""

    def __init__(self, signum: int, frames: int):
        super().__init__(signal.Signals(signum).name)
        self.signum, self.frames = signum, frames


def resolved_config(cfg: DictConfig, choices: Choices) -> DictConfig:
    """The composed config with every ``auto`` replaced by what was used (saved and logged)."""
    resolved = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    assert isinstance(resolved, DictConfig)
    resolved.model.actor = choices.actor
    if choices.algorithm.uses_replay:  # on-policy algorithms keep "auto": they have no buffer to name
        resolved.replay.kind = choices.replay
    resolved.resume = None
    resolved.overwrite = False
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


def prepare_run_dir(run_dir: Path, *, resume: bool, overwrite: bool) -> None:
    """Refuse a folder that holds another run (unless resuming it or told to overwrite it), and
    one that cannot be written, before anything is trained."""
    held = [name for name in RUN_ARTIFACTS if (run_dir / name).is_file() or any((run_dir / name).glob("*"))]
    if not resume and held:
        if not overwrite:
            raise ConfigError(
                f"hydra.run.dir={str(run_dir)!r} is invalid: it already holds a run ({', '.join(held)}); "
                f"continue it with resume={run_dir}, train into another folder, or pass overwrite=true to replace it"
            )
        for name in held:
            path = run_dir / name
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    for folder in (run_dir, run_dir / "checkpoints"):
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write_probe"
        try:
            probe.write_text("")
            probe.unlink()
        except OSError as error:
            raise ConfigError(f"{folder} cannot be written ({error.strerror}); give a writable hydra.run.dir") from None


class StopSignals:
    """Turn the first SIGINT or SIGTERM into a request that the loop honours at the end of the
    envs' current episodes (checkpoint, close, exit 128 + signal); a second one interrupts at
    once, leaving the previous checkpoint to resume from."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.received is not None:
            raise KeyboardInterrupt
        self.received = signum
        print(
            f"\n{signal.Signals(signum).name} received: saving a checkpoint when the envs' episodes end "
            "(the batch that ends them), then stopping; send it again to stop at once, without one "
            "(a resume then starts from the previous checkpoint)",
            file=sys.stderr,
            flush=True,
        )

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():  # handlers can only be set there
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc: Any) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


class Training:
    """One training run in its folder: every object is built here; :meth:`train` runs the loop,
    :meth:`report` the final evaluation, :meth:`run` both.

    The loop's phases, per collected batch: collect, :meth:`learn`, :meth:`evaluate_if_due`,
    :meth:`log`, :meth:`checkpoint_if_due`. ``hooks`` (``uavbls.training.hooks.TrainingHook``) are called
    between them, so benchmarks and users watch or extend a run without copying the loop.
    """

    def __init__(
        self,
        cfg: DictConfig,
        run_dir: Path,
        *,
        resume: bool = False,
        overrides: list[str] | None = None,
        hooks: list[TrainingHook] | None = None,
    ):
        # ---- config: typed and validated before anything is built
        self.config = config = to_config(cfg)
        self.choices = choices = resolve_choices(config)
        self.device = device = resolve_device(config.device)
        self.run_dir, self.resume, self.overrides = run_dir, resume, list(overrides or [])
        self.hooks = list(hooks or [])
        if config.threads is not None:
            torch.set_num_threads(config.threads)
        prepare_run_dir(run_dir, resume=resume, overwrite=config.overwrite)
        seed_everything(config.seed)
        self.saved_cfg = resolved_config(cfg, choices)
        self.config_yaml = OmegaConf.to_yaml(self.saved_cfg)

        # ---- env and agent
        check_memory(config, choices, device)
        self.env = make_env(config, choices, batch_size=config.train.n_envs, device=device, seed=config.seed)
        self.eval_env = make_env(config, choices, batch_size=config.eval.episodes, device=device, seed=config.seed)
        self.eval_seed = config.seed + config.eval.seed_offset
        self.agent = make_agent(config, choices, self.env, device)
        self.checkpoint_dir = run_dir / "checkpoints"
        agent = self.agent
        self.replay_buffer = agent.buffer if agent.uses_replay and config.train.checkpoint_replay else None
        self.best_objective, self.logger_run_id = -float("inf"), None
        self.last_eval: dict[str, float] = {}
        self.eval_rewards: list[float] = []  # every evaluation's episode reward: the plateau criterion's curve
        self.stopped = "total_frames"  # what ended training: total_frames | max_wall_s | plateau
        self.last_episode_reward = float("nan")
        self.time_before_s = (0.0, 0.0)  # (elapsed, evaluation) seconds of the run before a resume
        self.total_frames = self.planned_frames()

        # ---- a resumed run's state, then the collector (it runs the policy once to learn its
        # outputs, which draws from the env's generator: the saved stream is restored after it)
        state = self.restore() if resume else None
        if state is None and getattr(config.algo, "warmup_policy", "random") != "random":
            started = time.perf_counter()
            frames = demonstrate(config, choices, agent, device)  # before the collector: it counts them
            # the warm-up is training time, as the random one is: the clock starts with it
            self.time_before_s = (time.perf_counter() - started, 0.0)
            print(f"Warm-up: {frames} frames of {config.algo.warmup_policy} in the replay buffer")
        self.collector = make_collector(config, self.env, agent, device, total_frames=self.total_frames)
        if state is not None:
            restore_rng_state(state["rng"], unwrap(self.env).generator)
        else:
            (run_dir / "config.yaml").write_text(self.config_yaml)
            OmegaConf.save(OmegaConf.create(self.overrides), run_dir / "overrides.yaml")  # what was typed

        # ---- logger
        algo_name = config.algo.name
        self.logger = RunLogger(
            config.logger,
            run_dir,
            config=OmegaConf.to_container(self.saved_cfg),  # type: ignore[arg-type]
            group=config.logger.group or f"{algo_name}-n{config.env.n_sensors}",
            name=config.run_name or f"{algo_name}-s{config.seed}",
            run_id=self.logger_run_id,
        )
        self.eval_s = self.time_before_s[1]  # seconds spent evaluating, kept out of the training clock

    def planned_frames(self) -> int:
        """``train.total_frames`` rounded up to whole collected batches, said when it differs."""
        asked, batch = self.config.train.total_frames, self.config.algo.frames_per_batch
        frames = -(-asked // batch) * batch
        if frames != asked:
            print(
                f"train.total_frames={asked} is not a multiple of algo.frames_per_batch={batch}: "
                f"training collects {frames} frames",
                file=sys.stderr,
            )
        return frames

    # ------------------------------------------------------------------ checkpoints
    def restore(self) -> dict[str, Any]:
        """Load ``latest`` into the agent and buffer, and cut the metrics log back to it."""
        path = manifest_path(self.checkpoint_dir, "latest")
        state = load_checkpoint(path, map_location=self.device)
        trained_algo = OmegaConf.create(state["config_yaml"]).algo.name
        if trained_algo != self.config.algo.name:
            raise CheckpointError(
                f"{path} was trained with algo={trained_algo}, but {self.run_dir / 'config.yaml'} says algo={self.config.algo.name}"
            )
        try:
            self.agent.load_state_dict(state["agent"])
        except (RuntimeError, KeyError, ValueError) as error:
            raise CheckpointError(
                f"{path} does not fit the networks of {self.run_dir / 'config.yaml'}: {first_line(error)}"
            ) from None
        if self.replay_buffer is not None:
            if state["manifest"]["replay_transitions"] is None:
                raise CheckpointError(
                    f"{path} holds no replay buffer (a finished run's, dropped by uavbls.training.checkpoint.drop_replay): "
                    "it can be evaluated but not resumed; train a new run instead"
                )
            load_replay(self.replay_buffer, state["folder"] / "replay", stored=self.agent.stored)
        self.best_objective, self.logger_run_id = state["best_objective"], state["logger_run_id"]
        self.stopped = state.get("stopped", "total_frames")
        if self.logger_run_id is not None and not re.fullmatch(r"[A-Za-z0-9_-]{1,128}", str(self.logger_run_id)):
            raise CheckpointError(f"{path} holds an invalid wandb run id {self.logger_run_id!r}")
        try:
            dropped = truncate_metrics(self.run_dir, after_step=self.agent.frames)
        except ValueError as error:
            raise CheckpointError(f"{self.run_dir / 'metrics.jsonl'} cannot be resumed: {error}") from None
        if dropped.partial_line:
            print(
                f"{self.run_dir / 'metrics.jsonl'}: dropped a partial last line (the run died while writing it)",
                file=sys.stderr,
            )
        records = read_metrics(self.run_dir)
        self.eval_rewards = [r["eval/episode_reward"] for r in records if "eval/episode_reward" in r]
        # The clock continues where the checkpoint left it (time/ metrics and max_wall_s count the
        # whole run, not this process only).
        timed = [r for r in records if "time/elapsed_s" in r and "time/train_s" in r]
        if timed:
            self.time_before_s = (timed[-1]["time/elapsed_s"], timed[-1]["time/elapsed_s"] - timed[-1]["time/train_s"])
        print(f"Resuming {self.run_dir} at frame {self.agent.frames} (update {self.agent.updates})")
        return state

    def checkpoint(self, name: str, objective: float | None, *, with_replay: bool = False) -> None:
        save_checkpoint(
            self.checkpoint_dir,
            name,
            {
                "agent": self.agent.state_dict(),
                "config_yaml": self.config_yaml,
                "eval_objective": objective,
                "best_objective": self.best_objective,
                "stopped": self.stopped,
                "rng": rng_state(unwrap(self.env).generator),
                "logger_run_id": self.logger.run_id,
            },
            replay_buffer=self.replay_buffer if with_replay else None,
        )
        self.call("on_checkpoint", name)

    # ------------------------------------------------------------------ the run
    def call(self, phase: str, *args: Any) -> None:
        for hook in self.hooks:
            getattr(hook, phase)(self, *args)

    def run(self) -> dict[str, Any]:
        """Train, then evaluate and report; returns the final evaluation summary."""
        self.train()
        return self.report()

    def train(self) -> None:
        """The loop: collect → learn → evaluate (when due) → log → checkpoint (when due), until
        the frame budget, the wall budget or a plateau ends it; then the last checkpoint."""
        elapsed_before, _ = self.time_before_s
        self.process_start = time.perf_counter()
        self.start, self.start_frames = self.process_start - elapsed_before, self.agent.frames
        train_cfg, frames = self.config.train, self.agent.frames
        self.next_eval = (frames // train_cfg.eval_every_frames + 1) * train_cfg.eval_every_frames
        self.next_checkpoint = (frames // train_cfg.checkpoint_every_frames + 1) * train_cfg.checkpoint_every_frames
        self.call("on_start")
        try:  # gradients on whatever the caller's mode (a Training built under no_grad still learns)
            with torch.enable_grad(), StopSignals() as signals, self.progress_bar() as bar:
                for batch in self.batches():
                    self.call("on_collected", batch)
                    metrics = self.learn(batch)
                    finished = self.evaluate_if_due(metrics)
                    self.log(metrics)
                    self.checkpoint_if_due(batch, finished, signals)
                    self.show_progress(bar, batch, metrics)
                    if finished:
                        break
        except NonFiniteError:
            self.checkpoint("diagnostic_nonfinite", None)  # latest keeps the last good state
            self.close()
            raise
        except BaseException:  # Interrupted, a second signal, a bug: the logger's run ends here too
            self.close()
            raise
        finally:
            self.collector.shutdown()
        self.checkpoint("latest", self.last_eval.get("eval/episode_reward"), with_replay=True)
        self.call("on_end")

    def batches(self):
        """The collector's batches; none for a resumed run whose training had already finished
        (its frames, or a plateau): it goes straight to its final evaluation."""
        finished_before = self.agent.frames >= self.total_frames or self.stopped == "plateau"
        return iter(()) if finished_before else iter(self.collector)

    def learn(self, batch: TensorDictBase) -> dict[str, float]:
        """The agent learns from ``batch``; returns the batch's train/ and time/ metrics."""
        agent = self.agent
        learn_metrics = agent.learn(batch)
        metrics = {f"train/{key}": value.item() for key, value in learn_metrics.items()}
        check_finite(metrics, agent, agent.frames)
        done = batch["next", "done"].squeeze(-1)
        if done.any():
            self.last_episode_reward = team_value(batch["next"], "episode_reward")[done].mean().item()
            metrics["train/episode_reward"] = self.last_episode_reward
        elapsed = time.perf_counter() - self.start
        metrics["time/fps"] = (agent.frames - self.start_frames) / (time.perf_counter() - self.process_start)
        metrics["time/elapsed_s"] = elapsed
        metrics["time/train_s"] = elapsed - self.eval_s
        metrics["train/updates"] = agent.updates
        self.call("on_learned", batch, metrics)
        return metrics

    def evaluate_if_due(self, metrics: dict[str, float]) -> bool:
        """Evaluate on the held-out episodes every ``train.eval_every_frames`` and at the end
        (adds the eval/ metrics, takes the best checkpoint); returns whether training is done."""
        train_cfg, frames = self.config.train, self.agent.frames
        out_of_time = train_cfg.max_wall_s is not None and metrics["time/train_s"] >= train_cfg.max_wall_s
        finished = frames >= self.total_frames or out_of_time
        if frames < self.next_eval and not finished:
            return False
        self.next_eval += train_cfg.eval_every_frames
        eval_start = time.perf_counter()
        self.last_eval, _, _ = evaluate(self.eval_env, self.agent.eval_policy, seed=self.eval_seed)
        self.eval_s += time.perf_counter() - eval_start
        metrics.update(self.last_eval)
        self.eval_rewards.append(self.last_eval["eval/episode_reward"])
        if out_of_time:
            self.stopped = "max_wall_s"
        if train_cfg.plateau_window is not None and plateau_reached(
            self.eval_rewards, train_cfg.plateau_window, train_cfg.plateau_tolerance
        ):
            finished, self.stopped = True, "plateau"
        if self.last_eval["eval/episode_reward"] > self.best_objective:
            self.best_objective = self.last_eval["eval/episode_reward"]
            self.checkpoint("best", self.best_objective)
        self.call("on_evaluated", self.last_eval)
        return finished

    def log(self, metrics: dict[str, float]) -> None:
        self.call("on_metrics", metrics)
        self.logger.log(metrics, step=self.agent.frames)

    def checkpoint_if_due(self, batch: TensorDictBase, finished: bool, signals: StopSignals) -> None:
        """The resumable checkpoint every ``train.checkpoint_every_frames``, and on a stop signal
        (then :class:`Interrupted`)."""
        every, frames = self.config.train.checkpoint_every_frames, self.agent.frames
        # Resumable checkpoints are taken only where every env just ended its episode (the envs
        # run in lockstep with a fixed horizon): a resumed run restarts from fresh episodes
        # exactly as the uninterrupted run goes on, and so ends with its numbers, bit for bit.
        # A stop signal waits for that boundary too (mid-episode, the envs' and the n-step and
        # frame-stacking buffers' states would be lost, and the numbers would then depend on
        # the moment the signal came).
        if not bool(batch["next", "done"].squeeze(-1)[..., -1].all()):
            return
        stop = signals.received is not None and not finished
        if frames >= self.next_checkpoint or stop:
            self.next_checkpoint = (frames // every + 1) * every
            self.checkpoint("latest", self.last_eval.get("eval/episode_reward"), with_replay=True)
        if stop:
            raise Interrupted(signals.received, frames)

    def progress_bar(self) -> tqdm:
        return tqdm(
            total=self.total_frames,
            initial=self.agent.frames,
            disable=not self.config.train.progress,
            unit="frame",
            dynamic_ncols=True,
            file=sys.stdout,
        )

    def show_progress(self, bar: tqdm, batch: TensorDictBase, metrics: dict[str, float]) -> None:
        bar.update(batch.numel())
        bar.set_postfix(
            fps=f"{metrics['time/fps']:.0f}",
            ep_reward=f"{self.last_episode_reward:.1f}",
            data_Mbit=f"{self.last_eval.get('eval/data_bits', float('nan')) / 1e6:.1f}",
            energy_kJ=f"{self.last_eval.get('eval/energy_J', float('nan')) / 1e3:.1f}",
            fairness=f"{self.last_eval.get('eval/fairness', float('nan')):.2f}",
        )

    def report(self) -> dict[str, Any]:
        """Final evaluation against a random policy on the same episodes, summary and plots."""
        agent, config, run_dir = self.agent, self.config, self.run_dir
        evaluation = evaluate(self.eval_env, agent.eval_policy, seed=self.eval_seed)
        trajectory = evaluation[2]
        algo_name = config.algo.name
        result = run_summary(
            algo=algo_name,
            actor=self.choices.actor,
            replay=self.choices.replay,
            seed=config.seed,
            eval_seed=self.eval_seed,
            frames=agent.frames,
            updates=agent.updates,
            device=str(self.device),
            evaluation=evaluation,
            reward_bound=reward_upper_bound(
                unwrap(self.eval_env).config, torch.tensor(evaluation[1]["generated_bits"])
            ),
            references=reference_summaries(self.eval_env, seed=self.eval_seed),
            wall_time_s=time.perf_counter() - self.start,
            stopped=self.stopped,
        )
        (run_dir / "eval_summary.json").write_text(json.dumps(result, indent=1))
        if config.train.plots:
            plots = run_dir / "plots"
            plots.mkdir(exist_ok=True)
            plot_training_curve(
                read_metrics(run_dir),
                plots / "training_curve.png",
                title=f"{algo_name} (seed {config.seed})",
                levels={
                    label: summary["eval/episode_reward"] for label, summary in result["reference_policies"].items()
                },
            )
            plot_trajectory(trajectory, plots / "trajectory.png", title=f"{algo_name}: eval episode 0")
            self.logger.log_image("eval/trajectory", plots / "trajectory.png", step=agent.frames)
        self.close()
        print_summary(result, run_dir)
        return result

    def close(self) -> None:
        """Close the logger (``report`` does; call it after ``train`` alone)."""
        self.logger.close()


def run(cfg: DictConfig, run_dir: Path, *, resume: bool = False, overrides: list[str] | None = None) -> dict[str, Any]:
    """Train (or resume) the run of ``cfg`` in ``run_dir``; returns the final evaluation summary."""
    return Training(cfg, run_dir, resume=resume, overrides=overrides).run()


def print_summary(result: dict[str, Any], run_dir: Path) -> None:
    print(
        f"\n{result['algo']} (actor={result['actor']}, replay={result['replay']}), seed {result['seed']}: "
        f"{result['frames']} frames, {result['updates']} updates in {result['wall_time_s']:.0f} s on {result['device']}; "
        f"evaluated on {len(next(iter(result['per_episode'].values())))} held-out episodes (seed {result['eval_seed']})"
    )
    print(format_summary(result))
    print(f"Run folder: {run_dir}")
    print(f"  metrics: {run_dir / 'metrics.jsonl'}   summary: {run_dir / 'eval_summary.json'}")
    print(f"  plots:   {run_dir / 'plots'}   checkpoints: {run_dir / 'checkpoints'}")


def error_message(error: Exception, run_dir: Path | None) -> tuple[str, int]:
    """The one line printed for an expected failure, and the exit status."""
    if isinstance(error, NonFiniteError):
        latest = "checkpoints/latest.json" if run_dir is not None and has_checkpoint(run_dir / "checkpoints") else None
        last_good = f"The last good checkpoint is {latest}; " if latest else "No checkpoint had been saved yet; "
        return (
            f"Training stopped: non-finite {error}. {last_good}the state at the failure is "
            "checkpoints/diagnostic_nonfinite.json."
        ), 3
    if isinstance(error, CheckpointError):
        return f"Cannot use the checkpoint: {error}", 2
    if isinstance(error, Interrupted):
        return (
            f"Training interrupted by {error} at frame {error.frames}; a checkpoint was saved in {run_dir}. "
            f"Continue with: python -m uavbls.train resume={run_dir}"
        ), 128 + error.signum
    return f"Invalid configuration: {error}", 2
