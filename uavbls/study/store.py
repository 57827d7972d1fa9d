"""The results store: one small, self-describing JSON record per finished study run.

A study (Fig. 2's, the transfer study) keeps its records in
``<store>/<study>/<run>.json`` (``store_dir`` of the study's config, committed as runs
finish) and regenerates its report, tables and figures from them alone. A record holds what the
run was (its resolved config, commit, seed), how it ended (stop reason, frames, updates), its
evaluation curve against frames and against seconds of training, and its scores on the study's
held-out episodes. Checkpoints and replay stay in the run folder, outside git.

A record is reused only while it still describes what the code would train now:

- its **key**, a hash of the resolved training config without the settings that cannot change a
  number (logger, run name, progress bar, plots, checkpoint cadence), matches the planned run's;
- its **golden fingerprint** matches the committed one of its learner (``uavbls.study.golden``): a code
  change that moves a tiny training run's numbers changes that fingerprint and so retires every
  record of that learner, while a refactor that moves none keeps them.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

log = logging.getLogger("uavbls.study.store")
SCHEMA = 1
# Settings that do not change what a run learns or scores: a record may differ in them.
NON_DEFINING = (
    "logger",
    "run_name",
    "resume",
    "overwrite",
    "train.progress",
    "train.plots",
    "train.checkpoint_every_frames",
    "train.checkpoint_replay",
)


# Settings added after records existed, at the value that does what the code did before them: a
# config holding that value is keyed as if the setting did not exist, so adding an option that
# changes nothing by default retires no record.
NEUTRAL_DEFAULTS: dict[str, Any] = {
    "algo.warmup_policy": "random",
    "algo.warmup_noise_std": 0.3,
    "env.n_uavs": 1,
    "env.fleet": {"start_positions_m": None, "min_separation_m": 10.0, "collision_penalty": -1.0, "reward": "team"},
}


def defining_config(cfg: DictConfig | dict[str, Any]) -> dict[str, Any]:
    """The resolved training config less ``NON_DEFINING`` and the ``NEUTRAL_DEFAULTS`` it holds at
    their neutral value: what a run's numbers depend on."""
    container = (
        OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else json.loads(json.dumps(cfg))
    )
    assert isinstance(container, dict)
    for dotted in (*NON_DEFINING, *NEUTRAL_DEFAULTS):
        *parents, leaf = dotted.split(".")
        node: Any = container
        for part in parents:
            node = node.get(part, {}) if isinstance(node, dict) else {}
        if not isinstance(node, dict):
            continue
        if dotted not in NEUTRAL_DEFAULTS or node.get(leaf) == NEUTRAL_DEFAULTS[dotted]:
            node.pop(leaf, None)
    return container


def defining_env(env: dict[str, Any]) -> dict[str, Any]:
    """An env config as a run's key sees it: less the ``env.`` settings of ``NEUTRAL_DEFAULTS`` at
    their neutral value, so an env option added later, at its default, keys every record as before."""
    return defining_config({"env": env})["env"]


def digest(value: Any) -> str:
    """A short, stable hash of a JSON-serialisable value (keys sorted)."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


def run_key(cfg: DictConfig | dict[str, Any]) -> str:
    """The key of a training run: its defining config (seed and budget included), hashed."""
    return digest(defining_config(cfg))


# A run trains in ``<work_dir>/runs/<run>-<key>``: the key in the name, so a folder only ever
# holds its own config, and a changed config trains in a new folder instead of resuming the old.
RUN_FOLDER = re.compile(r"^(?P<run>(?P<variant>.+)_s(?P<seed>\d+))-(?P<key>[0-9a-f]+)$")


def run_folder_name(run: str, key: str) -> str:
    """The folder name a study's run ``run`` (``<variant>_s<seed>``) of config key ``key`` trains in."""
    return f"{run}-{key}"


def parse_run_folder_name(name: str) -> tuple[str, int, str] | None:
    """(variant, seed, key) of a study's run folder name, or None for another folder."""
    match = RUN_FOLDER.match(name)
    return None if match is None else (match["variant"], int(match["seed"]), match["key"])


