"""Study runs dispatched by Hydra's launchers, each trained once and kept in the results store.

A study (Fig. 2's, the transfer study) writes a *plan*: a JSON file
naming every run with its ``uavbls.train`` overrides, the held-out episodes it is scored on, the
store folder and the committed golden fingerprints. It then launches

    python -m uavbls.study.jobs -m plan=<plan.json> run=<name>,<name>,... hydra/launcher=<launcher>

so that Hydra's launcher plugins spread the runs (``uavbls.study.launch``): ``joblib`` over local lanes,
``submitit_local`` over a local pool, ``slurm_cluster`` (``conf/hydra/launcher/slurm_cluster.yaml``)
over a SLURM cluster. Each job trains or reuses its one run (:func:`train_or_reuse`): a record in the store
whose key and golden fingerprint match is kept; otherwise the run trains (resuming its own
unfinished folder, whose name carries the key), is scored on the held-out episodes and writes
its record, and drops its checkpoint's replay buffer (the policy stays, so the run can be
evaluated again; a plan with ``"keep_replay": true`` keeps it). The job trains and evaluates in
its own process, as ``uavbls.train`` and ``uavbls.evaluate`` would (their output in the run's
``logs/<run>_train.log`` and ``_eval.log``): another interpreter per step would pay torch's
imports again. Nothing a record holds depends on wall time or load, except the seconds it reports.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import shutil
import sys
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import hydra
import torch
from filelock import FileLock, Timeout
from omegaconf import DictConfig, OmegaConf

from uavbls.config.compose import compose_train_config
from uavbls.config.schema import EvaluateConfig
from uavbls.config.schemas import register_configs
from uavbls.config.validation import ConfigError
from uavbls.evaluate import evaluate_run
from uavbls.study.golden import platform_info
from uavbls.study.launch import multirun, output_to
from uavbls.study.store import current_or_make, eval_curve, run_folder_name, run_key
from uavbls.training.builders import load_run_config
from uavbls.training.checkpoint import CheckpointError, drop_replay, has_checkpoint
from uavbls.training.loggers import read_metrics
from uavbls.training.loop import Interrupted, NonFiniteError, error_message, run

log = logging.getLogger("uavbls.study.jobs")


# ---------------------------------------------------------------------------- the plan
def write_plan(path: Path, plan: dict[str, Any]) -> Path:
    """Write a study's plan (see the module docstring), checking what every job will need."""
    for field_name in ("study", "store", "work_dir", "threads", "eval", "golden", "runs"):
        if field_name not in plan:
            raise ValueError(f"a study plan needs {field_name!r}")
    for name, spec in plan["runs"].items():
        missing = {"variant", "seed", "overrides"} - set(spec)
        if missing:
            raise ValueError(f"run {name!r} of the plan lacks {sorted(missing)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(plan, indent=1) + "\n")
    return path


# ---------------------------------------------------------------------------- one job
def train_or_reuse(plan: dict[str, Any], name: str) -> dict[str, Any]:
    """Make sure the store holds a current record of run ``name``; returns what was done."""

    if name not in plan["runs"]:
        raise ValueError(f"run={name!r} is not in the plan (it has {sorted(plan['runs'])})")
    spec = plan["runs"][name]
    record_path = Path(plan["store"]) / f"{name}.json"
    key = run_key(compose_train_config(spec["overrides"]))
    golden = plan["golden"].get(spec["variant"])
    work = Path(plan["work_dir"])
    folder = run_folder_name(name, key)
    run_dir = work / "runs" / folder

    def train() -> dict[str, Any]:
        train_log = work / "logs" / f"{folder}_train.log"
        eval_log = work / "logs" / f"{folder}_eval.log"
        start = time.perf_counter()
        if not (run_dir / "eval_summary.json").exists():
            train_run(spec["overrides"], run_dir, threads=int(plan["threads"]), log_path=train_log)
        evaluate_held_out(run_dir, plan["eval"], threads=int(plan["threads"]), log_path=eval_log)
        trained = json.loads((run_dir / "eval_summary.json").read_text())
        scored = json.loads((run_dir / "evaluation" / "eval_summary.json").read_text())
        curve = eval_curve(read_metrics(run_dir))
        return {
            "study": plan["study"],
            "run": name,
            "variant": spec["variant"],
            "seed": spec["seed"],
            "commit": plan.get("commit", "unknown"),
            "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "platform": platform_info(),  # information only: the kernels of the process writing it
            "overrides": spec["overrides"],
            "config": OmegaConf.to_container(OmegaConf.load(run_dir / "config.yaml")),
            "stopped": trained.get("stopped", "total_frames"),
            "frames": trained["frames"],
            "updates": trained["updates"],
            "train_s": curve["train_s"][-1] if curve["train_s"] else None,  # information only
            "wall_s": time.perf_counter() - start,  # information only
            "curve": curve,
            # The reference policies on the curve's own evaluation episodes: the levels that the
            # frames-to-level measures of convergence speed are read against.
            "curve_references": {
                label: {k: v for k, v in summary.items() if not k.endswith("_std")}
                for label, summary in trained["reference_policies"].items()
            },
            "held_out": {
                "eval_seed": scored["eval_seed"],
                "episodes": len(scored["per_episode"]["episode_reward"]),
                "checkpoint": Path(scored["checkpoint"]).stem,
                "metrics": scored["metrics"],
                "per_episode": scored["per_episode"],
                "trajectory": scored["trajectory"],
            },
        }

    # One process trains a run at a time: a second launch of the same study (on this machine, or
    # another sharing the work folder through a file system with POSIX locks) skips the runs
    # another process holds, instead of resuming a folder that is being written.
    # A current record needs no lock (and no work folder); training does, and its record is
    # looked at again once the lock is held, in case the holder has just finished it.
    record, trained = current_or_make(record_path, key=key, golden=golden, make=None, name=name)
    if record is None:
        (work / "locks").mkdir(parents=True, exist_ok=True)  # beside runs/, whose folders are all runs
        lock = FileLock(work / "locks" / f"{folder}.lock")
        try:
            lock.acquire(timeout=0)
        except Timeout:
            log.warning("%s: another process is training it (%s is held); skipped", name, lock.lock_file)
            return {"run": name, "action": "held", "record": str(record_path)}
        try:
            record, trained = current_or_make(
                record_path, key=key, golden=golden, make=train, name=name, making="training"
            )
        finally:
            lock.release()
    if not trained:
        return {"run": name, "action": "reused", "record": str(record_path)}
    assert record is not None
    log.info("%s: %s after %d frames; record %s", name, record["stopped"], record["frames"], record_path)
    if not plan.get("keep_replay", False):
        # A finished run is reused through its record, never resumed: keep its policy, not the
        # replay's GB (35 runs of a Fig. 2 study held about 60 GB of replay before this).
        freed = drop_replay(run_dir / "checkpoints")
        log.info("%s: dropped its replay buffer (%.1f GB), kept its policy", name, freed / 1e9)
    return {"run": name, "action": "trained", "record": str(record_path)}


@contextlib.contextmanager
def fresh_job_state(threads: int) -> Iterator[None]:
    """What a fresh process would start a step with, and nothing of it left for the next:
    ``threads`` torch threads (a run's own ``threads=`` override applies over it), the
    previous run's memory returned (its replay buffer sits in a reference cycle; a lane's next
    run checks free memory before it builds its own) and torch.compile's caches cleared (its
    recompile limit counts per process, and past it code silently runs eager)."""

    def release() -> None:
        gc.collect()
        torch._dynamo.reset()
        if torch.cuda.is_available():
            torch.cuda.empty_cache()

    release()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        release()


def train_run(overrides: list[str], run_dir: Path, *, threads: int, log_path: Path) -> None:
    """``python -m uavbls.train <overrides> hydra.run.dir=<run_dir>``, in this process (a job pays
    no second interpreter's imports), or its ``resume=<run_dir>`` when the folder holds a checkpoint;
    the output goes to ``log_path``. An expected failure raises one line naming the run and log; a
    stop signal, once the run's checkpoint is saved, exits the job with 128 + its number."""

    resume = has_checkpoint(run_dir / "checkpoints")  # resumed runs continue bit for bit (docs/reliability.md)
    command = f"resume={run_dir}" if resume else " ".join([*overrides, f"hydra.run.dir={run_dir}"])
    stopped: tuple[str, int] | None = None
    with fresh_job_state(threads), output_to(log_path, f"$ python -m uavbls.train {command}"):
        try:
            if resume:
                run(load_run_config(run_dir), run_dir, resume=True)
            else:
                shutil.rmtree(run_dir, ignore_errors=True)
                run(compose_train_config(overrides), run_dir, overrides=list(overrides))
        except (ConfigError, CheckpointError, NonFiniteError, Interrupted) as error:
            message, status = error_message(error, run_dir)
            print(message, file=sys.stderr)  # the CLI's one line, in the run's log
            if not isinstance(error, Interrupted):
                raise RuntimeError(f"{message} (log: {log_path})") from None
            stopped = message, status
    if stopped is not None:
        # A stop signal stops the job, as it stops a sweep of uavbls.train: raised as an error,
        # the launcher would mark this run failed and start the next one queued on this process.
        print(f"{stopped[0]} (log: {log_path})", file=sys.stderr)
        sys.exit(stopped[1])


def evaluate_held_out(run_dir: Path, held_out: dict[str, Any], *, threads: int, log_path: Path) -> None:
    """``python -m uavbls.evaluate`` of the run on the plan's held-out episodes, in this process;
    writes ``<run_dir>/evaluation/eval_summary.json``, its output to ``log_path``."""
    args = EvaluateConfig(
        run_dir=str(run_dir),
        episodes=int(held_out["episodes"]),
        seed=int(held_out["seed"]),
        checkpoint=str(held_out.get("checkpoint", "latest")),
        device="cpu",
    )
    shutil.rmtree(run_dir / "evaluation", ignore_errors=True)
    command = f"run_dir={run_dir} episodes={args.episodes} seed={args.seed} checkpoint={args.checkpoint} device=cpu"
    with fresh_job_state(threads), output_to(log_path, f"$ python -m uavbls.evaluate {command}"), torch.no_grad():
        try:
            evaluate_run(args)
        except (ConfigError, CheckpointError) as error:
            print(f"Cannot evaluate: {error}", file=sys.stderr)
            raise RuntimeError(f"Cannot evaluate {run_dir}: {error} (log: {log_path})") from None


def dispatch(plan_path: Path, names: list[str], **launch: Any) -> None:
    """Run every named run of the plan through ``hydra/launcher=<launcher>`` and wait for them
    (``launch``: :func:`uavbls.study.launch.multirun`'s ``launcher``, ``jobs``, ``launcher_overrides``, ``log_path``)."""
    multirun("uavbls.study.jobs", plan_path, "run", names, **launch)


# ---------------------------------------------------------------------------- the Hydra app
register_configs()


@hydra.main(config_path="pkg://uavbls.conf", config_name="study_job", version_base="1.3")
def main(cfg: DictConfig) -> dict[str, Any]:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", force=True)
    plan = json.loads(Path(cfg.plan).read_text())
    return train_or_reuse(plan, str(cfg.run))


if __name__ == "__main__":
    main()
