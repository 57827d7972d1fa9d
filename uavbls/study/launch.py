"""Jobs spread by Hydra's launcher plugins: the one way this project runs many processes at once.

A caller writes a *plan* (JSON) naming its jobs and launches a Hydra app over them as a multirun,

    python -m <app> -m plan=<plan.json> <key>=<name>,<name>,... hydra/launcher=<launcher>

so that ``joblib`` spreads them over local lanes, ``submitit_local`` over a local pool and
``slurm_cluster`` (``conf/hydra/launcher/slurm_cluster.yaml``, submitit's SLURM launcher with this
project's settings; ``submitit_slurm`` is the plugin's own) over a SLURM cluster. Two apps use
it: ``uavbls.study.jobs`` (a study's runs, trained or reused through the results store) and this
module's own, for jobs that are plain module calls (the time-to-quality benchmark's wall-clock
trials): each job of its plan is ``{"module": ..., "args": [...]}`` and runs as a fresh
``python -m <module> <args>`` process, its output in ``<work_dir>/logs/<name>.log``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import subprocess
import sys
import traceback
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig

from uavbls.config.schemas import register_configs
from uavbls.study.config import LAUNCHERS

log = logging.getLogger("uavbls.study.launch")
# A job name is one value of a Hydra sweep: a plain word (never a number, null or true) with no
# character that Hydra's override grammar reads as syntax.
JOB_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_./-]*")


def check_job_names(names: list[str]) -> None:
    for name in names:
        if not JOB_NAME.fullmatch(name) or name.lower() in ("null", "true", "false"):
            raise ValueError(f"job name {name!r} is invalid: use letters, digits and _ . / - , starting with a letter")


def quoted(path: Path) -> str:
    """A path as one quoted value of a Hydra override (commas, '=' or brackets in it stay literal)."""
    text = str(path)
    if "'" in text or "\\" in text:
        raise ValueError(f"path {text!r} holds a quote or backslash, which a Hydra override cannot carry")
    return f"'{text}'"


@contextlib.contextmanager
def output_to(log_path: Path, heading: str) -> Iterator[None]:
    """Send this process's output to ``log_path`` for the block, after a ``heading`` line: file
    descriptors 1 and 2 (C extensions, and loggers holding the original streams) and Python's
    ``sys.stdout``/``sys.stderr`` (which a host such as pytest may have pointed elsewhere). An
    exception leaving the block is written there with its traceback too."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush(), sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(log_path, "a", buffering=1) as out:
        out.write(f"{heading}\n")
        out.flush()
        os.dup2(out.fileno(), 1), os.dup2(out.fileno(), 2)
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
                try:
                    yield
                except BaseException:
                    traceback.print_exc()
                    raise
        finally:
            out.flush()
            os.dup2(saved[0], 1), os.dup2(saved[1], 2)
            os.close(saved[0]), os.close(saved[1])


def run_module(module: str, args: list[str], *, threads: int, log_path: Path) -> None:
    """``python -m <module> <args>`` with ``threads`` torch threads, its output in ``log_path``."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads), "WANDB_SILENT": "true"}
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a") as out:
        out.write(f"$ python -m {module} {' '.join(args)}\n")
        out.flush()
        result = subprocess.run([sys.executable, "-m", module, *args], stdout=out, stderr=subprocess.STDOUT, env=env)
    if result.returncode != 0:
        tail = log_path.read_text()[-2000:]
        raise RuntimeError(f"python -m {module} failed (exit {result.returncode}); see {log_path}:\n{tail}")


def multirun(
    app: str,
    plan_path: Path,
    key: str,
    names: list[str],
    *,
    launcher: str = "joblib",
    jobs: int = 2,
    launcher_overrides: list[str] | None = None,
    log_path: Path | None = None,
) -> None:
    """Run Hydra app ``app`` once per name (``<key>=<name>``) of the plan through
    ``hydra/launcher=<launcher>``, ``jobs`` lanes for joblib, and wait for every job."""
    if launcher not in LAUNCHERS:
        raise ValueError(f"launcher={launcher!r} is invalid: must be one of {', '.join(LAUNCHERS)}")
    if not names:
        return
    check_job_names(names)
    plan = json.loads(plan_path.read_text())
    args = [
        "-m",
        f"plan={quoted(plan_path.resolve())}",
        f"{key}={','.join(names)}",
        f"hydra.sweep.dir={quoted(Path(plan['work_dir']).resolve() / 'launcher')}",
        *([f"hydra/launcher={launcher}"] if launcher != "basic" else []),
        *([f"hydra.launcher.n_jobs={jobs}"] if launcher == "joblib" else []),
        *(launcher_overrides or []),
    ]
    log_path = log_path or Path(plan["work_dir"]) / "logs" / "dispatch.log"
    run_module(app, args, threads=int(plan["threads"]), log_path=log_path)


# ---------------------------------------------------------------------------- plain module jobs
def write_call_plan(path: Path, work_dir: Path, jobs: dict[str, dict[str, Any]], *, threads: int = 1) -> Path:
    """A plan of module calls: ``jobs`` maps each name to ``{"module": str, "args": [str, ...]}``."""
    check_job_names(list(jobs))
    for name, spec in jobs.items():
        if not isinstance(spec.get("module"), str) or not all(isinstance(a, str) for a in spec.get("args", [])):
            raise ValueError(f"job {name!r} needs a 'module' name and a list of string 'args', got {spec!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"work_dir": str(work_dir), "threads": threads, "jobs": jobs}, indent=1) + "\n")
    return path


def launch(
    plan_path: Path,
    names: list[str],
    *,
    launcher: str = "joblib",
    jobs: int = 2,
    launcher_overrides: list[str] | None = None,
) -> None:
    """Run the named module calls of a plan (:func:`write_call_plan`), each a fresh process."""
    multirun(
        "uavbls.study.launch",
        plan_path,
        "job",
        names,
        launcher=launcher,
        jobs=jobs,
        launcher_overrides=launcher_overrides,
    )


register_configs()


@hydra.main(config_path="pkg://uavbls.conf", config_name="launch_job", version_base="1.3")
def main(cfg: DictConfig) -> str:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", force=True)
    plan = json.loads(Path(cfg.plan).read_text())
    name = str(cfg.job)
    if name not in plan["jobs"]:
        raise KeyError(f"job {name!r} is not in the plan {cfg.plan} (its jobs: {', '.join(plan['jobs'])})")
    spec = plan["jobs"][name]
    log_path = Path(plan["work_dir"]) / "logs" / f"{name.replace('/', '-')}.log"
    log.info("%s: python -m %s %s", name, spec["module"], " ".join(spec["args"]))
    run_module(spec["module"], list(spec["args"]), threads=int(plan["threads"]), log_path=log_path)
    return name


if __name__ == "__main__":
    main()