def git_commit(repo: Path) -> str:
    """``HEAD``'s commit, with ``+dirty`` when tracked files differ from it; ``unknown`` outside git."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo, capture_output=True, text=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def code_commit() -> str:
    """The commit of the code that runs: :func:`git_commit` of this package's folder (``unknown``
    for an installed wheel, which is in no repository)."""
    return git_commit(Path(__file__).resolve().parent)


class DirtyTree(RuntimeError):
    """A study was asked to train from a tree with uncommitted changes."""


def training_commit(allow_dirty: bool) -> str:
    """The commit a study's new records will name; refuses a tree with uncommitted changes to
    tracked files unless ``allow_dirty`` (its records then say ``+dirty``)."""
    commit = code_commit()
    if commit.endswith("+dirty") and not allow_dirty:
        raise DirtyTree(
            f"the tree has uncommitted changes ({commit}): a study trains only from a clean commit, so that "
            "every record names the code that made it; commit first, or pass allow_dirty=true"
        )
    return commit


def read_record(path: Path) -> dict[str, Any] | None:
    """The record at ``path``, or None if there is none; a damaged one is an error naming the file."""
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not a valid results record ({error}); delete it to train that run again") from None
    if not isinstance(record, dict) or record.get("schema") != SCHEMA:
        raise ValueError(f"{path} is not a results record of schema {SCHEMA}; delete it to train that run again")
    return record


def stale_reason(record: dict[str, Any] | None, *, key: str, golden: str | None) -> str | None:
    """Why ``record`` cannot stand for the planned run (None: it can be reused)."""
    if record is None:
        return "no record"
    if record["key"] != key:
        return f"its config differs (key {record['key']} instead of {key})"
    if golden is not None and record.get("golden") != golden:
        return f"retired: the learner's golden run moved (fingerprint {record.get('golden')} instead of {golden})"
    return None


def write_record(path: Path, record: dict[str, Any]) -> None:
    """Write ``record`` atomically: a reader never sees half a file, even if the writer dies."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(f".{os.getpid()}.partial")
    partial.write_text(json.dumps({"schema": SCHEMA, **record}, indent=1, sort_keys=False) + "\n")
    partial.replace(path)


def current_or_make(
    path: Path,
    *,
    key: str,
    golden: str | None,
    make: Callable[[], dict[str, Any]] | None,
    name: str,
    making: str = "making it",
) -> tuple[dict[str, Any] | None, bool]:
    """The one way every kind of record (a training run, a baseline, a transfer evaluation, an
    outside reference) is kept: the record at ``path`` while it stands for ``key`` and ``golden``
    (:func:`stale_reason`); otherwise the record ``make()`` returns, stamped with ``key``, ``golden``
    and (unless it says its own) the code's commit, and written atomically. Returns (record,
    whether it was made now); without ``make`` a record that does not stand is (None, False).
    ``name`` and ``making`` say in the log what was reused or made, and why."""
    record = read_record(path)
    reason = stale_reason(record, key=key, golden=golden)
    if reason is None:
        log.info("%s: reusing its record %s", name, path)
        return record, False
    if make is None:
        return None, False
    log.info("%s: %s (%s)", name, making, reason)
    made = make()
    record = {**made, "key": key, "golden": golden, "commit": made["commit"] if "commit" in made else code_commit()}
    write_record(path, record)
    return record, True


def read_study(folder: Path) -> dict[str, dict[str, Any]]:
    """Every record of a study's folder, by run name."""
    return {path.stem: record for path in sorted(folder.glob("*.json")) if (record := read_record(path)) is not None}


def eval_curve(metrics: list[dict[str, Any]]) -> dict[str, list[float]]:
    """A run's held-out evaluation curve from its ``metrics.jsonl`` rows: against frames, updates
    and seconds of training (``time/train_s``: information only, no result depends on it)."""
    rows = [r for r in metrics if "eval/episode_reward" in r]
    keys = sorted({k for r in rows for k in r if k.startswith("eval/") and not k.endswith("_std")})
    return {
        "frames": [int(r["step"]) for r in rows],
        "updates": [int(r.get("train/updates", 0)) for r in rows],
        "train_s": [float(r.get("time/train_s", float("nan"))) for r in rows],
        **{k: [float(r.get(k, float("nan"))) for r in rows] for k in keys},
    }
